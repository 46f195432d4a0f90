#!/usr/bin/env python
"""Seconds per ES generation with the shipped retrieval settings, this tree against another checkout.

The shipped retrieval policy's last ES stage flies popsize 10, 340 missions and 40 paper starts a
candidate and validates each generation's mean on 400 missions. This runs that stage's command
(``python -m agents.harness.es``, ES seed 5, sigma 0.01, from the shipped retrieval policy) for
``--short`` and for ``--long`` generations in each tree, alternating the trees run by run, and
gives a generation's time as ``(T_long - T_short) / (long - short)``: the candidates, the
validation of the generation's mean and the search's own bookkeeping, without the start-up and
the validation of the start that every run pays once. ``--other`` is another checkout of this
project (``git worktree add DIR <commit>``), run with its own code (``cwd`` and ``PYTHONPATH``
its dir) and its own copy of the shipped policy; without it, only this tree is timed.

    git worktree add /tmp/before e1f301e
    python benchmarks/es_generation.py --other /tmp/before

It prints one row per run and, per tree, the generation time (median over ``--repeats``), the
ratio of the two and the load average at the start and at the end.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Where a checkout keeps the shipped retrieval policy (the package's dir, or an older tree's models/).
MODEL_DIRS = ("agents/pretrained/ppo_es_TetherRetrieve-v0", "models/ppo_es_TetherRetrieve-v0")
#: The shipped retrieval policy's last ES stage (agents/pretrained/ppo_es_TetherRetrieve-v0/command.txt).
SETTINGS = ("--seed", "5", "--popsize", "10", "--sigma0", "0.01", "--missions", "340", "--paper-starts", "40",
            "--validation-missions", "400", "--no-evaluate")


def model_dir(tree: Path) -> Path:
    """The shipped retrieval policy in ``tree`` (ValueError if neither known dir is there)."""
    for d in MODEL_DIRS:
        if (tree / d / "model.zip").is_file() or (tree / d / "policy.npz").is_file():
            return tree / d
    raise ValueError(f"{tree}: no shipped retrieval policy at {' or '.join(MODEL_DIRS)}")


def run(tree: Path, generations: int) -> float:
    """Wall seconds of one ES run of ``generations`` generations with the tree's own code."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "agents.harness.es", "--model", str(model_dir(tree)), "--out", str(Path(tmp) / "es"),
               "--generations", str(generations), *SETTINGS]
        env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
        t0 = time.perf_counter()
        subprocess.run(cmd, cwd=tree, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--other", type=Path, default=None, help="another checkout to time beside this one")
    ap.add_argument("--short", type=int, default=1, help="generations of the short run (default 1)")
    ap.add_argument("--long", type=int, default=3, help="generations of the long run (default 3)")
    ap.add_argument("--repeats", type=int, default=1, help="runs of each length per tree (default 1)")
    args = ap.parse_args(argv)
    if not 1 <= args.short < args.long:
        ap.error(f"--short and --long must satisfy 1 <= short < long, got {args.short} and {args.long}")
    if args.repeats < 1:
        ap.error(f"--repeats must be >= 1, got {args.repeats}")
    trees = {"this tree": ROOT}
    if args.other is not None:
        try:
            model_dir(args.other.resolve())
        except ValueError as e:
            ap.error(str(e))
        trees["other"] = args.other.resolve()
    load0 = os.getloadavg()
    per_gen: dict[str, list[float]] = {k: [] for k in trees}
    print("| run | tree | generations | wall [s] |\n|---|---|---:|---:|")
    n = 0
    for _ in range(args.repeats):
        t = {}
        for g in (args.short, args.long):
            for name, tree in trees.items():  # alternate the trees, so that a change of load hits both
                n += 1
                t[name, g] = run(tree, g)
                print(f"| {n} | {name} | {g} | {t[name, g]:.1f} |", flush=True)
        for name in trees:
            per_gen[name].append((t[name, args.long] - t[name, args.short]) / (args.long - args.short))
    load1 = os.getloadavg()
    print()
    for name, tree in trees.items():
        print(f"{name} ({tree}): {statistics.median(per_gen[name]):.1f} s a generation "
              f"(runs: {', '.join(f'{v:.1f}' for v in per_gen[name])})")
    if "other" in trees:
        print(f"other / this tree: {statistics.median(per_gen['other']) / statistics.median(per_gen['this tree']):.2f}x")
    print(f"load average (1, 5, 15 min): {' '.join(f'{v:.2f}' for v in load0)} at the start, "
          f"{' '.join(f'{v:.2f}' for v in load1)} at the end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
