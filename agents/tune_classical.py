"""Tune the rate-tracking law's gains with CMA-ES on training seeds only, on the project's study
engine (:mod:`agents.harness.tuning`: one storage, workers, heartbeat, retry and signals).

Usage::

    python -m agents.tune_classical --scenario deploy --trials 300 --missions 12 --starts 2 \
        --paper-starts 4 --exact 1 --out runs/classical_deploy --workers 2 --write

``--trials`` is the study's total; the same command again resumes the study (``study.db`` in
``--out``, or ``--storage URL``, e.g. a PostgreSQL database that workers on other machines share).

The objective is the success-weighted mission time on a seeded training set of missions (drawn
from the mission ranges) and randomized starts, plus randomized and exact starts of the
paper's case (``--paper-starts``, ``--exact``): each episode scores its mission time
if it succeeds and ``max_time_min + FAIL_EXTRA_MIN`` if not; the mean is minimized. The episodes
run on the env's own batched step (:class:`tether_env.envs.tether_vector.TetherBatch`).
With ``--deadline-min T`` the episodes are cut at T min, so only a success by T counts, and the
shaping of the others follows the least box distance held over a whole hold window (how close
the episode came to a success): this finds faster basins that the full-length score, flat
between the out-of-plane libration's zero crossings, does not lead to.
Training seeds start at 1000; the final comparison uses other seeds (see the harness).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from agents.evaluation.missions import paper_case, parse_region, training_set
from agents.evaluation.rollout import check_deadline
from agents.evaluation.scores import score
from agents.evaluation.seeds import TUNING_SEED
from agents.evaluation.sets import run_training_set
from agents.harness.rundir import check_out_dir
from agents.harness.tuning import (
    StorageUnreachable,
    WorkersLost,
    _safe_url,
    add_study_arguments,
    check_resume,
    enqueue_fixed,
    open_study,
    run_study,
    study_config,
    write_trials_csv,
)
from agents.rate_tracking import GAINS_FILE, RateTrackingGains, RateTrackingPolicy, check_region, in_region
from agents.safe_io import parse_json_limited
from tether_env.atomic import write_text_atomic
from tether_env.envs.core import MISSION_RANGES_KM, make_params

#: Search box of each gain: (low, high, log scale). Gains not searched keep their class default.
_COMMON_SPACE = {
    "c": (0.005, 5.0, True),
    "taper": (1.2, 20.0, True),
    "k_theta": (-2.0, 2.0, False),
    "k_dtheta": (-2.0, 2.0, False),
    "g_phi": (0.0, 2.0, False),
    "eps": (1e-5, 1e-1, True),
    "u_max": (0.1, 50.0, True),
    "k_d": (0.3, 100.0, True),
    "phi_fade": (0.0, 1.0, False),
    "phi_off": (0.0, 0.4, False),
}
SEARCH_SPACES = {
    # Deploying: the phase-gated payout (burst, hold, finish on the forward swing).
    "deploy": {**_COMMON_SPACE, "kp": (0.0, 5.0, False), "gate_s0": (-1.0, 0.5, False), "gate_w": (0.02, 1.0, True),
               "gate_dth": (-1.0, 1.0, False), "hold_frac": (0.0, 0.9, False), "a_hold": (0.02, 1.0, True),
               "brake_frac": (0.0, 1.0, False)},
    # Retrieving: k_theta >= 0, since a log rate that reels in faster as the lead grows tumbles
    # the tether to Theta = 180 deg from an exact start.
    "retrieve": {**_COMMON_SPACE, "k_theta": (0.0, 2.0, False), "phi_a0": (0.0, 0.3, False)},
}
SEARCH_SPACE = SEARCH_SPACES["deploy"]  # the deploy space, as before

#: CMA-ES starting gains (inside the search boxes). Deploying: a hand-set phase law (brake the burst
#: to half the mission length, hold, pay out once sin Theta > -0.12 on the forward swing).
DEFAULT_X0 = {
    "deploy": RateTrackingGains(c=0.01, kp=1.5, k_d=10.0, g_phi=0.0, gate_s0=-0.12, gate_w=0.05,
                                hold_frac=0.5, a_hold=0.3, u_max=5.0),
    "retrieve": RateTrackingGains(c=0.25),
}


def objective_value(gains: RateTrackingGains, scenario: str, missions, rand, n_starts: int, seed: int,
                    paper_starts: int = 0, exact: int = 0, deadline_min: float | None = None) -> tuple[float, float]:
    """(score, success rate) of the law with ``gains`` on :func:`run_training_set`'s episodes; with
    ``deadline_min``, each episode cut at that time (see :func:`run_policy`)."""
    res = run_training_set(lambda fam: RateTrackingPolicy(fam, gains), scenario, missions, rand, n_starts, seed,
                           paper_starts, exact, deadline_min)
    t_max = make_params(scenario).max_time_min if deadline_min is None else deadline_min
    return score(res, t_max), float(np.mean([r[0] for r in res]))


class ClassicalObjective:
    """One CMA-ES trial of the law's gains: the score of :func:`objective_value` on the tuning set
    (picklable, for the study's spawned workers)."""

    def __init__(self, scenario: str, missions, rand, starts: int, seed: int, paper_starts: int, exact: int,
                 deadline_min: float | None, x0: dict, space: dict):
        self.scenario, self.missions, self.rand, self.starts, self.seed = scenario, missions, rand, starts, seed
        self.paper_starts, self.exact, self.deadline_min, self.x0, self.space = paper_starts, exact, deadline_min, x0, space

    def __call__(self, trial: Any) -> float:
        kw = {**self.x0, **{k: trial.suggest_float(k, lo, hi, log=log) for k, (lo, hi, log) in self.space.items()}}
        val, succ = objective_value(RateTrackingGains(**kw), self.scenario, self.missions, self.rand, self.starts,
                                    self.seed, self.paper_starts, self.exact, self.deadline_min)
        trial.set_user_attr("success_rate", succ)
        if trial.number % 10 == 0:
            print(f"[tune] trial {trial.number}: {val:.2f} min-score, success {succ:.2f}", flush=True)
        return val


def main(argv: list[str] | None = None, prog: str = "python -m agents.tune_classical") -> int:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", choices=("deploy", "retrieve"), required=True)
    ap.add_argument("--trials", type=int, default=200, help="the study's total of CMA-ES trials, over all workers and machines; "
                    "the same command again resumes it (default 200; 0 with --write: write the stored study's best)")
    ap.add_argument("--missions", type=int, default=12,
                    help="training missions per trial (paper case first); 0 with --exact or --paper-starts: the paper's case only")
    ap.add_argument("--starts", type=int, default=2, help="randomized starts per mission")
    ap.add_argument("--paper-starts", type=int, default=0, help="randomized paper-case starts added to the set")
    ap.add_argument("--exact", type=int, default=0, help="weight (copies) of the exact paper start in the set")
    ap.add_argument("--sigma0", type=float, default=0.3, help="CMA-ES starting step (default 0.3)")
    ap.add_argument("--seed", type=int, default=TUNING_SEED, help="training seed (disjoint from evaluation seeds)")
    ap.add_argument("--l0-min-km", type=float, default=0.0,
                    help="tune a gain-schedule entry: missions with l0 >= this (km; 0: the base gains)")
    ap.add_argument("--region", default=None, metavar="L0LO:L0HI,LMLO:LMHI",
                    help="tune a gain region: missions with L0LO <= l0 <= L0HI and LMLO <= lm <= LMHI (km); "
                         "--write stores it in the file's 'regions' list")
    ap.add_argument("--deadline-min", type=float, default=None, metavar="T",
                    help="cut every episode at T min: only a success by T counts, and the others are shaped by "
                         "the closest they held the box over a hold window (default: the env's max_time_min)")
    ap.add_argument("--popsize", type=int, default=None, help="CMA-ES population (default: CMA-ES's own, 4 + 3 ln n)")
    ap.add_argument("--sampler-seed", type=int, default=None, help="CMA-ES seed (default: --seed)")
    ap.add_argument("--out", type=Path, default=None, help="the study's directory: study.db (the default storage), trials.csv "
                    "and best_gains.json (default runs/<study name>)")
    ap.add_argument("--x0", default=None, help="JSON dict of starting gains (default: the class defaults)")
    ap.add_argument("--write", action="store_true", help=f"write the best gains into {GAINS_FILE.name}")
    add_study_arguments(ap)
    ap.add_argument("--note", default=None, help="with --write: the entry's note (how the study ran); "
                    "without it, an existing note of the entry is kept under 'previous_note'")
    args = ap.parse_args(argv)
    for name in ("trials", "missions", "starts", "paper_starts", "exact"):
        low = 1 if name == "starts" else 0
        if getattr(args, name) < low:
            ap.error(f"--{name.replace('_', '-')} must be >= {low}, got {getattr(args, name)}")
    if not (args.missions or args.paper_starts or args.exact):
        ap.error("--missions 0 needs --exact or --paper-starts (the training set would be empty)")
    if not args.sigma0 > 0:
        ap.error(f"--sigma0 must be > 0, got {args.sigma0}")
    try:
        check_deadline(args.scenario, args.deadline_min)
    except ValueError as e:
        ap.error(f"--deadline-min: {e}")
    if args.popsize is not None and args.popsize < 2:
        ap.error(f"--popsize must be >= 2, got {args.popsize}")
    for name in ("seed", "sampler_seed"):
        if getattr(args, name) is not None and getattr(args, name) < 0:
            ap.error(f"--{name.replace('_', '-')} must be an integer >= 0, got {getattr(args, name)}")
    r0 = MISSION_RANGES_KM[args.scenario]["l0_km"]
    if not (args.l0_min_km == 0.0 or r0[0] < args.l0_min_km < r0[1]):
        ap.error(f"--l0-min-km must be 0 or inside the l0 range {r0}, got {args.l0_min_km}")
    if args.l0_min_km > paper_case(args.scenario)[0] and (args.paper_starts or args.exact):
        ap.error(f"--l0-min-km {args.l0_min_km} leaves out the paper's case: --paper-starts and --exact must be 0")
    region = None
    if args.region is not None:
        if args.l0_min_km:
            ap.error("--region and --l0-min-km tune different entries: give one of them")
        try:
            region = parse_region(args.region, args.scenario)
        except ValueError as e:
            ap.error(str(e))
        if not in_region(region, *paper_case(args.scenario)) and (args.paper_starts or args.exact):
            ap.error(f"--region {args.region} leaves out the paper's case: --paper-starts and --exact must be 0")
        if not args.missions:
            ap.error("--region needs --missions >= 1")
    space = SEARCH_SPACES[args.scenario]
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    missions, rand = training_set(args.scenario, args.missions, args.seed, args.l0_min_km, region)
    x0 = asdict(DEFAULT_X0[args.scenario])
    if args.x0:
        try:
            given = parse_json_limited(args.x0, "--x0")
            if not isinstance(given, dict):
                raise TypeError(f"got {type(given).__name__}")
            x0 = asdict(RateTrackingGains(**{**x0, **given}))
            if not all(lo <= x0[k] <= hi for k, (lo, hi, _) in space.items()):
                raise ValueError(f"a gain is outside its search box {space}")
        except (ValueError, TypeError) as e:  # bad JSON, an unknown gain or a bad value
            ap.error(f"--x0 must be a JSON dict of RateTrackingGains fields {list(x0)}: {e}")
    name = (f"rate_tracking_{args.scenario}" + (f"_l0_min_{args.l0_min_km:g}km" if args.l0_min_km else "")
            + (f"_region_{args.region}" if region else "")
            + (f"_deadline_{args.deadline_min:g}min" if args.deadline_min is not None else ""))
    out = args.out or Path("runs") / (args.study_name or name).replace(":", "-").replace(",", "_")
    try:
        check_out_dir(out)
        out.mkdir(parents=True, exist_ok=True)
        tcfg = study_config(args, out, name, n_trials=max(args.trials, 1), sampler="cmaes", pruner="none",
                            n_evaluations=1, seed=args.seed if args.sampler_seed is None else args.sampler_seed,
                            sampler_options={"x0": {k: x0[k] for k in space}, "sigma0": args.sigma0, "popsize": args.popsize})
    except (ValueError, OSError) as e:
        ap.error(str(e))
    objective = ClassicalObjective(args.scenario, missions, rand, args.starts, args.seed, args.paper_starts, args.exact,
                                   args.deadline_min, x0, space)
    try:
        study = open_study(tcfg)
        settings = {"scenario": args.scenario, "missions": args.missions, "starts": args.starts, "seed": args.seed,
                    "paper_starts": args.paper_starts, "exact": args.exact, "deadline_min": args.deadline_min,
                    "l0_min_km": args.l0_min_km, "region": args.region, "sigma0": args.sigma0, "popsize": args.popsize,
                    "x0": {k: x0[k] for k in space}}
        check_resume(study, settings)
        if not study.trials:
            enqueue_fixed(study, [{k: x0[k] for k in space}])  # CMA-ES's first trial: its start
        print(f"[tune] study {tcfg.study_name!r} on {_safe_url(tcfg.storage_url)}: {args.trials} trials in total, "
              f"{tcfg.workers} local worker(s), {len(missions)} missions x {args.starts} starts", flush=True)
        reports = []
        if args.trials:
            study, reports = run_study(tcfg, objective)
    except (StorageUnreachable, ValueError) as e:
        ap.error(str(e))
    except WorkersLost as e:
        print(f"{ap.prog}: {e}", file=sys.stderr)
        return 1
    write_trials_csv(study, out / "trials.csv")
    if not any(t.state.name == "COMPLETE" for t in study.trials):
        ap.error("the study has no completed trial; run some (--trials N) or name a --storage that has them")
    best = RateTrackingGains(**{**x0, **study.best_trial.params})
    result = {"scenario": args.scenario, "score": study.best_value, "gains": asdict(best)}
    write_text_atomic(out / "best_gains.json", json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))
    if args.write:
        data = json.loads(GAINS_FILE.read_text()) if GAINS_FILE.exists() else {}
        n_done = sum(t.state.name == "COMPLETE" for t in study.trials)
        entry = {"gains": asdict(best), "score_min": study.best_value,
                 "training_success_rate": study.best_trial.user_attrs["success_rate"],
                 "trials": n_done, "missions": args.missions, "starts": args.starts, "seed": args.seed,
                 "paper_starts": args.paper_starts, "exact": args.exact,
                 "objective": "success-weighted mission time (min) + shaping, agents.evaluation.scores.score"
                 + (f", episodes cut at {args.deadline_min:g} min (--deadline-min)" if args.deadline_min is not None else "")}
        if args.deadline_min is not None:
            entry["deadline_min"] = args.deadline_min
        old = data.get(args.scenario, {})
        if region:
            prev = next((e for e in old.get("regions", []) if check_region(e["l0_km"], e["lm_km"]) == region), None)
        elif args.l0_min_km:
            prev = next((e for e in old.get("schedule", []) if e["l0_min_km"] == args.l0_min_km), None)
        else:
            prev = old
        if args.note is not None:
            entry["note"] = args.note
        elif prev and "note" in prev:  # the note was written by hand: never drop it silently
            entry["previous_note"] = prev["note"]
        if region:
            regs = [e for e in old.get("regions", []) if check_region(e["l0_km"], e["lm_km"]) != region]
            old["regions"] = regs + [{"l0_km": list(region[0]), "lm_km": list(region[1]), **entry}]
            data[args.scenario] = old
        elif args.l0_min_km:
            sched = [e for e in old.get("schedule", []) if e["l0_min_km"] != args.l0_min_km]
            old["schedule"] = sorted(sched + [{"l0_min_km": args.l0_min_km, **entry}], key=lambda e: e["l0_min_km"])
            data[args.scenario] = old
        else:
            data[args.scenario] = {**entry, **{k: old[k] for k in ("schedule", "regions") if k in old}}
        write_text_atomic(GAINS_FILE, json.dumps(data, indent=2) + "\n")
    return 130 if any(r.interrupted for r in reports) else 0


if __name__ == "__main__":
    raise SystemExit(main())
