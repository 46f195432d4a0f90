"""How close does a deployment of the mission range come to the out-of-plane limit, at best?

With the paper's initial rates (l_dot0 = 15.6 km/min, phi_dot0 = 286 deg/min), the out-of-plane
spin carries the angular momentum ``h = Lambda^2 phi'`` (Eq. 1c, gravity gradient negligible in
the first minutes), so phi advances by ``integral h / Lambda^2 dtau``: every newton of early
tension shortens the tether and adds to the swing. The least swing that still stops the payout
before the overrun limit ``l_max = 1.5 lm`` comes from coasting (zero tension) and then braking at
full tension as late as possible. This script scans the braking start for each mission on a
grid, integrates Eqs. (1a)-(1c) with the env's own integrator, and prints the smallest peak
|phi| reached before the tether stops. Below ``phi_max_deg`` (80) the mission can survive its
initial payout; a law that brakes at once (as the rate loop of a tracking law does) swings much
further and can cross the limit.

Usage: ``python benchmarks/deploy_feasibility.py [--grid 6]``
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from tether_env import dynamics
from tether_env.envs.core import make_params, params_for_mission


def peak_phi_deg(p, t_brake_min: float) -> tuple[float, bool]:
    """Coast until ``t_brake_min``, then full tension until l_dot <= 0; (peak |phi| deg, stopped in time).

    ValueError-free: a run that reaches |phi| = 90 deg or overruns counts as not stopped; one that
    overruns before ``t_brake_min`` returns peak = inf (no later braking start can do better)."""
    s = p.initial_state()
    peak = abs(s[4])
    t_hat_max = p.tension_max_hat
    for k in range(20000):
        t = k * p.control_interval_min
        T = 0.0 if t < t_brake_min else t_hat_max
        n = dynamics.substep_count(s, p.dtau, p.step_rate)
        s = dynamics.step_hold(s, T, p.dtau, n)
        if not all(math.isfinite(v) for v in s):
            return 90.0, False
        peak = max(peak, abs(s[4]))
        if abs(s[4]) >= 0.5 * math.pi - 1e-6:
            return 90.0, False
        if s[0] >= p.lam_max:
            return (math.inf if t < t_brake_min else math.degrees(peak)), False
        if t >= t_brake_min and s[1] <= 0.0:
            return math.degrees(peak), True
    return math.degrees(peak), False


def least_peak(p) -> tuple[float, float]:
    """Scan braking starts (0.05 min steps); the smallest peak |phi| among runs that stop in time."""
    best, best_t = 90.0, float("nan")
    for t_b in np.arange(0.0, 15.0, 0.05):
        peak, ok = peak_phi_deg(p, float(t_b))
        if math.isinf(peak):
            break  # it overran while still coasting: braking later cannot help
        if ok and peak < best:
            best, best_t = peak, float(t_b)
    return best, best_t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python benchmarks/deploy_feasibility.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", type=int, default=5, help="grid points per length (log-spaced)")
    args = ap.parse_args(argv)
    fam = make_params("deploy", l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0))
    l0s = np.geomspace(0.5, 5.0, args.grid)
    lms = np.geomspace(20.0, 150.0, args.grid)
    print(f"least peak |phi| (deg) before the payout stops (coast, then full tension); also the peak when braking "
          f"at once; phi_max = {fam.phi_max_deg:g} deg; rows l0_km, columns lm_km")
    print("l0 \\ lm " + " ".join(f"{lm:10.1f}" for lm in lms))
    n_bad = 0
    for l0 in l0s:
        row = []
        for lm in lms:
            mp = params_for_mission(fam, float(l0), float(lm))
            peak, _ = least_peak(mp)
            at_once, _ = peak_phi_deg(mp, 0.0)
            n_bad += peak >= fam.phi_max_deg
            row.append(f"{peak:5.1f}/{at_once:4.1f}")
        print(f"{l0:7.2f} " + " ".join(row))
    print(f"{n_bad} of {len(l0s) * len(lms)} grid missions exceed phi_max even with the latest braking")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
