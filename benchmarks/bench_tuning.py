"""Trials per hour of ``train.py --optimize`` with 1 and with 2 local workers, in one run.

Each study runs the real training objective (agents.harness.tuning.TrainingObjective: PPO on
TetherDeploy-v0, a short training, then the tuning scenario set) with the same fixed
hyperparameters for every trial (enqueued), so that all trials cost the same and only the number
of workers differs. The wall time includes spawning the worker processes.

    python benchmarks/bench_tuning.py                 # 6 trials per setting, ~2 min on 2 cores
    python benchmarks/bench_tuning.py --trials 4 --timesteps 1024
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a clone
    sys.path.insert(0, str(ROOT))

#: One fixed point of the PPO search space (agents/harness/hyperparams_opt.py: sample_ppo).
FIXED = {"learning_rate": 3e-4, "n_steps": 512, "batch_size": 128, "one_minus_gamma": 0.005, "gae_lambda": 0.95,
         "ent_coef": 1e-6, "clip_range": 0.2, "n_epochs": 5, "net_arch": "small"}


def run(workers: int, trials: int, timesteps: int, tune_episodes: int, root: Path) -> tuple[float, float, float, float]:
    """``(wall time, mean trial duration, start-up until the first trial, mean CPU time of a
    trial)`` [s] of a study of
    ``trials`` identical trials on ``workers`` local workers."""
    from agents.harness.config import from_zoo, load_zoo_config
    from agents.harness.tuning import TrainingObjective, TuneConfig, default_storage_url, open_study, run_study, study_counts

    base = from_zoo("ppo", "TetherDeploy-v0", load_zoo_config("ppo", "TetherDeploy-v0"), progress=False, plots=False)
    base = base.replace(timesteps=timesteps, n_envs=1)
    out = root / f"workers{workers}"
    cfg = TuneConfig(storage_url=default_storage_url(out), study_name="bench", n_trials=trials, workers=workers,
                     sampler="random", pruner="none", n_evaluations=1, heartbeat_interval_s=30)
    study = open_study(cfg)
    for _ in range(trials):
        study.enqueue_trial(FIXED)
    t0_wall = datetime.now()
    t0 = time.perf_counter()
    study, _ = run_study(cfg, TrainingObjective(base, out, n_evaluations=1, tune_episodes=tune_episodes))
    wall = time.perf_counter() - t0
    c = study_counts(study)
    if c.finished != trials:
        raise RuntimeError(f"study finished {c.finished} of {trials} trials")
    done = [t for t in study.get_trials() if t.datetime_complete is not None and t.value is not None]
    mean_s = sum((t.datetime_complete - t.datetime_start).total_seconds() for t in done) / len(done)
    startup_s = (min(t.datetime_start for t in done) - t0_wall).total_seconds()
    cpu_s = sum(t.user_attrs["cpu_s"] for t in done) / len(done)
    return wall, mean_s, startup_s, cpu_s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=6, help="trials per setting (default 6)")
    ap.add_argument("--timesteps", type=int, default=2048, help="training timesteps per trial (default 2048)")
    ap.add_argument("--tune-episodes", type=int, default=2, help="tuning episodes per trial (default 2)")
    args = ap.parse_args(argv)
    if args.trials < 2 or args.timesteps < 1 or args.tune_episodes < 1:
        raise SystemExit("--trials must be >= 2, --timesteps and --tune-episodes >= 1")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} (shared machines move these figures)")
    print(f"{args.trials} identical trials per setting: PPO on TetherDeploy-v0, {args.timesteps} timesteps, "
          f"{args.tune_episodes} tuning episodes")
    with tempfile.TemporaryDirectory(prefix="bench_tuning_") as tmp:
        rates = {}
        for w in (1, 2):
            wall, mean_s, startup_s, cpu_s = run(w, args.trials, args.timesteps, args.tune_episodes, Path(tmp))
            rates[w] = args.trials / wall * 3600.0
            print(f"{w} worker(s): {args.trials} trials in {wall:.1f} s = {rates[w]:.0f} trials/h "
                  f"(a trial takes {mean_s:.1f} s wall, {cpu_s:.1f} s CPU; {startup_s:.1f} s until the first trial started)")
    ratio = rates[2] / rates[1]
    # A trial's CPU time is the same in both settings; when its wall time doubles with 2 workers,
    # the 2 workers did not get 2 cores (other processes hold them), not the engine.
    print(f"ratio 2 workers / 1 worker: {ratio:.2f}x (target >= 1.6x on 2 cores); "
          f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
