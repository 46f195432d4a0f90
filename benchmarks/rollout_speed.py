"""Rollout speed of the policies against the raw batched env, in one run.

Run:  python benchmarks/rollout_speed.py [--missions 38] [--starts 10] [--repeats 3] [--profile N]

The episode set is :func:`agents.evaluation.rollout.run_policy`'s over the retrieval family: ``--missions``
missions drawn from the issue's ranges (the paper's case first; :func:`agents.evaluation.missions.training_set`,
with its start half-widths) x ``--starts`` seeded starts each, all in one :class:`TetherBatch`
(38 x 10 = 380 episodes by default). Rows:

(a) env:    the raw batched env replaying the actions the shipped policy chose, through
            run_policy's own loop (the same alive rows, steps and bookkeeping, no policy).
(b) law:    ``agents.rate_tracking.RateTrackingPolicy`` (the tuned law) through run_policy.
(c) policy: the shipped retrieval policy ``agents/pretrained/ppo_es_TetherRetrieve-v0``
            (a PPO residual on the tuned law) through run_policy.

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
import pstats
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agents.evaluation.missions import family_params, training_set  # noqa: E402
from agents.evaluation.rollout import run_policy  # noqa: E402
from agents.evaluation.scores import box_distance  # noqa: E402
from agents.loading import load_policy  # noqa: E402
from agents.rate_tracking import RateTrackingPolicy  # noqa: E402
from tether_env.envs.tether_vector import TetherBatch  # noqa: E402

SCENARIO = "retrieve"
POLICY_DIR = ROOT / "agents" / "pretrained" / "ppo_es_TetherRetrieve-v0"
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


def episode_set(n_missions: int, n_starts: int) -> tuple[list[tuple[float, float]], dict]:
    if n_missions < 1 or n_starts < 1:
        raise ValueError(f"need --missions >= 1 and --starts >= 1, got {n_missions} and {n_starts}")
    return training_set(SCENARIO, n_missions, SEED)


def run(make_policy: Callable, missions, rand, n_starts: int) -> tuple[float, Recorder, list]:
    """Wall time (s), the recorder and the results of one run_policy rollout."""
    box: dict[str, Recorder] = {}

    def make(fam):
        box["rec"] = Recorder(make_policy(fam))
        return box["rec"]

    t0 = time.perf_counter()
    res = run_policy(make, SCENARIO, missions, n_starts, SEED, rand)
    return time.perf_counter() - t0, box["rec"], res


def replay(actions: list[np.ndarray], missions, rand, n_starts: int) -> tuple[float, int, list]:
    """run_policy's loop with the recorded actions instead of a policy: wall time (s), env steps, results."""
    t0 = time.perf_counter()
    fam = family_params(SCENARIO, rand)
    ms = [{"l0_km": m[0], "lm_km": m[1]} for m in missions for _ in range(n_starts)]
    n = len(ms)
    b = TetherBatch(fam, n)
    b.seed_envs(list(range(n)), [SEED + i for i in range(n)])
    b.reset_envs(np.arange(n), missions=ms)
    alive = np.ones(n, dtype=bool)
    t_end, ok, reason = np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64)
    closest = np.full(n, np.inf)
    steps = k = 0
    with np.errstate(all="ignore"):
        while alive.any():
            idx = np.flatnonzero(alive)
            _, term, trunc = b.step(actions[k], idx)
            k += 1
            steps += idx.size
            d = box_distance(b.state[:, idx], b._params(idx))
            closest[idx] = np.minimum(closest[idx], d)
            end = idx[term | trunc]
            t_end[end] = b.steps[end] * fam.control_interval_min
            ok[end] = b.success[end]
            reason[end] = b.reason[end]
            alive[end] = False
    res = [(bool(ok[i]), float(t_end[i]), int(reason[i]), float(closest[i])) for i in range(n)]
    return time.perf_counter() - t0, steps, res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", type=int, default=38, help="retrieval missions (paper's case first)")
    ap.add_argument("--starts", type=int, default=10, help="seeded starts per mission")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved repeats; the median is printed")
    ap.add_argument("--profile", type=int, default=0, help="print the top N of a cProfile of one policy rollout")
    ap.add_argument("--torch-threads", type=int, default=1, help="torch intra-op threads (0: torch's default)")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.torch_threads < 0:
        ap.error(f"--torch-threads must be >= 0, got {args.torch_threads}")
    if args.torch_threads:
        import torch

        torch.set_num_threads(args.torch_threads)
    missions, rand = episode_set(args.missions, args.starts)
    n_ep = len(missions) * args.starts
    shipped = load_policy(POLICY_DIR)
    rows = {
        "law": lambda fam: RateTrackingPolicy(fam),
        "policy": lambda fam: shipped,
    }
    times: dict[str, list[float]] = {"env": [], "law": [], "policy": []}
    steps: dict[str, int] = {}
    for _ in range(args.repeats):
        for name, make in rows.items():
            dt, rec, res = run(make, missions, rand, args.starts)
            times[name].append(dt)
            steps[name] = rec.env_steps
            if name == "policy":
                dt, n_steps, res_replay = replay(rec.actions, missions, rand, args.starts)
                if res_replay != res:
                    raise RuntimeError("the replay of the recorded actions did not end as the policy's rollout")
                times["env"].append(dt)
                steps["env"] = n_steps
    rate = {k: steps[k] / statistics.median(v) for k, v in times.items()}
    print(f"{n_ep} {SCENARIO} episodes ({len(missions)} missions x {args.starts} starts, run_policy), "
          f"median of {args.repeats} repeats, torch threads {args.torch_threads or 'default'}")
    labels = {"env": "(a) raw batched env, replayed actions", "law": "(b) tuned law (RateTrackingPolicy)",
              "policy": f"(c) shipped policy ({POLICY_DIR.name})"}
    print(f"{'row':<48} {'env steps':>10} {'time s':>8} {'env-steps/s':>12} {'ratio to (a)':>13}")
    for k in ("env", "law", "policy"):
        print(f"{labels[k]:<48} {steps[k]:>10d} {statistics.median(times[k]):>8.3f} {rate[k]:>12,.0f} "
              f"{rate[k] / rate['env']:>13.3f}")
    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        run(rows["policy"], missions, rand, args.starts)
        prof.disable()
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("cumulative").print_stats(args.profile)
        print(out.getvalue())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
