"""Score a saved policy on the training validation set, deterministic and stochastic.

PPO explores with Gaussian noise on its action. This script shows how much of what a run learned
is about living with that noise: it runs :func:`agents.evaluation.sets.validation_score` (64
missions, 8 randomized paper starts and the exact start, on seeds 2000..) twice, once with the
policy's mean action and once with sampled actions (torch seeded with ``--seed``).

Usage: ``python benchmarks/stochastic_validation.py agents/pretrained/ppo_TetherDeploy-v0 [runs/<run>/seed0/checkpoint ...]``
(a checkpoint directory needs the run's ``config.yaml`` beside it or one level up).
"""

from __future__ import annotations

import argparse
from typing import Any

from agents.evaluation.sets import validation_score
from agents.loading import find_run_files, load_policy, read_config


class Sampled:
    """A policy whose ``predict`` always samples (``deterministic=False``)."""

    def __init__(self, policy: Any):
        self.policy = policy

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.policy.predict(obs, state, episode_start, deterministic=False)


def scores(path: str, env_id: str | None = None, seed: int = 0) -> tuple[tuple[float, float], tuple[float, float]]:
    """((score min, success) deterministic, (score min, success) sampled) of the policy at ``path``."""
    import torch

    pol = load_policy(path)
    env_id = env_id or read_config(find_run_files(path).config).get("env_id")
    if env_id is None:
        raise ValueError(f"{path}: no env_id in its config.yaml; pass env_id")
    det = validation_score(lambda fam: pol, env_id)
    torch.manual_seed(seed)
    return det, validation_score(lambda fam: Sampled(pol), env_id)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python benchmarks/stochastic_validation.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("paths", nargs="+", help="saved model directories")
    ap.add_argument("--seed", type=int, default=0, help="torch seed of the sampled actions")
    args = ap.parse_args(argv)
    for path in args.paths:
        (d, ds), (s, ss) = scores(path, seed=args.seed)
        print(f"{path}: deterministic {d:.1f} min (success {ds:.3f}), sampled {s:.1f} min (success {ss:.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
