"""Recipes: one command per recommended policy that rebuilds it from scratch, every stage included.

    python train.py recipe TetherRetrieve-v0 --out DIR      # PPO residual, then two ES stages
    python train.py recipe TetherDeploy-v0 --out DIR        # the learned gain selector

A recipe starts from the shipped tuned law (``agents/rate_tracking_gains.json``, itself made by
``python -m agents.tune_classical``; its notes give every command) and runs each stage of the
shipped policy's lineage with the shipped settings, each in ``DIR/<stage>``; the last stage's dir
is the policy, a run dir that ``train.py --evaluate`` and :func:`agents.load_policy` read, and
``DIR/recipe.json`` names it. The same command again skips the finished stages and resumes an
interrupted search stage (an interrupted PPO stage starts again). ``--toy`` runs every stage at a
toy size (seconds), to check the recipe, not to make a policy. ``--seed S`` runs the same recipe
on other seeds (every stage's seed moves by ``S`` minus the shipped one), for an interval over seeds.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from agents.harness.config import int_ge
from tether_env.atomic import write_text_atomic

__all__ = ["RECIPES", "SHIPPED_SEED", "Stage", "TOY", "main", "stage_argv"]


@dataclass(frozen=True)
class Stage:
    """One stage: its engine's command line (``train``: ``train.py``; ``es``; ``selector``), less
    ``--out`` and the model it starts from (the previous stage's dir, for ``es``)."""

    name: str
    engine: str
    argv: tuple[str, ...]

    #: The file a finished stage leaves in its dir.
    DONE_FILE = "train_summary.json"


#: The stages of each recommended policy (agents/pretrained/<name>), with the settings it shipped with.
RECIPES: dict[str, tuple[Stage, ...]] = {
    "TetherRetrieve-v0": (
        Stage("ppo", "train", ("--algo", "ppo", "--env", "TetherRetrieve-v0", "--timesteps", "800000", "--seed", "2",
                               "--es-generations", "0", "--eval-missions", "40", "--no-progress")),
        Stage("es1", "es", ("--seed", "2", "--generations", "48", "--popsize", "10", "--sigma0", "0.02",
                            "--missions", "360", "--validation-missions", "400", "--no-evaluate")),
        Stage("es2", "es", ("--seed", "5", "--generations", "16", "--popsize", "10", "--sigma0", "0.01",
                            "--missions", "340", "--paper-starts", "40", "--validation-missions", "400")),
    ),
    "TetherDeploy-v0": (
        Stage("selector", "selector", ("--env", "TetherDeploy-v0", "--seed", "0", "--episodes", "6000", "--paper-starts", "600",
                                       "--steps", "6000", "--check-every", "500")),
    ),
}

#: The recipe seed of each shipped policy: a stage's ``--seed`` is its own value above plus
#: (``--seed`` - this), so ``--seed`` moves every stage's seed together and the default is the shipped run.
SHIPPED_SEED = {"TetherRetrieve-v0": 2, "TetherDeploy-v0": 0}

#: The toy size: flag -> value (flags a stage does not have are left out), plus flags added to a stage.
#: An ES stage at toy size scores and validates its start only (the engine's own tests run generations).
TOY = {"--timesteps": "4096", "--generations": "0", "--popsize": "4", "--missions": "2", "--paper-starts": "1",
       "--validation-missions": "1", "--eval-missions": "2", "--episodes": "6", "--steps": "20", "--check-every": "20"}
TOY_EXTRA = {"train": (("--val-freq", "0"), ("--eval-missions", "2"), ("--eval-episodes", "2")),
             "selector": (("--no-evaluate",),), "es": (("--no-evaluate",),)}


def stage_argv(stage: Stage, out: Path, prev: Path | None, toy: bool = False, workers: int = 1,
               seed_shift: int = 0) -> list[str]:
    """The stage's engine command line, writing ``out`` (and starting from ``prev``); an ES stage
    runs on ``workers`` local worker processes; ``seed_shift`` is added to the stage's ``--seed``."""
    argv = list(stage.argv)
    if seed_shift and "--seed" in argv:
        i = argv.index("--seed") + 1
        argv[i] = str(int(argv[i]) + seed_shift)
    if toy:
        argv = [TOY.get(argv[i - 1], a) if i and argv[i - 1] in TOY else a for i, a in enumerate(argv)]
        if stage.engine == "es" and "--paper-starts" not in argv:
            argv += ["--paper-starts", TOY["--paper-starts"]]
        for flag, *value in TOY_EXTRA.get(stage.engine, ()):
            if flag not in argv:
                argv += [flag, *value]
    argv += ["--out", str(out)]
    if stage.engine == "es":
        argv += ["--model", str(prev)] + (["--workers", str(workers)] if workers > 1 else [])
    if stage.engine == "train":
        argv += ["--force"]  # an interrupted PPO stage starts again in its own dir
    if stage.engine == "selector" and (out / "dataset.npz").is_file():
        argv += ["--resume"]  # an interrupted fit reuses the flown episodes
    return argv


def _run(stage: Stage, argv: list[str]) -> int:
    if stage.engine == "train":
        from agents.harness.cli import main as engine
    elif stage.engine == "es":
        from agents.harness.es import main as engine
    else:
        from agents.harness.selector import main as engine
    return int(engine(argv) or 0)


def main(argv: Sequence[str] | None = None, prog: str = "python -m agents.harness.recipes") -> int:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    ap.add_argument("env", choices=sorted(RECIPES), help="the env whose recommended policy to rebuild")
    ap.add_argument("--out", type=Path, required=True, help="the recipe's dir: one dir per stage, and recipe.json")
    ap.add_argument("--toy", action="store_true", help="every stage at a toy size (checks the recipe in seconds)")
    ap.add_argument("--workers", type=int_ge(1), default=1, help="worker processes of each ES stage (default 1)")
    ap.add_argument("--seed", type=int_ge(0), default=None,
                    help="the recipe seed: every stage's seed moves with it (default: the shipped run's, "
                         f"{', '.join(f'{k} {v}' for k, v in SHIPPED_SEED.items())})")
    ap.add_argument("--dry-run", action="store_true", help="print the stages' commands and run nothing")
    args = ap.parse_args(argv)
    from agents.harness.rundir import check_out_dir

    try:  # before any stage: an --out no directory can be made in fails now, in one line
        check_out_dir(args.out)
    except ValueError as e:
        ap.error(str(e))
    stages = RECIPES[args.env]
    shift = 0 if args.seed is None else args.seed - SHIPPED_SEED[args.env]
    prev: Path | None = None
    record = {"env_id": args.env, "toy": args.toy, "seed": SHIPPED_SEED[args.env] + shift, "stages": []}
    for st in stages:
        out = args.out / st.name
        cmd = stage_argv(st, out, prev, args.toy, args.workers, shift)
        shown = {"train": "python train.py", "es": "python -m agents.harness.es",
                 "selector": "python -m agents.harness.selector"}[st.engine]
        record["stages"].append({"name": st.name, "command": f"{shown} {' '.join(cmd)}", "dir": str(out)})
        if args.dry_run:
            print(record["stages"][-1]["command"])
        elif (out / Stage.DONE_FILE).is_file():
            print(f"[recipe] {st.name}: done ({out})", flush=True)
        else:
            print(f"[recipe] {st.name}: {record['stages'][-1]['command']}", flush=True)
            rc = _run(st, cmd)
            if rc:
                print(f"[recipe] {st.name} ended with status {rc}; the same command resumes the recipe", flush=True)
                return rc
        prev = out
    record["policy"] = str(prev)
    if not args.dry_run:
        write_text_atomic(args.out / "recipe.json", json.dumps(record, indent=2) + "\n")
        print(f"[recipe] the policy: {prev} (python train.py --evaluate {prev})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
