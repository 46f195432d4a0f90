"""The training harness: ``train.py`` / ``tether-train`` (cli), the run config, the experiment,
evaluation, reports, figures and run-dir IO. Modules import their heavy dependencies (PyYAML,
torch, Stable-Baselines3) themselves, so ``import agents.harness`` stays light."""
