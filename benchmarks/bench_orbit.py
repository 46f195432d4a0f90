"""Accuracy and speed of the Markley-Jeletic J2 propagator (tether_env.orbit).

Run:  python benchmarks/bench_orbit.py        (about half a minute)

1. Max position error over day 1 and day 3 against a numerically integrated
   two-body + J2 reference (DOP853, rtol 1e-12), for the J2 propagator and for
   the naive one (osculating elements taken as mean).
2. Positions per second for 1e6 epochs: J2Propagator.propagate next to
   python-sgp4's Satrec.sgp4_array on a similar orbit (medians of repeats).
3. Per-call cost of propagate / ground_track for a single time.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
import timeit
from datetime import datetime
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tether_env.orbit import (  # noqa: E402
    MU_KM3_S2,
    VALIDATION_CASES,
    J2Propagator,
    datetime_to_jd,
    elements_to_cartesian,
    ground_track,
    two_body_j2_rhs,
)

DAY = 86400.0
CASES = VALIDATION_CASES


def accuracy() -> None:
    y0 = np.array([np.concatenate(elements_to_cartesian(c[0], c[1], *np.radians(c[2:])))
                   for c in CASES])
    t = np.arange(0.0, 3 * DAY + 1.0, 30.0)
    t0 = time.perf_counter()
    sol = solve_ivp(two_body_j2_rhs, (0.0, t[-1]), y0.ravel(), method="DOP853", rtol=1e-12,
                    atol=1e-9, t_eval=t)
    ref = sol.y.reshape(len(CASES), 6, -1)
    print(f"reference: DOP853 rtol 1e-12, {len(CASES)} cases x 3 days in "
          f"{time.perf_counter() - t0:.1f} s; sampled every 30 s\n")
    print("   a_km      e   i_deg  u0_deg |  J2 day1  J2 day3  ratio | naive day1  naive day3")
    print("-" * 84)
    d1m = d3m = rat = 0.0
    for k, c in enumerate(CASES):
        row = []
        for naive in (False, True):
            p = J2Propagator.from_state(y0[k, :3], y0[k, 3:], naive=naive)
            err = np.linalg.norm(p.propagate(t)[0] - ref[k, :3].T, axis=1)
            row += [err[t <= DAY].max(), err.max()]
        d1m, d3m, rat = max(d1m, row[0]), max(d3m, row[1]), max(rat, row[1] / row[0])
        print(f"{c[0]:7.0f} {c[1]:6.3f} {c[2]:7.1f} {(c[4] + c[5]) % 360:7.1f} | "
              f"{row[0]:8.2f} {row[1]:8.2f} {row[1] / row[0]:6.2f} | {row[2]:10.1f} {row[3]:11.1f}")
    print(f"\nworst J2: day-1 {d1m:.2f} km, day-3 {d3m:.2f} km, day-3/day-1 {rat:.2f} "
          "(all errors in km, max over the interval)\n")


def median_time(fn, repeats: int) -> float:
    fn()  # warm up (page faults, caches)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def speed(n: int = 1_000_000, repeats: int = 5) -> None:
    from sgp4.api import WGS72, Satrec

    epoch = datetime(2024, 1, 1)
    a, e, inc, raan, argp, nu = 6778.0, 0.001, 51.6, 40.0, 60.0, 0.0
    prop = J2Propagator.from_elements(a, e, inc, raan, argp, nu, epoch=epoch)
    t = np.linspace(0.0, 3 * DAY, n)

    sat = Satrec()
    jd0 = datetime_to_jd(epoch)
    no_kozai = math.sqrt(MU_KM3_S2 / a ** 3) * 60.0  # rad/min
    sat.sgp4init(WGS72, "i", 1, jd0 - 2433281.5, 0.0, 0.0, 0.0, e, math.radians(argp),
                 math.radians(inc), math.radians(nu), no_kozai, math.radians(raan))
    jd = np.full(n, math.floor(jd0))
    fr = (jd0 - jd) + t / DAY

    t_j2 = median_time(lambda: prop.propagate(t), repeats)
    t_sg = median_time(lambda: sat.sgp4_array(jd, fr), repeats)
    t_gt = median_time(lambda: prop.ground_track(t), repeats)
    err, _, _ = sat.sgp4_array(jd[:10], fr[:10])
    assert not err.any()
    print(f"speed, {n:.0e} epochs, median of {repeats}:")
    print(f"  J2Propagator.propagate      {t_j2 * 1e3:8.1f} ms  {n / t_j2:10.3e} positions/s")
    print(f"  sgp4 Satrec.sgp4_array      {t_sg * 1e3:8.1f} ms  {n / t_sg:10.3e} positions/s")
    print(f"  J2Propagator.ground_track   {t_gt * 1e3:8.1f} ms  {n / t_gt:10.3e} points/s")
    print()

    r2 = np.array([[7000.0, 10.0, 5.0], [7000.1, 10.0, 5.0]])
    calls = [
        ("propagate(float)", lambda: prop.propagate(1234.5)),
        ("propagate(array of 1)", lambda: prop.propagate(np.array([1234.5]))),
        ("ground_track(float)", lambda: prop.ground_track(1234.5)),
        ("ground_track(r (2,3), t, epoch)", lambda: ground_track(r2, 1234.5, epoch)),
        ("sgp4 Satrec.sgp4(jd, fr)", lambda: sat.sgp4(jd0, 0.01)),
    ]
    print("per call, single time (median of 5 x 2000 calls):")
    for name, fn in calls:
        us = statistics.median(timeit.repeat(fn, number=2000, repeat=5)) / 2000 * 1e6
        print(f"  {name:34s} {us:8.2f} us")


def build_parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog="bench_orbit.py", description=__doc__.split("\n\n")[0],
        epilog="Prints the accuracy table, the speed comparison and the per-call costs; writes nothing.")


def main(argv: list[str] | None = None) -> None:
    build_parser().parse_args(argv)  # --help (or a stray argument) exits here, before any work
    print(f"machine: {platform.platform()}, {platform.machine()}, "
          f"cpu_count={os.cpu_count()}, python {platform.python_version()}, "
          f"numpy {np.__version__}")
    try:
        import sgp4
        print(f"sgp4 {sgp4.__version__}")
    except ImportError:  # pragma: no cover
        print("sgp4 not installed: speed comparison skipped")
    print()
    accuracy()
    speed()


if __name__ == "__main__":
    main()
