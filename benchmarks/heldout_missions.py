"""Saved policies against the tuned law on many fresh missions, paired mission by mission.

The comparison's mission set has 40 missions; this flies ``--missions`` more, drawn like the
classical tuner's training missions (``agents.tune_classical.training_set``: the mission ranges
and the comparison's start widths) on reset seeds ``--seed..``, which must stay clear of the
classical tuning, validation and evaluation blocks (``agents.evaluation.seeds.reserved_seeds``; checked).
ES training episodes use ``4000 + 100000 s + 1000 g``.. (seed s, generation g), and the selector's
``10000000``..; the default 9500 shares reset seeds only with ES seed 0's generation-5 paper starts,
which are other episodes (the paper's mission, other start widths). Per policy it prints the success rate, the success-weighted mission time (a
failure or time-out counts as ``max_time_min``) and the mean paired difference from the law with
its 95 % paired t-interval (``agents.harness.report.paired_difference``, the comparison's verdict
statistic), on how many missions it is faster or slower (by more than 0.05 min),
its worst loss and on how many missions it loses more than 20 min (a whole out-of-plane crossing,
about 22 min, is the usual size of a jump). ``--region L0LO:L0HI,LMLO:LMHI`` (km) draws the missions
from a box inside the mission ranges instead, to look at one corner.

Usage: ``python benchmarks/heldout_missions.py --env TetherDeploy-v0 --missions 400 --seed 9500
runs/selector_deploy/seed0 runs/selector_deploy/seed1 runs/selector_deploy/seed2``
"""

from __future__ import annotations

import argparse

import numpy as np

from agents.evaluation.missions import parse_region, training_set
from agents.evaluation.rollout import run_policy
from agents.evaluation.seeds import check_clear
from agents.harness.report import paired_difference
from agents.loading import load_policy
from agents.rate_tracking import RateTrackingPolicy
from tether_env import env_scenario
from tether_env.envs.core import make_params


def mission_times(make_policy, scenario: str, n: int, seed: int, region: tuple | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(success, success-weighted time in min) per mission of ``training_set(scenario, n, seed, region=region)``."""
    missions, rand = training_set(scenario, n, seed, region=region)
    res = run_policy(make_policy, scenario, missions, 1, seed, rand)
    ok = np.array([r[0] for r in res])
    return ok, np.where(ok, [r[1] for r in res], make_params(scenario).max_time_min)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("models", nargs="*", help="saved policies (run dirs) to compare with the law")
    ap.add_argument("--env", required=True, choices=("TetherDeploy-v0", "TetherRetrieve-v0"))
    ap.add_argument("--missions", type=int, default=400)
    ap.add_argument("--seed", type=int, default=9500,
                    help="first reset seed, clear of the tuning, validation and evaluation blocks (checked)")
    ap.add_argument("--region", default=None, help="L0LO:L0HI,LMLO:LMHI in km: draw the missions from this box")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)  # as in training, ES and train.py --evaluate: the same rounding on any machine
    if args.missions < 2:
        ap.error(f"--missions must be >= 2, got {args.missions}")
    if args.seed < 0:
        ap.error(f"--seed must be >= 0, got {args.seed}")
    try:
        check_clear([range(args.seed, args.seed + args.missions)], {}, "--seed", kind="reset seeds")
    except ValueError as e:
        ap.error(str(e))
    sc = env_scenario(args.env)
    try:
        region = None if args.region is None else parse_region(args.region, sc)
    except ValueError as e:
        ap.error(str(e))
    try:  # every policy loads before any episode flies
        policies = {path: load_policy(path, env_id=args.env) for path in args.models}
    except (ValueError, FileNotFoundError) as e:
        ap.error(str(e))
    law_ok, law_t = mission_times(lambda fam: RateTrackingPolicy(fam), sc, args.missions, args.seed, region)
    where = "" if region is None else f", l0 in {list(region[0])} km, lm in {list(region[1])} km"
    print(f"{args.missions} missions of {args.env}{where}, reset seeds {args.seed}..{args.seed + args.missions - 1}")
    print(f"{'law (rate_tracking)':40s} success {law_ok.mean():.3f}, success-weighted {law_t.mean():6.1f} min")
    for path, pol in policies.items():
        ok, t = mission_times(lambda fam: pol, sc, args.missions, args.seed, region)
        d = t - law_t
        pd = paired_difference(t, law_t, 0.95)
        print(f"{path:40s} success {ok.mean():.3f}, success-weighted {t.mean():6.1f} min; against the law "
              f"{pd['mean']:+.2f} +- {pd['ci_high'] - pd['mean']:.2f} min per mission (95 % t-interval), "
              f"faster on {int(np.sum(d < -0.05))}, slower on "
              f"{int(np.sum(d > 0.05))}; worst loss {d.max():.1f} min, losses over 20 min {int(np.sum(d > 20.0))}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
