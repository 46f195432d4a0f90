"""Losing no work: SIGTERM and a crash inside learn() save the model; --resume honours or refuses changes;
the progress bar stops at its total."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from agents.harness import cli
from agents.harness.callbacks import expected_final_timesteps
from agents.harness.config import from_zoo
from agents.harness.experiment import Experiment

ROOT = Path(__file__).resolve().parents[2]
QUICK = ["--env", "TetherRetrieve-v0", "--env-kwargs", "max_time_min=10", "--n-envs", "2", "--eval-episodes", "1", "--es-generations", "0",
         "--eval-sets", "paper,randomized", "--no-progress", "--no-plots"]


def test_sigterm_saves_model_and_comparison(tmp_path):
    out = tmp_path / "term"
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), *QUICK, "--timesteps", "10000000", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"}, cwd=ROOT,
    )
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            if "validation at step 0" in line:  # the shipped ppo.yml validates first (val_freq)
                break
        time.sleep(1.5)
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, "".join(lines) + rest
    summ = json.loads((out / "train_summary.json").read_text())
    assert summ["interrupted"] and 0 < summ["num_timesteps"] < 10000000
    assert (out / "model.zip").is_file() and (out / "comparison.json").is_file()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temp files left


def test_crash_inside_learn_saves_the_model(tmp_path):
    from stable_baselines3.common.callbacks import BaseCallback

    class Boom(BaseCallback):
        def _on_step(self):
            if self.num_timesteps >= 256:
                raise RuntimeError("boom")
            return True

    cfg = from_zoo("ppo", "TetherDeploy-v0", {"n_steps": 64, "batch_size": 64, "normalize": True},
                   timesteps=100000, n_envs=2, progress=False, plots=False)
    exp = Experiment(cfg, tmp_path / "crash")
    with pytest.raises(RuntimeError, match="boom"):
        exp.train(extra_callbacks=[Boom()])
    exp.close()
    summ = json.loads((tmp_path / "crash" / "train_summary.json").read_text())
    assert summ["num_timesteps"] >= 256 and "boom" in summ["error"]
    assert (tmp_path / "crash" / "model.zip").is_file() and (tmp_path / "crash" / "vecnormalize.npz").is_file()


def test_resume_applies_overrides_and_refuses_the_rest(tmp_path, capsys):
    out = tmp_path / "a"
    base = [*QUICK, "--algo", "ppo", "--val-freq", "0", "--hyperparams", "n_steps=64", "batch_size=64"]
    assert cli.main([*base, "--timesteps", "128", "--out", str(out)]) == 0
    # The saved config is the base (not the shipped ppo.yml): n_steps stays 64; the override applies.
    out2 = tmp_path / "b"
    assert cli.main(["--resume", str(out), "--timesteps", "128", "--out", str(out2), "--no-progress", "--no-plots",
                     "--eval-episodes", "1", "--hyperparams", "learning_rate=1e-5"]) == 0
    import yaml

    saved = yaml.safe_load((out2 / "config.yaml").read_text())
    assert saved["hyperparams"]["learning_rate"] == 1e-5 and saved["hyperparams"]["n_steps"] == 64
    assert "learning_rate" in capsys.readouterr().out  # "resuming ... with {'learning_rate': 1e-05}"
    from agents.loading import load_model

    m = load_model(out2 / "model.zip", "ppo")
    assert m.learning_rate == 1e-5 and m.lr_schedule(1.0) == pytest.approx(1e-5) and m.n_steps == 64
    assert json.loads((out2 / "train_summary.json").read_text())["start_timesteps"] == 128
    for argv, word in ((["--env", "TetherDeploy-v0"], "TetherRetrieve-v0"),
                       (["--hyperparams", "policy_kwargs=dict(net_arch=[8])"], "policy_kwargs"),
                       (["--algo", "sac"], "ppo")):
        with pytest.raises(SystemExit):
            cli.main(["--resume", str(out), "--out", str(tmp_path / "never"), *argv])
        assert word in capsys.readouterr().err
        assert not (tmp_path / "never").exists()


def test_progress_total_is_what_learn_runs():
    from stable_baselines3 import PPO, SAC

    from agents.harness.experiment import make_training_vec_env

    venv = make_training_vec_env("TetherDeploy-v0", 2, 0, {})
    ppo = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1)
    assert expected_final_timesteps(ppo, 100) == 128
    ppo.learn(100)
    assert ppo.num_timesteps == 128
    sac = SAC("MlpPolicy", venv, learning_starts=10, train_freq=3, buffer_size=1000)
    assert expected_final_timesteps(sac, 20) == 24
    venv.close()


def test_evaluate_another_mission(tmp_path):
    out = tmp_path / "ev"
    assert cli.main(["--evaluate", str(ROOT / "agents" / "pretrained" / "ppo_TetherDeploy-v0"), "--eval-env-kwargs", "l0_km=2", "lm_km=15",
                     "--eval-episodes", "2", "--eval-sets", "paper,randomized", "--out", str(out), "--no-plots"]) == 0
    comp = json.loads((out / "comparison.json").read_text())
    assert comp["env_kwargs"] == {"l0_km": 2, "lm_km": 15}
    assert comp["randomize"]["l_km"] == pytest.approx(0.2)  # 10 % of this mission's l0
    for pol in comp["policies"].values():
        assert 0.0 <= pol["success_rate"] <= 1.0 and pol["mean_success_rate"] == pol["success_rate"]
        assert "mean_mission_time_min" in pol


@pytest.mark.parametrize("signals", [1, 2], ids=["one signal", "two signals"])
def test_a_signal_during_the_final_validation_is_not_lost(tmp_path, monkeypatch, signals):
    # SIGTERM while the best weights are re-validated after learn(): the run says it was
    # interrupted and saves (a second signal skips the rest of the validation), never a traceback.
    from agents.harness import callbacks

    real = callbacks.BestOnValidation.restore_best

    def restore_best(self):
        for _ in range(signals):
            os.kill(os.getpid(), signal.SIGTERM)
        return real(self)

    monkeypatch.setattr(callbacks.BestOnValidation, "restore_best", restore_best)
    cfg = from_zoo("ppo", "TetherDeploy-v0", {"n_steps": 64, "batch_size": 64, "normalize": True, "val_freq": 128},
                   timesteps=128, n_envs=2, progress=False, plots=False)
    exp = Experiment(cfg, tmp_path / "run")
    try:
        summ = exp.train()
    finally:
        exp.close()
    assert summ["interrupted"] and json.loads((tmp_path / "run" / "train_summary.json").read_text())["interrupted"]
    assert (tmp_path / "run" / "model.zip").is_file() and (tmp_path / "run" / "vecnormalize.npz").is_file()
