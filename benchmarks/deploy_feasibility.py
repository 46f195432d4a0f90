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

The stop is not the end of the swing: phi goes on rising after the payout stops. With
``--hold-min H`` each run then holds the length for H minutes (a rate loop,
``T_hat = clip(F_free + 20 Lambda', tension range)``, so ``Lambda'' = -20 Lambda'`` where the range
allows), and the peak counts the whole run; a run whose phi reaches 90 deg does not count.
``--missions l0:lm,...`` scans the listed missions instead of the grid.

Usage: ``python benchmarks/deploy_feasibility.py [--grid 6] [--hold-min 60] [--missions 4.95:29.8]``
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from tether_env import dynamics
from tether_env.envs.core import make_params, params_for_mission

HOLD_GAIN = 20.0  # rate loop of the hold: Lambda'' = -HOLD_GAIN Lambda' (per radian of orbit)


def peak_phi_deg(p, t_brake_min: float, hold_min: float = 0.0) -> tuple[float, bool]:
    """Coast until ``t_brake_min``, then full tension until l_dot <= 0, then hold the length for
    ``hold_min``; (peak |phi| deg, stopped in time and held).

    ValueError-free: a run that reaches |phi| = 90 deg or overruns counts as not stopped; one that
    overruns before ``t_brake_min`` returns peak = inf (no later braking start can do better)."""
    s = p.initial_state()
    peak = abs(s[4])
    t_hat_max = p.tension_max_hat
    t_stop = None
    for k in range(20000):
        t = k * p.control_interval_min
        if t_stop is None and t >= t_brake_min and s[1] <= 0.0:
            t_stop = t
        if t_stop is not None and t >= t_stop + hold_min:
            return math.degrees(peak), True
        if t_stop is not None:  # hold: cancel the free radial acceleration, damp the rate
            lam, dlam, th, dth, ph, dph = s
            free = dynamics.radial_accel_free(lam, dph, dth, math.cos(th), math.sin(ph), math.cos(ph))
            T = min(max(free + HOLD_GAIN * dlam, p.tension_min_hat), t_hat_max)
        else:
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
    return math.degrees(peak), False


def least_peak(p, hold_min: float = 0.0, step_min: float = 0.05) -> tuple[float, float]:
    """Scan braking starts (every ``step_min``); the smallest peak |phi| among runs that stop in time
    (and hold for ``hold_min``)."""
    best, best_t = 90.0, float("nan")
    for t_b in np.arange(0.0, 15.0, step_min):
        peak, ok = peak_phi_deg(p, float(t_b), hold_min)
        if math.isinf(peak):
            break  # it overran while still coasting: braking later cannot help
        if ok and peak < best:
            best, best_t = peak, float(t_b)
    return best, best_t


def _missions(text: str) -> list[tuple[float, float]]:
    try:
        out = [tuple(float(v) for v in m.split(":")) for m in text.split(",")]
    except ValueError:
        out = []
    if not out or any(len(m) != 2 for m in out):
        raise argparse.ArgumentTypeError(f"--missions must be l0:lm pairs in km, comma-separated, got {text!r}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python benchmarks/deploy_feasibility.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", type=int, default=5, help="grid points per length (log-spaced)")
    ap.add_argument("--hold-min", type=float, default=0.0, help="hold the length this long after the stop, min")
    ap.add_argument("--missions", type=_missions, default=None, help="l0:lm pairs in km instead of the grid")
    args = ap.parse_args(argv)
    if args.grid < 1 or not (math.isfinite(args.hold_min) and args.hold_min >= 0):
        ap.error(f"--grid must be >= 1 and --hold-min a finite number >= 0, got {args.grid}, {args.hold_min}")
    fam = make_params("deploy", l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0))
    for l0, lm in args.missions or []:
        if not 0.0 < l0 < lm:
            ap.error(f"--missions must be deployments, 0 < l0 < lm (km), got {l0:g}:{lm:g}")
    hold = f", then the length held for {args.hold_min:g} min" if args.hold_min else ""
    if args.missions:
        print(f"least peak |phi| (deg): coast, then full tension until the payout stops{hold}; phi_max = "
              f"{fam.phi_max_deg:g} deg")
        for l0, lm in args.missions:
            try:
                mp = params_for_mission(fam, l0, lm)
            except ValueError as e:
                ap.error(f"--missions {l0:g}:{lm:g}: {e}")
            peak, t_b = least_peak(mp, args.hold_min)
            print(f"l0 {l0:g} km, lm {lm:g} km: {peak:5.1f} deg (braking from {t_b:.2f} min)")
        return 0
    l0s = np.geomspace(0.5, 5.0, args.grid)
    lms = np.geomspace(20.0, 150.0, args.grid)
    when = "over the run" if args.hold_min else "before the payout stops"
    print(f"least peak |phi| (deg) {when} (coast, then full tension{hold}); also the peak when braking "
          f"at once; phi_max = {fam.phi_max_deg:g} deg; rows l0_km, columns lm_km")
    print("l0 \\ lm " + " ".join(f"{lm:10.1f}" for lm in lms))
    n_bad = 0
    for l0 in l0s:
        row = []
        for lm in lms:
            mp = params_for_mission(fam, float(l0), float(lm))
            peak, _ = least_peak(mp, args.hold_min)
            at_once, _ = peak_phi_deg(mp, 0.0, args.hold_min)
            n_bad += peak >= fam.phi_max_deg
            row.append(f"{peak:5.1f}/{at_once:4.1f}")
        print(f"{l0:7.2f} " + " ".join(row))
    print(f"{n_bad} of {len(l0s) * len(lms)} grid missions exceed phi_max even with the latest braking")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
