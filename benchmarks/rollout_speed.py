"""Rollout speed of the policies against the raw batched env, in one run.

Run:  python benchmarks/rollout_speed.py [--env TetherRetrieve-v0] [--policy DIR] [--missions 38] [--starts 10]
                                         [--repeats 3] [--profile N] [--torch-threads 1]

The episode set is :func:`agents.evaluation.rollout.run_policy`'s over the env's family:
``--missions`` missions drawn from the mission ranges (the paper's case first;
:func:`agents.evaluation.missions.training_set`, with its start half-widths) x ``--starts`` seeded
starts each, all in one :class:`TetherBatch` (38 x 10 = 380 episodes by default). Rows:

(a) env:    the raw batched env replaying the actions the policy chose, through run_policy itself
            (a policy that plays them back: the same alive rows, steps and bookkeeping, no network
            and no law).
(b) law:    ``agents.rate_tracking.RateTrackingPolicy`` (the tuned law) through run_policy.
(c) policy: ``--policy`` (default: the env's recommended policy, ``agents.loading.RECOMMENDED``:
            ``agents/pretrained/ppo_es_TetherRetrieve-v0``, a PPO residual on the tuned law, for
            retrieval) through run_policy, built for the rollout's family of missions as the ES and
            the validation build it (:func:`policy_factory`).

Each prints env-steps/s (the env steps summed over the alive rows of every batch step, over the
wall time, median of ``--repeats`` interleaved repeats) and its ratio to (a). The replay is checked
to end every episode as the policy's rollout did. ``--profile N`` then prints the top N functions by
cumulative time of one policy rollout (cProfile).

``--torch-threads`` (default 1) sets torch's intra-op threads: on a small shared machine torch's
default (one per core) spins against the other load, and a (380, 64) layer then takes ~10 ms
instead of ~80 us, which would time the contention, not the rollout.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.evaluation.missions import training_set  # noqa: E402
from agents.evaluation.rollout import run_policy  # noqa: E402
from agents.loading import PRETRAINED_DIR, RECOMMENDED, find_run_files, read_config  # noqa: E402
from agents.rate_tracking import RateTrackingPolicy  # noqa: E402
from tether_env import env_scenario  # noqa: E402

SEED = 0


class Recorder:
    """A policy that records the actions (and rows) another one chose; ``set_rows`` passes through."""

    def __init__(self, policy: Any):
        self.policy = policy
        self.actions: list[np.ndarray] = []
        self.env_steps = 0

    def set_rows(self, idx: np.ndarray) -> None:
        if hasattr(self.policy, "set_rows"):
            self.policy.set_rows(idx)

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        a, s = self.policy.predict(obs, deterministic=deterministic)
        self.actions.append(np.asarray(a).reshape(len(obs), -1)[:, 0].copy())
        self.env_steps += len(obs)
        return a, s


class Replay:
    """A policy that plays back recorded actions, one batch step after another (row (a))."""

    def __init__(self, actions: list[np.ndarray]):
        self.actions = actions
        self.k = 0

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        a = self.actions[self.k]
        self.k += 1
        if len(a) != len(obs):
            raise RuntimeError(f"replay step {self.k - 1}: {len(obs)} rows alive, {len(a)} actions recorded")
        return a, None


def episode_set(scenario: str, n_missions: int, n_starts: int) -> tuple[list[tuple[float, float]], dict]:
    """The missions and start half-widths of the benchmark (seed :data:`SEED`)."""
    if n_missions < 1 or n_starts < 1:
        raise ValueError(f"need --missions >= 1 and --starts >= 1, got {n_missions} and {n_starts}")
    return training_set(scenario, n_missions, SEED)


def policy_factory(policy_dir: Path) -> Callable[[Any], Any]:
    """``make(family_params)`` of a saved policy, built for the rollout's family as the ES and the
    validation build it: a gain selector on the family, an SB3 run's model and statistics (loaded
    once) with its action map on the family."""
    from agents.action_map import ResidualMixer
    from agents.gain_selector import GainSelectorPolicy
    from agents.learned import LearnedPolicy
    from agents.loading import SELECTOR_MODEL_FILE, load_policy

    files = find_run_files(policy_dir)
    if files.model.name == SELECTOR_MODEL_FILE:
        return lambda fam: GainSelectorPolicy(fam, files.model)
    cfg = read_config(files.config)
    loaded = load_policy(policy_dir)
    return lambda fam: LearnedPolicy(loaded.model, loaded.obs_norm, name=loaded.name, obs_dim=loaded.obs_dim,
                                     residual=ResidualMixer.from_config(fam, cfg))


def run(make_policy: Callable, scenario: str, missions, rand, n_starts: int) -> tuple[float, Recorder, list]:
    """Wall time (s), the recorder and the results of one run_policy rollout."""
    box: dict[str, Recorder] = {}

    def make(fam):
        box["rec"] = Recorder(make_policy(fam))
        return box["rec"]

    t0 = time.perf_counter()
    res = run_policy(make, scenario, missions, n_starts, SEED, rand)
    return time.perf_counter() - t0, box["rec"], res


def replay(actions: list[np.ndarray], scenario: str, missions, rand, n_starts: int) -> tuple[float, int, list]:
    """run_policy with the recorded actions instead of a policy: wall time (s), env steps, results."""
    t0 = time.perf_counter()
    res = run_policy(lambda fam: Replay(actions), scenario, missions, n_starts, SEED, rand)
    return time.perf_counter() - t0, sum(len(a) for a in actions), res


def measure(env_id: str, policy_dir: Path, n_missions: int, n_starts: int, repeats: int,
            law: bool = True) -> dict[str, tuple[int, float]]:
    """``{row: (env steps, median wall time s)}`` of the rows ``"env"``, ``"policy"`` (and ``"law"``),
    interleaved ``repeats`` times; RuntimeError if a replay does not end as the policy's rollout."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    scenario = env_scenario(env_id)
    missions, rand = episode_set(scenario, n_missions, n_starts)
    make_policy = policy_factory(policy_dir)
    rows: dict[str, Callable] = {"law": RateTrackingPolicy} if law else {}
    rows["policy"] = make_policy
    times: dict[str, list[float]] = {"env": [], **{k: [] for k in rows}}
    steps: dict[str, int] = {}
    for _ in range(repeats):
        for name, make in rows.items():
            dt, rec, res = run(make, scenario, missions, rand, n_starts)
            times[name].append(dt)
            steps[name] = rec.env_steps
            if name == "policy":
                dt, n_steps, res_replay = replay(rec.actions, scenario, missions, rand, n_starts)
                if res_replay != res:
                    raise RuntimeError("the replay of the recorded actions did not end as the policy's rollout")
                times["env"].append(dt)
                steps["env"] = n_steps
    return {k: (steps[k], statistics.median(v)) for k, v in times.items()}


