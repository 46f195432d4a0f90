"""Headroom of the tuned rate-tracking law, mission by mission: its gains re-tuned for one exact start.

For each of ``--missions`` missions drawn from the mission ranges (reset seeds ``--seed + i``, the
comparison's start widths), CMA-ES searches the law's gain box (``agents.tune_classical``'s
search space, in the unit cube, log-scaled where the tuner is) from the gains the shipped law flies
on that mission (its schedule entry, or its gain region), scoring that one start only (``agents.evaluation.scores.score``). It prints,
per mission, the shipped law's time and the best one found, and then their means.

What it shows: the env is deterministic and fully observed, so a law tuned for one start is a
feedback policy that reaches the box in that time from that start. The per-mission best is
therefore a mission time that some policy reaches: evidence of how much faster than the shipped
law (a few gain sets for the whole range) a policy that adapts to the mission could be. It is not
a policy that generalizes: tuned on one start, such gains fail nearby starts (see docs/findings.md,
exact-start tuning).

    python benchmarks/law_headroom.py --scenario deploy --missions 40 --trials 240 --check-starts 8 --seed 3000
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents import tune_classical as tc  # noqa: E402
from agents.evaluation.missions import family_params, training_set
from agents.evaluation.rollout import run_policy
from agents.evaluation.scores import score
from agents.rate_tracking import RateTrackingGains, RateTrackingPolicy, rate_tracking_tension_hat  # noqa: E402
from tether_env.envs.core import make_params  # noqa: E402


def encode(g: dict, space: dict) -> np.ndarray:
    """Gains -> unit cube (log-scaled where the search space says so), clipped into it."""
    x = [(math.log(g[k]) - math.log(lo)) / (math.log(hi) - math.log(lo)) if log else (g[k] - lo) / (hi - lo)
         for k, (lo, hi, log) in space.items()]
    return np.clip(np.array(x, dtype=np.float64), 0.0, 1.0)


def decode(x: np.ndarray, space: dict, base: dict) -> RateTrackingGains:
    """Unit cube -> gains (the keys outside the space keep ``base``'s values)."""
    out = dict(base)
    for xi, (k, (lo, hi, log)) in zip(np.clip(x, 0.0, 1.0), space.items()):
        out[k] = math.exp(math.log(lo) + xi * (math.log(hi) - math.log(lo))) if log else lo + xi * (hi - lo)
    return RateTrackingGains(**out)


def shipped_gains(scenario: str, mission: tuple[float, float]) -> RateTrackingGains:
    """The gains the shipped law flies on ``mission = (l0_km, lm_km)`` (schedule entry or region)."""
    return RateTrackingPolicy(family_params(scenario)).gains_for(*mission)


class RowGainsLaw(RateTrackingPolicy):
    """The rate-tracking law with its own gains for every episode of a ``run_policy`` batch."""

    def __init__(self, env, row_gains: list[RateTrackingGains]):
        super().__init__(env, row_gains[0])
        self.row_gains = row_gains
        self.rows = np.arange(len(row_gains))

    def set_rows(self, idx: np.ndarray) -> None:
        self.rows = np.asarray(idx)

    def law(self, state: np.ndarray, mission) -> np.ndarray:
        n = state.shape[1]
        lam_m = np.broadcast_to(np.asarray(mission.lam_m, dtype=float), (n,))
        t_max = np.broadcast_to(np.asarray(mission.tension_max_hat, dtype=float), (n,))
        return np.array([rate_tracking_tension_hat(state[:, j:j + 1], lam_m[j], self.row_gains[r], t_max[j])[0]
                         for j, r in enumerate(self.rows)])


def tune_all(scenario: str, missions: list, seeds: list[int], rand: dict, trials: int, sigma0: float,
             sampler_seed: int) -> tuple[list, list, list]:
    """Per mission (its own start, seed ``seeds[i]``): the shipped law's result, the best found by
    CMA-ES in ``trials`` trials and its gains. Each generation runs every mission's candidates in
    one batch."""
    from cmaes import CMA

    space = tc.SEARCH_SPACES[scenario]
    t_max = make_params(scenario).max_time_min
    bases = [asdict(shipped_gains(scenario, m)) for m in missions]
    shipped = run_policy(lambda fam: RateTrackingPolicy(fam), scenario, missions, 1, 0, rand, seeds=seeds)
    best = [(score([r], t_max), r, shipped_gains(scenario, m)) for r, m in zip(shipped, missions)]
    bounds = np.array([[0.0, 1.0]] * len(space))
    opts = [CMA(mean=encode(b, space), sigma=sigma0, bounds=bounds, seed=sampler_seed + i) for i, b in enumerate(bases)]
    pop = opts[0].population_size
    for _ in range(max(1, math.ceil(trials / pop))):
        xs = [[o.ask() for _ in range(pop)] for o in opts]
        gains = [decode(x, space, bases[i]) for i in range(len(missions)) for x in xs[i]]
        res = run_policy(lambda fam: RowGainsLaw(fam, gains), scenario, [m for m in missions for _ in range(pop)],
                            1, 0, rand, seeds=[s for s in seeds for _ in range(pop)])
        for i, o in enumerate(opts):
            rs = res[i * pop:(i + 1) * pop]
            fs = [score([r], t_max) for r in rs]
            o.tell(list(zip(xs[i], fs)))
            k = int(np.argmin(fs))
            if fs[k] < best[i][0]:
                best[i] = (fs[k], rs[k], gains[i * pop + k])
    return shipped, [b[1] for b in best], [b[2] for b in best]


def other_starts(scenario: str, missions: list, gains: list, seed0: int, k: int, rand: dict) -> list[list]:
    """Each mission's ``gains`` (one per mission) flown from ``k`` other starts (seeds ``seed0 + k i + j``)."""
    ms = [m for m in missions for _ in range(k)]
    res = run_policy(lambda fam: RowGainsLaw(fam, [g for g in gains for _ in range(k)]), scenario, ms, 1, 0, rand,
                        seeds=[seed0 + k * i + j for i in range(len(missions)) for j in range(k)])
    return [res[i * k:(i + 1) * k] for i in range(len(missions))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", choices=("deploy", "retrieve"), default="deploy")
    ap.add_argument("--missions", type=int, default=20)
    ap.add_argument("--trials", type=int, default=120, help="CMA-ES trials per mission")
    ap.add_argument("--sigma0", type=float, default=0.1, help="CMA-ES step in the unit cube")
    ap.add_argument("--check-starts", type=int, default=0,
                    help="also fly each mission's tuned gains (and the shipped law) from this many other starts "
                         "(reset seeds seed + 100000..): is the speed robust or fitted to one start?")
    ap.add_argument("--seed", type=int, default=3000, help="reset seeds seed..seed+missions-1 (keep off the evaluation seeds)")
    args = ap.parse_args(argv)
    if args.check_starts < 0:
        ap.error(f"--check-starts must be >= 0, got {args.check_starts}")
    if args.missions < 1 or args.trials < 1 or not args.sigma0 > 0:
        ap.error(f"--missions and --trials must be >= 1 and --sigma0 > 0, got {args.missions}, {args.trials}, {args.sigma0}")
    missions, rand = training_set(args.scenario, args.missions, args.seed)
    t_max = make_params(args.scenario).max_time_min
    print(f"# {args.scenario}: {args.missions} missions, reset seeds {args.seed}.., {args.trials} CMA-ES trials each")
    k = args.check_starts
    head = "| l0 [km] | lm [km] | shipped law [min] | tuned for this start [min] |"
    print(head + (f" shipped, {k} other starts | tuned gains, {k} other starts |" if k else ""))
    print("|---:|---:|---:|---:|" + ("---:|---:|" if k else ""))
    t0 = time.time()
    seeds = [args.seed + i for i in range(len(missions))]
    r_ship, r_best, g_best = tune_all(args.scenario, missions, seeds, rand, args.trials, args.sigma0, args.seed)
    if k:
        s_seed = args.seed + 100000
        o_ship = other_starts(args.scenario, missions, [shipped_gains(args.scenario, m) for m in missions], s_seed, k, rand)
        o_best = other_starts(args.scenario, missions, g_best, s_seed, k, rand)

    def t_of(r) -> float:
        return r[1] if r[0] else t_max

    def cell(rs) -> str:
        return f"{sum(r[0] for r in rs)}/{len(rs)}, {np.mean([t_of(r) for r in rs]):.1f}"

    for i, (m, r0, rb) in enumerate(zip(missions, r_ship, r_best)):
        row = (f"| {m[0]:.2f} | {m[1]:.1f} | {t_of(r0):.1f}{'' if r0[0] else ' (fails)'} | "
               f"{t_of(rb):.1f}{'' if rb[0] else ' (fails)'} |")
        print(row + (f" {cell(o_ship[i])} | {cell(o_best[i])} |" if k else ""))
    s_, t_ = np.array([t_of(r) for r in r_ship]), np.array([t_of(r) for r in r_best])
    print(f"\nsuccess-weighted mean (failure = {t_max:g} min): shipped {s_.mean():.1f}, tuned per start {t_.mean():.1f}; "
          f"faster on {int((t_ < s_ - 0.05).sum())} of {len(s_)} missions")
    if k:
        for name, o in (("shipped law", o_ship), ("tuned gains", o_best)):
            flat = [r for rs in o for r in rs]
            print(f"on {k} other starts of each mission: {name} success {np.mean([r[0] for r in flat]):.2f}, "
                  f"success-weighted mean {np.mean([t_of(r) for r in flat]):.1f} min")
    print(f"{time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
