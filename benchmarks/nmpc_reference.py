"""The NMPC reference controller (agents.nmpc) on evaluation starts: its mission time against the
tuned law it starts from and the shipped time-optimal bound, and its compute.

    python benchmarks/nmpc_reference.py --env TetherDeploy-v0 --set paper --resolve-every 20 --tighten 10
    python benchmarks/nmpc_reference.py --env TetherDeploy-v0 --set randomized --skip 1 --max-starts 9 --resolve-every 20 --tighten 10
    python benchmarks/nmpc_reference.py --env TetherRetrieve-v0 --set paper --resolve-every 100 --tighten 40 --max-iter 300

Per start (one line each, as a markdown table): success, the NMPC's mission time (min), the law's,
the shipped bound ``t_opt`` (``agents/pretrained/bounds/<env>.json``, blank where it has none), the
gap ``t/t_opt - 1``, the re-solves (adopted/all), and the compute: wall seconds per re-solve and
per control step (the law's flight and every re-solve over the steps flown). Then the means over
the starts (the gap over those with a bound). ``--json PATH`` also writes every start's summary and
actions, after each start.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents import optimal  # noqa: E402
from agents.nmpc import NMPCController  # noqa: E402
from tether_env.atomic import write_text_atomic  # noqa: E402


def _fmt(v: float | None, spec: str) -> str:
    return "" if v is None or not math.isfinite(v) else format(v, spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", required=True, choices=optimal.ENV_IDS)
    ap.add_argument("--set", default="paper", choices=("paper", "randomized", "missions"), help="evaluation set")
    ap.add_argument("--max-starts", type=int, default=None, help="at most this many starts of the set")
    ap.add_argument("--skip", type=int, default=0, help="skip the set's first SKIP starts (e.g. 1: the paper case)")
    ap.add_argument("--resolve-every", type=int, default=10, help="control intervals between re-solves")
    ap.add_argument("--tighten", type=int, default=4, help="the first tightening step (intervals)")
    ap.add_argument("--growth", type=float, default=2.0, help="the tightening step's factor after an adopted plan")
    ap.add_argument("--max-iter", type=int, default=100, help="IPOPT iterations per NLP")
    ap.add_argument("--max-tries", type=int, default=3, help="NLPs per re-solve step (a refused plan retried smaller)")
    ap.add_argument("--verbose", action="store_true", help="print a line per re-solve to stderr")
    ap.add_argument("--json", default=None, help="also write each start's summary and actions here (after every start)")
    args = ap.parse_args(argv)
    if args.max_starts is not None and args.max_starts < 1:
        ap.error(f"--max-starts must be >= 1, got {args.max_starts}")
    if args.skip < 0:
        ap.error(f"--skip must be >= 0, got {args.skip}")
    try:
        ctl = NMPCController(args.resolve_every, args.tighten, args.max_iter, args.growth, max_tries=args.max_tries)
    except ValueError as e:
        ap.error(str(e))
    from agents.evaluation.sets import eval_sets

    es = eval_sets(args.env, None, [args.set])[args.set]
    scenarios = list(enumerate(es.scenarios))[args.skip:]
    if args.max_starts is not None:
        scenarios = scenarios[: args.max_starts]
    bounds = optimal.load_bounds(args.env)
    print(f"{args.env}, {args.set} set, {len(scenarios)} starts, NMPC {ctl.settings()}", flush=True)
    print("| episode | l0 -> lm (km) | success | t (min) | law (min) | t_opt (min) | gap | solves | s/solve | s/step |")
    print("|---|---|---|---|---|---|---|---|---|---|", flush=True)
    rows = []
    t0 = time.perf_counter()
    for ep, sc in scenarios:
        st = optimal.scenario_start(args.env, es, sc)
        f = ctl.fly(st, log=(lambda s: print(f"  episode {ep} {s}", file=sys.stderr, flush=True)) if args.verbose else None)
        b = bounds.get(st.key(), {}).get("t_opt_min")
        gap = f.t_end_min / b - 1.0 if (b and f.success) else None
        row = {**f.summary(), "episode": ep, "l0_km": st.params.l0_km, "lm_km": st.params.lm_km, "t_opt_min": b,
               "gap": gap, "solves": [s.__dict__ for s in f.solves], "actions": f.actions.tolist()}
        rows.append(row)
        if args.json:  # after every start: a killed run keeps what it flew
            write_text_atomic(args.json, json.dumps(rows, indent=1, default=float) + "\n")
        print(f"| {ep} | {st.params.l0_km:.4g} -> {st.params.lm_km:.4g} | {f.success} | {f.t_end_min:.1f} | "
              f"{f.law_t_min:.1f}{'' if f.law_success else ' (failed)'} | {_fmt(b, '.1f')} | {_fmt(gap, '+.3f')} | "
              f"{row['n_adopted']}/{row['n_solves']} | {_fmt(f.seconds_per_solve, '.2f')} | "
              f"{_fmt(f.seconds_per_step, '.3f')} |", flush=True)

    def mean(key: str, only=lambda r: True) -> float:
        v = [r[key] for r in rows if only(r) and r[key] is not None and math.isfinite(r[key])]
        return sum(v) / len(v) if v else math.nan

    ok = [r for r in rows if r["success"]]
    print(f"\nmeans over {len(rows)} starts: success {len(ok)}/{len(rows)}, t {mean('t_end_min'):.2f} min, "
          f"law {mean('law_t_min'):.2f} min, t_opt {mean('t_opt_min'):.2f} min "
          f"({sum(r['t_opt_min'] is not None for r in rows)} with a bound), gap {mean('gap'):+.4f}, "
          f"solves {mean('n_solves'):.1f}, {mean('seconds_per_solve'):.2f} s/solve, "
          f"{mean('seconds_per_step'):.3f} s/step; wall {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