def set_torch_threads(n: int) -> None:
    """``torch.set_num_threads(n)`` (0: torch's default); torch is imported only when asked for."""
    if n:
        import torch

        torch.set_num_threads(n)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="TetherRetrieve-v0", choices=sorted(RECOMMENDED), help="the env (its episodes)")
    ap.add_argument("--policy", type=Path, default=None, help="policy run dir (default: the env's recommended one)")
    ap.add_argument("--missions", type=int, default=38, help="missions (paper's case first)")
    ap.add_argument("--starts", type=int, default=10, help="seeded starts per mission")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved repeats; the median is printed")
    ap.add_argument("--profile", type=int, default=0, help="print the top N of a cProfile of one policy rollout")
    ap.add_argument("--torch-threads", type=int, default=1, help="torch intra-op threads (0: torch's default)")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.torch_threads < 0:
        ap.error(f"--torch-threads must be >= 0, got {args.torch_threads}")
    set_torch_threads(args.torch_threads)
    policy_dir = args.policy or PRETRAINED_DIR / RECOMMENDED[args.env]
    scenario = env_scenario(args.env)
    try:
        res = measure(args.env, policy_dir, args.missions, args.starts, args.repeats)
    except ValueError as e:
        ap.error(str(e))
    rate = {k: s / t for k, (s, t) in res.items()}
    print(f"{args.missions * args.starts} {scenario} episodes ({args.missions} missions x {args.starts} starts, "
          f"run_policy), median of {args.repeats} repeats, torch threads {args.torch_threads or 'default'}, "
          f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    labels = {"env": "(a) raw batched env, replayed actions", "law": "(b) tuned law (RateTrackingPolicy)",
              "policy": f"(c) policy ({policy_dir.name})"}
    print(f"{'row':<48} {'env steps':>10} {'time s':>8} {'env-steps/s':>12} {'ratio to (a)':>13}")
    for k in ("env", "law", "policy"):
        print(f"{labels[k]:<48} {res[k][0]:>10d} {res[k][1]:>8.3f} {rate[k]:>12,.0f} {rate[k] / rate['env']:>13.3f}")
    if args.profile:
        missions, rand = episode_set(scenario, args.missions, args.starts)
        make = policy_factory(policy_dir)
        prof = cProfile.Profile()
        prof.enable()
        run(make, scenario, missions, rand, args.starts)
        prof.disable()
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("cumulative").print_stats(args.profile)
        print(out.getvalue())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
