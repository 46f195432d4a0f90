"""The fastest open-loop tension schedule CMA-ES finds for one exact mission: a bound to compare laws with.

A schedule is ``K`` knots of the env's action in [-1, 1], spread evenly over ``[0, t_end_min]``
and interpolated linearly; it is flown on the env's own batched step
(:class:`tether_env.envs.tether_vector.TetherBatch`, the exact start, no randomization). The
cost of a schedule is how far the tether is from the success box over the last ``hold_min`` of
the window (the largest ratio of an error to its tolerance, less 1, as in
:func:`agents.tune_classical.box_distance`), plus a penalty for any in-plane angle beyond
``--theta-max-deg`` (unwrapped: a tether that tumbles through 180 deg is not a deployment, even
if Theta wraps back into the box). Cost 0 means the schedule succeeds at ``t_end_min``, the
mission time as the env counts it (the hold included).

The schedule is open loop and fitted to one exact start: it shows what is physically reachable,
not what a feedback law reaches robustly.

Usage: ``python benchmarks/fastest_openloop.py --scenario deploy --t-end-min 50 [--knots 20 --gens 900]``
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from agents.evaluation.scores import box_distance
from tether_env.envs.core import TERMINATION_REASONS, make_params
from tether_env.envs.tether_vector import TetherBatch

CAP = 50.0  # box-distance cap of a step (and the cost of a step after a failure)


def box_ratio(state: np.ndarray, p) -> np.ndarray:
    """:func:`agents.tune_classical.box_distance` capped at CAP (a non-finite state counts CAP)."""
    return np.minimum(box_distance(state, p), CAP)


def fly(p, knots: np.ndarray, t_end_min: float, extra_min: float = 0.0) -> dict[str, np.ndarray]:
    """Fly each row of ``knots`` (P, K), spread over ``[0, t_end_min]``, for ``t_end_min + extra_min``
    (the last knot held); per-step box ratios, peak |Theta| and outcome."""
    n_pop, k = knots.shape
    n_steps = int(round((t_end_min + extra_min) / p.control_interval_min))
    t_knots = np.linspace(0.0, t_end_min, k)
    b = TetherBatch(p, n_pop)
    b.seed_envs(list(range(n_pop)), list(range(n_pop)))
    b.reset_envs(np.arange(n_pop))
    ratio = np.full((n_steps, n_pop), CAP)
    peak_theta = np.abs(b.state[2]).copy()
    alive = np.ones(n_pop, dtype=bool)
    t_success = np.full(n_pop, np.nan)
    t_fail = np.full(n_pop, np.inf)
    reason = np.zeros(n_pop, dtype=np.int64)
    with np.errstate(all="ignore"):
        for i in range(n_steps):
            idx = np.flatnonzero(alive)
            if not idx.size:
                break
            t = i * p.control_interval_min
            a = np.clip([np.interp(t, t_knots, knots[j]) for j in idx], -1.0, 1.0)
            _, term, trunc = b.step(a, idx)
            ratio[i, idx] = box_ratio(b.state[:, idx], p)
            peak_theta[idx] = np.maximum(peak_theta[idx], np.abs(b.state[2, idx]))
            done = idx[term | trunc]
            reason[done] = b.reason[done]
            ok = done[b.success[done]]
            t_success[ok] = (i + 1) * p.control_interval_min
            t_fail[done[~b.success[done]]] = (i + 1) * p.control_interval_min
            ratio[i + 1:, ok] = 0.0  # a success has held the box: the rest of the window counts as inside
            alive[done] = False
    return {"ratio": ratio, "peak_theta_rad": np.where(np.isfinite(peak_theta), peak_theta, np.inf),
            "t_success_min": t_success, "t_fail_min": t_fail, "reason": reason, "t_end_min": t_end_min}


def cost(run: dict[str, np.ndarray], hold_steps: int, theta_max_rad: float) -> np.ndarray:
    """Box distance over the last hold window, plus penalties: |Theta| beyond the limit, and for a
    failure, CAP times the share of the window it did not survive (so that lasting longer helps)."""
    w = run["ratio"][-hold_steps:]
    early = np.clip(1.0 - run["t_fail_min"] / run["t_end_min"], 0.0, 1.0)
    return (w.max(axis=0) + 0.05 * w.mean(axis=0) + 20.0 * np.maximum(run["peak_theta_rad"] - theta_max_rad, 0.0)
            + CAP * early)


def search(scenario: str, t_end_min: float, n_knots: int, gens: int, seed: int, theta_max_deg: float,
           x0: float = -0.6, sigma: float = 0.4, popsize: int = 24, log_every: int = 100):
    """CMA-ES over the knots; returns (best cost, best knots, the params)."""
    from cmaes import CMA

    p = make_params(scenario)
    if not t_end_min > p.hold_min:
        raise ValueError(f"t_end_min must exceed the hold ({p.hold_min} min), got {t_end_min}")
    hold_steps = p.hold_steps
    theta_max = math.radians(theta_max_deg)
    opt = CMA(mean=np.full(n_knots, x0), sigma=sigma, bounds=np.array([[-1.5, 1.5]] * n_knots),
              seed=seed, population_size=popsize)
    best_c, best_x = math.inf, None
    t0 = time.time()
    for g in range(gens):
        xs = np.array([opt.ask() for _ in range(opt.population_size)])
        c = cost(fly(p, xs, t_end_min), hold_steps, theta_max)
        opt.tell(list(zip(xs, c)))
        j = int(np.argmin(c))
        if c[j] < best_c:
            best_c, best_x = float(c[j]), xs[j].copy()
        if log_every and (g % log_every == 0 or g == gens - 1):
            print(f"[{time.time() - t0:6.1f} s] generation {g}: best cost {best_c:.3f}", flush=True)
        if best_c == 0.0:
            break
    return best_c, best_x, p


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python benchmarks/fastest_openloop.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", choices=("deploy", "retrieve"), default="deploy")
    ap.add_argument("--t-end-min", type=float, default=50.0, help="mission time to reach, min (hold included)")
    ap.add_argument("--knots", type=int, default=20)
    ap.add_argument("--gens", type=int, default=900, help="CMA-ES generations of 24 schedules (stops at cost 0)")
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--theta-max-deg", type=float, default=90.0, help="largest |Theta| allowed (unwrapped), deg")
    ap.add_argument("--x0", type=float, default=-0.6, help="starting action of every knot")
    args = ap.parse_args(argv)
    if args.knots < 2 or args.gens < 1:
        ap.error(f"--knots must be >= 2 and --gens >= 1, got {args.knots}, {args.gens}")
    hold = make_params(args.scenario).hold_min
    if not (math.isfinite(args.t_end_min) and args.t_end_min > hold):
        ap.error(f"--t-end-min must exceed the success hold ({hold:g} min), got {args.t_end_min:g}")
    if not (math.isfinite(args.theta_max_deg) and args.theta_max_deg > 0):
        ap.error(f"--theta-max-deg must be a positive angle, got {args.theta_max_deg:g}")
    c, x, p = search(args.scenario, args.t_end_min, args.knots, args.gens, args.seed, args.theta_max_deg, args.x0)
    run = fly(p, x[None, :], args.t_end_min, extra_min=1.0)
    print(f"best cost {c:.3f} (0 = success at {args.t_end_min:g} min) with |Theta| <= {args.theta_max_deg:g} deg")
    print(f"replayed: outcome {TERMINATION_REASONS[run['reason'][0]] or 'running'}, success at "
          f"{run['t_success_min'][0]:.1f} min, failure at {run['t_fail_min'][0]:.1f} min, "
          f"peak |Theta| {math.degrees(run['peak_theta_rad'][0]):.1f} deg")
    print("knots (action in [-1, 1]):", np.round(np.clip(x, -1, 1), 3).tolist())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
