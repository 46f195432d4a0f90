#!/usr/bin/env python
"""Generations per hour of the output-layer ES with 1 and with 2 workers on one study engine.

Each run is a fresh ES study (``agents.harness.es.finetune``) from the same shipped policy with the
same settings; the runs alternate 1, 2, 1, 2, ... workers (``--repeats`` pairs), so that a change
of the machine's load hits both. Per run it prints the wall time of the whole run (the start, the
workers' start-up, the generations and the validation) and the generations per hour of the search
itself, from the study's own trial times (the first generation's first start to the last
generation's last end); then the ratio of the medians (2 workers over 1) of both. With several
workers a generation can hold a candidate more than its popsize (asked while the last ones ran),
which the figures include.

    python benchmarks/search_workers.py --generations 3 --popsize 8 --missions 16 --repeats 2 [--flights 2]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def search_seconds(out: Path, study_name: str) -> float:
    """Seconds from the first CMA-ES generation's first trial start to the last generation's last end."""
    import optuna
    from optuna.trial import TrialState

    study = optuna.load_study(study_name=study_name, storage=f"sqlite:///{out / 'study.db'}")
    gens = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if t.user_attrs.get("generation", -1) >= 0]
    return (max(t.datetime_complete for t in gens) - min(t.datetime_start for t in gens)).total_seconds()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default=str(ROOT / "agents" / "pretrained" / "ppo_TetherRetrieve-v0"),
                    help="the policy to fine-tune (default: the shipped retrieval PPO)")
    ap.add_argument("--generations", type=int, default=3)
    ap.add_argument("--popsize", type=int, default=8)
    ap.add_argument("--missions", type=int, default=16, help="training missions per generation")
    ap.add_argument("--paper-starts", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=2, help="pairs of (1 worker, 2 workers) runs")
    ap.add_argument("--flights", type=int, default=0,
                    help="also time this many pairs of one generation's flight alone, in one batch of popsize "
                         "candidates and in one of popsize/2 (what each of 2 workers flies): their ratio is what 2 "
                         "workers could reach if the study's bookkeeping cost nothing")
    args = ap.parse_args(argv)
    for name in ("generations", "popsize", "missions", "repeats"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.flights < 0:
        ap.error(f"--flights must be >= 0, got {args.flights}")
    import optuna

    from agents.harness import es

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    print(f"# ES generations per hour: 1 against 2 workers ({platform.platform()}, {os.cpu_count()} cores; "
          f"load average {os.getloadavg()[0]:.2f} at the start)")
    print(f"model {args.model}, {args.generations} generations of {args.popsize}, {args.missions} missions + "
          f"{args.paper_starts} paper starts a candidate, validation on 1 mission + the paper starts")
    rates: dict[int, list[float]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for workers in (1, 2):
                out = Path(tmp) / f"w{workers}_r{rep}"
                t0 = time.perf_counter()
                es.finetune(args.model, out, seed=rep, generations=args.generations, popsize=args.popsize, sigma0=0.01,
                            n_missions=args.missions, n_paper_starts=args.paper_starts, evaluate=False,
                            validation_missions=1, workers=workers, log=lambda m: None, verbose=False)
                wall = time.perf_counter() - t0
                search_s = search_seconds(out, f"es_seed{rep}")
                rates[workers].append((args.generations / wall * 3600.0, args.generations / search_s * 3600.0))
                print(f"  run {rep}, {workers} worker(s): whole run {wall:7.1f} s = {rates[workers][-1][0]:6.1f} generations/h; "
                      f"the search {search_s:7.1f} s = {rates[workers][-1][1]:6.1f} generations/h", flush=True)
    for i, what in ((0, "whole run"), (1, "the search")):
        m1, m2 = (statistics.median(r[i] for r in rates[w]) for w in (1, 2))
        print(f"median generations/h, {what}: 1 worker {m1:.1f}, 2 workers {m2:.1f}; ratio 2/1 = {m2 / m1:.2f}x")
    if args.flights:
        flight_ceiling(args)
    print(f"(load average {os.getloadavg()[0]:.2f} at the end)")
    return 0


def flight_ceiling(args: argparse.Namespace) -> None:
    """Time generation 0's flight (``_Candidate.score_batch``) of popsize candidates and of half as
    many, alternating, and print the medians and their ratio."""
    import numpy as np
    import torch

    from agents.evaluation.seeds import es_train_seed
    from agents.harness.es import _Candidate

    torch.set_num_threads(1)  # as each ES worker
    cand = _Candidate(Path(args.model))
    x0 = cand.layer.get()
    rng = np.random.default_rng(0)
    xs = [x0 + 0.01 * rng.standard_normal(x0.size) for _ in range(args.popsize)]
    half = -(-args.popsize // 2)
    seed = es_train_seed(0, 0)
    times: dict[int, list[float]] = {args.popsize: [], half: []}
    for _ in range(args.flights):
        for n in (args.popsize, half):
            t0 = time.perf_counter()
            cand.score_batch(xs[:n], seed, args.missions, args.paper_starts)
            times[n].append(time.perf_counter() - t0)
    m_full, m_half = (statistics.median(times[n]) for n in (args.popsize, half))
    print(f"one generation's flight alone (median of {args.flights}): {args.popsize} candidates {m_full:.2f} s, "
          f"{half} candidates {m_half:.2f} s; ratio = {m_full / m_half:.2f}x, the most 2 workers can reach")


if __name__ == "__main__":
    sys.exit(main())
