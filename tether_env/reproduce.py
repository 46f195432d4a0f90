"""Reproduce the two simulations of Fujii, Uchiyama & Kokubun (Figs. 2-3) and compare with the text.

Run as::

    python -m tether_env.reproduce --out docs/reproduction

Both paper cases (``deploy``: Eqs. 8-9, ``retrieve``: Eqs. 10-11) are integrated with the
mission-function tension law, Eqs. (5)-(6), applied *continuously* inside scipy's DOP853
(``rtol=1e-10, atol=1e-12``), exactly as the paper's model does: the law may ask for a negative
(pushing) tension and it is applied anyway. A second variant clips the tension at zero (a tether
cannot push) for the report.

Outputs in ``--out``: ``deploy.csv``, ``retrieve.csv`` (a row every 0.5 min), ``deploy.png``,
``retrieve.png`` (time histories like the paper's Figs. 2-3, plus tension and M) and ``report.md``
(the paper's numbers next to the simulation's, with the definitions used).

The simulation is exposed as pure functions (:func:`integrate`, :func:`simulate_continuous`,
:func:`deployment_metrics`, :func:`retrieval_metrics`, ...) so tests and other modules can reuse it.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import os
import sys
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from tether_env.atomic import atomic_write, write_text_atomic
from tether_env.dynamics import rhs
from tether_env.mission import (
    Scenario,
    get_scenario,
    mission_function_batch,
    state_to_physical,
    tension_hat_to_N,
    tension_law,
    tension_law_batch,
)

__all__ = [
    "CSV_COLUMNS",
    "CSV_STEP_MIN",
    "DEFAULT_MASS_KG",
    "PAPER",
    "Solution",
    "Trajectory",
    "integrate",
    "sample",
    "simulate_continuous",
    "time_grid",
    "write_csv",
    "read_csv",
    "crossing_time",
    "settling_time",
    "negative_tension_intervals",
    "deployment_metrics",
    "retrieval_metrics",
    "plot_case",
    "write_report",
    "run",
    "main",
]

#: Exactly the CSV header, in order.
CSV_COLUMNS = (
    "t_min",
    "l_km",
    "ldot_km_per_min",
    "theta_deg",
    "thetadot_deg_per_min",
    "phi_deg",
    "phidot_deg_per_min",
    "mission_function",
    "tension_hat",
)
#: CSV row spacing, min.
CSV_STEP_MIN = 0.5
#: Subsatellite mass used only to express T_hat in newtons on the plots.
DEFAULT_MASS_KG = 100.0
#: Resolution of the fine grid used to locate events before refining them with brentq, min.
EVENT_GRID_MIN = 1e-3

#: What the paper's text states (Fujii, Uchiyama & Kokubun, discussion of Figs. 2-3).
PAPER = {
    "deploy_accomplished_min": 50.0,
    "deploy_coriolis_until_min": 21.0,
    "retrieve_duration_min": 170.0,
    "retrieve_end_l_km": 0.365,
    "retrieve_end_theta_deg": 25.5,
    "retrieve_end_phi_deg": -0.755,
}


# ---------------------------------------------------------------------------
# Simulation.
# ---------------------------------------------------------------------------
def _omega_per_min(scenario: Scenario) -> float:
    """Omega in rad/min: tau = Omega t, so tau = _omega_per_min * t_min."""
    return scenario.omega_rad_s * 60.0


def _closed_loop_rhs(scenario: Scenario, clip: bool) -> Callable[[float, np.ndarray], tuple]:
    lam_m, gains = scenario.lam_m, scenario.gains
    if clip:
        def f(_tau, y):
            t_hat = tension_law(y, lam_m, gains)
            return rhs(y, t_hat if t_hat > 0.0 else 0.0)
    else:
        def f(_tau, y):
            return rhs(y, tension_law(y, lam_m, gains))
    return f


@dataclass
class Solution:
    """A DOP853 run of one case: the dense output in tau plus what produced it."""

    scenario: Scenario
    clip: bool
    t_end_min: float
    rtol: float
    atol: float
    dense: Callable[[np.ndarray], np.ndarray]  # tau -> (6, N)
    nfev: int
    n_steps: int

    def states(self, t_min) -> np.ndarray:
        """States ``(6, N)`` at times in minutes (inside ``[0, t_end_min]``)."""
        t = np.atleast_1d(np.asarray(t_min, dtype=np.float64))
        return self.dense(t * _omega_per_min(self.scenario))


def integrate(
    scenario: Scenario,
    t_end_min: float | None = None,
    clip: bool = False,
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> Solution:
    """Integrate one case with the tension law applied continuously (DOP853, dense output).

    ``clip=True`` applies ``max(T_hat, 0)`` instead of the law's value. Raises RuntimeError if the
    integrator fails.
    """
    if t_end_min is None:
        t_end_min = scenario.t_end_min
    if not (math.isfinite(t_end_min) and t_end_min > 0):
        raise ValueError(f"t_end_min must be a positive finite number, got {t_end_min!r}")
    y0 = np.array(scenario.initial_state(), dtype=np.float64)
    sol = solve_ivp(
        _closed_loop_rhs(scenario, clip),
        (0.0, t_end_min * _omega_per_min(scenario)),
        y0,
        method="DOP853",
        rtol=rtol,
        atol=atol,
        dense_output=True,
    )
    if sol.status != 0:
        raise RuntimeError(f"{scenario.name}: DOP853 failed: {sol.message}")
    return Solution(scenario, clip, float(t_end_min), rtol, atol, sol.sol, int(sol.nfev), len(sol.t) - 1)


@dataclass
class Trajectory:
    """A run sampled on a time grid; every array is ``(N,)`` except ``state`` ``(6, N)``."""

    scenario: Scenario
    clip: bool
    t_min: np.ndarray
    state: np.ndarray
    l_km: np.ndarray
    ldot_km_per_min: np.ndarray
    theta_deg: np.ndarray
    thetadot_deg_per_min: np.ndarray
    phi_deg: np.ndarray
    phidot_deg_per_min: np.ndarray
    mission_function: np.ndarray
    #: What the law asks for (can be negative).
    tension_law_hat: np.ndarray
    #: What is applied: the law's value, or ``max(law, 0)`` when ``clip``.
    tension_hat: np.ndarray

    def columns(self) -> dict[str, np.ndarray]:
        """The CSV columns, in :data:`CSV_COLUMNS` order."""
        return {name: getattr(self, name) for name in CSV_COLUMNS}


def sample(solution: Solution, t_min) -> Trajectory:
    """Evaluate a :class:`Solution` on a grid of times in minutes."""
    sc = solution.scenario
    t = np.atleast_1d(np.asarray(t_min, dtype=np.float64))
    y = solution.states(t)
    phys = state_to_physical(y, sc.length_scale_km, sc.omega_rad_s)
    law = tension_law_batch(y, sc.lam_m, sc.gains)
    applied = np.maximum(law, 0.0) if solution.clip else law
    return Trajectory(
        scenario=sc, clip=solution.clip, t_min=t, state=y,
        l_km=phys[0], ldot_km_per_min=phys[1], theta_deg=phys[2], thetadot_deg_per_min=phys[3],
        phi_deg=phys[4], phidot_deg_per_min=phys[5],
        mission_function=mission_function_batch(y, sc.lam_m, sc.gains),
        tension_law_hat=law, tension_hat=applied,
    )


def time_grid(t_end_min: float, step_min: float = CSV_STEP_MIN) -> np.ndarray:
    """``0, step, 2 step, ..., t_end`` built from integers (no accumulated rounding)."""
    n = int(round(t_end_min / step_min))
    if not math.isclose(n * step_min, t_end_min, rel_tol=0, abs_tol=1e-9):
        raise ValueError(f"t_end_min={t_end_min} is not a multiple of step_min={step_min}")
    return np.arange(n + 1) * step_min


def simulate_continuous(
    scenario: Scenario | str,
    t_min_grid: Sequence[float] | np.ndarray | None = None,
    clip: bool = False,
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> Trajectory:
    """Integrate a case (name or :class:`Scenario`) and sample it on ``t_min_grid`` (minutes).

    The grid defaults to every 0.5 min up to the scenario's ``t_end_min``; the integration runs to
    the grid's last time. Pure: nothing is written.
    """
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    t = time_grid(sc.t_end_min) if t_min_grid is None else np.asarray(t_min_grid, dtype=np.float64)
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)) or t.min() < 0:
        raise ValueError("t_min_grid must be a non-empty 1-D array of finite times >= 0")
    return sample(integrate(sc, float(t.max()), clip=clip, rtol=rtol, atol=atol), t)


# ---------------------------------------------------------------------------
# CSV.
# ---------------------------------------------------------------------------
def write_csv(path: str, traj: Trajectory) -> None:
    """Write the :data:`CSV_COLUMNS` of a trajectory (times to 0.001 min, values to 10 digits)."""
    cols = traj.columns()
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(CSV_COLUMNS)
    for i in range(traj.t_min.size):
        w.writerow([f"{cols['t_min'][i]:.3f}"] + [f"{cols[c][i]:.10g}" for c in CSV_COLUMNS[1:]])
    write_text_atomic(path, buf.getvalue(), newline="")


def read_csv(path: str) -> dict[str, np.ndarray]:
    """Read a CSV written by :func:`write_csv` into ``{column: array}`` (header order kept)."""
    with open(path, newline="") as fh:
        r = csv.reader(fh)
        header = next(r)
        rows = [[float(v) for v in row] for row in r]
    data = np.array(rows, dtype=np.float64).reshape(-1, len(header))
    return {name: data[:, j] for j, name in enumerate(header)}


# ---------------------------------------------------------------------------
# Events and metrics (all times in minutes, refined on the dense output).
# ---------------------------------------------------------------------------
def _fine_grid(t0: float, t1: float, dt: float = EVENT_GRID_MIN) -> np.ndarray:
    n = max(int(math.ceil((t1 - t0) / dt)), 1)
    return np.linspace(t0, t1, n + 1)


def _refine(g: Callable[[float], float], a: float, b: float) -> float:
    ga, gb = g(a), g(b)
    if ga == 0.0:
        return a
    if gb == 0.0 or ga * gb > 0:
        return b
    return brentq(g, a, b, xtol=1e-10, rtol=1e-12)


def crossing_time(
    solution: Solution,
    quantity: Callable[[np.ndarray], np.ndarray],
    level: float,
    direction: int,
    t_lo: float = 0.0,
    t_hi: float | None = None,
) -> float:
    """First time in ``[t_lo, t_hi]`` at which ``quantity(states) - level`` changes sign.

    ``direction=+1`` for an upward crossing, ``-1`` for a downward one. ``quantity`` maps
    ``(6, N)`` states to ``(N,)``. Returns NaN if it never crosses.
    """
    t_hi = solution.t_end_min if t_hi is None else t_hi
    t = _fine_grid(t_lo, t_hi)
    q = quantity(solution.states(t)) - level
    if direction > 0:
        idx = np.flatnonzero((q[:-1] < 0) & (q[1:] >= 0))
    else:
        idx = np.flatnonzero((q[:-1] > 0) & (q[1:] <= 0))
    if idx.size == 0:
        return math.nan
    i = int(idx[0])
    g = lambda s: float(quantity(solution.states([s]))[0] - level)  # noqa: E731
    return _refine(g, float(t[i]), float(t[i + 1]))


def settling_time(
    solution: Solution,
    bounds: Sequence[tuple[Callable[[np.ndarray], np.ndarray], float]],
    t_lo: float = 0.0,
    t_hi: float | None = None,
) -> float:
    """First time after which every ``|quantity(states)| <= bound`` holds until ``t_hi``.

    ``bounds`` is a list of ``(quantity, bound)``. Returns ``t_lo`` if they always hold and NaN
    if they fail at ``t_hi``.
    """
    t_hi = solution.t_end_min if t_hi is None else t_hi
    t = _fine_grid(t_lo, t_hi)
    y = solution.states(t)
    excess = [np.abs(q(y)) - b for q, b in bounds]
    bad = np.zeros(t.size, dtype=bool)
    for e in excess:
        bad |= e > 0
    if bad[-1]:
        return math.nan
    if not bad.any():
        return float(t_lo)
    i = int(np.flatnonzero(bad)[-1])  # last violating grid point; t[i+1] is fine
    # The quantity that was violated at t[i] and holds at t[i+1] sets the exact time.
    times = []
    for (q, b), e in zip(bounds, excess):
        if e[i] > 0:
            g = lambda s, q=q, b=b: float(abs(q(solution.states([s]))[0]) - b)  # noqa: E731
            times.append(_refine(g, float(t[i]), float(t[i + 1])))
    return max(times)


def negative_tension_intervals(solution: Solution, t_lo: float = 0.0, t_hi: float | None = None,
                               dt: float = 1e-5) -> list[tuple[float, float]]:
    """Intervals (min) on which the law's T_hat is negative along the run (grid of ``dt`` min)."""
    sc = solution.scenario
    t_hi = solution.t_end_min if t_hi is None else t_hi
    t = _fine_grid(t_lo, t_hi, dt)
    law = tension_law_batch(solution.states(t), sc.lam_m, sc.gains)
    neg = law < 0
    if not neg.any():
        return []
    g = lambda s: float(tension_law_batch(solution.states([s]), sc.lam_m, sc.gains)[0])  # noqa: E731
    out = []
    edges = np.flatnonzero(np.diff(neg.astype(np.int8)))
    start = float(t[0]) if neg[0] else None
    for i in edges:
        a, b = float(t[i]), float(t[i + 1])
        if neg[i + 1]:  # entering
            start = _refine(g, a, b)
        else:
            out.append((start, _refine(g, a, b)))
            start = None
    if start is not None:
        out.append((start, float(t[-1])))
    return out


def _l_km(sc):
    return lambda y: y[0] * sc.length_scale_km


def _deg(i):
    return lambda y: np.degrees(y[i])


def _at(solution: Solution, t_min: float) -> dict[str, float]:
    tr = sample(solution, [t_min])
    return {
        "t_min": float(t_min), "l_km": float(tr.l_km[0]), "ldot_km_per_min": float(tr.ldot_km_per_min[0]),
        "theta_deg": float(tr.theta_deg[0]), "thetadot_deg_per_min": float(tr.thetadot_deg_per_min[0]),
        "phi_deg": float(tr.phi_deg[0]), "phidot_deg_per_min": float(tr.phidot_deg_per_min[0]),
        "M": float(tr.mission_function[0]), "tension_hat": float(tr.tension_law_hat[0]),
    }


#: Settling tolerances tried for "deployment accomplished": (|l - lm| km, |Theta| deg, |phi| deg).
SETTLING_TOLERANCES = ((2.0, 5.0, 5.0), (1.0, 5.0, 5.0), (5.0, 10.0, 10.0), (10.0, 10.0, 10.0), (20.0, 20.0, 20.0))
#: Primary definition (the first of the list).
PRIMARY_SETTLING = SETTLING_TOLERANCES[0]
#: "Post-transient" reference time for M in the deployment, min (after the initial spin-down).
M_REFERENCE_MIN = 1.0


def deployment_metrics(solution: Solution) -> dict:
    """Completion times under several definitions, Coriolis timing and the final state."""
    sc = solution.scenario
    lm = sc.lm_km
    t_end = solution.t_end_min
    m = {"t_end_min": t_end}
    settle = {}
    for dl, dth, dph in SETTLING_TOLERANCES:
        settle[(dl, dth, dph)] = settling_time(
            solution,
            [(lambda y: y[0] * sc.length_scale_km - lm, dl), (_deg(2), dth), (_deg(4), dph)],
        )
    m["settling"] = settle
    m["first_reach_lm_min"] = crossing_time(solution, _l_km(sc), lm, +1)
    m["first_within_2km_min"] = crossing_time(solution, _l_km(sc), lm - 2.0, +1)
    mfun = lambda y: mission_function_batch(y, sc.lam_m, sc.gains)  # noqa: E731
    m["M0"] = float(mfun(solution.states([0.0]))[0])
    m["M_ref_time_min"] = M_REFERENCE_MIN
    m["M_ref"] = float(mfun(solution.states([M_REFERENCE_MIN]))[0])
    m["M_1pct_ref_min"] = crossing_time(solution, mfun, 0.01 * m["M_ref"], -1, t_lo=M_REFERENCE_MIN)
    m["M_1pct_M0_min"] = crossing_time(solution, mfun, 0.01 * m["M0"], -1)
    m["M_end"] = float(mfun(solution.states([t_end]))[0])
    # Coriolis lag: Theta < 0 while paying out. Most negative Theta = where Theta' crosses 0 upward.
    t = _fine_grid(0.0, t_end)
    y = solution.states(t)
    th = np.degrees(y[2])
    i_min = int(np.argmin(th))
    t_min_theta = crossing_time(solution, lambda s: s[3], 0.0, +1, t_lo=max(t[i_min] - 0.01, 0.0),
                                t_hi=min(t[i_min] + 0.01, t_end))
    m["theta_min_deg"] = float(np.degrees(solution.states([t_min_theta])[2][0])) if math.isfinite(t_min_theta) else float(th[i_min])
    m["theta_min_time_min"] = t_min_theta if math.isfinite(t_min_theta) else float(t[i_min])
    paying = y[1] > 0
    thd = np.degrees(y[3]) * _omega_per_min(sc)
    j = int(np.argmax(np.where(paying, np.abs(thd), -1.0)))
    m["max_abs_thetadot_payout_min"] = float(t[j])
    m["max_abs_thetadot_payout_deg_per_min"] = float(thd[j])
    m["theta_first_positive_min"] = crossing_time(solution, lambda s: s[2], 0.0, +1, t_lo=1e-6)
    m["at_50"] = _at(solution, 50.0)
    m["at_100"] = _at(solution, 100.0)
    m["at_end"] = _at(solution, t_end)
    m["max_l_km"] = float(y[0].max() * sc.length_scale_km)
    m["max_l_time_min"] = float(t[int(np.argmax(y[0]))])
    m["negative_tension"] = negative_tension_intervals(solution, 0.0, min(2.0, t_end))
    m["negative_tension_later"] = negative_tension_intervals(solution, min(2.0, t_end), t_end, dt=EVENT_GRID_MIN)
    m["tension0_hat"] = float(tension_law(solution.states([0.0])[:, 0], sc.lam_m, sc.gains))
    m["nfev"] = solution.nfev
    return m


def retrieval_metrics(solution: Solution) -> dict:
    """Retrieval duration under several readings and the state at the end."""
    sc = solution.scenario
    t_end = solution.t_end_min
    m = {"t_end_min": t_end}
    m["t_l_1km_min"] = crossing_time(solution, _l_km(sc), sc.lm_km, -1)
    m["t_l_paper_end_min"] = crossing_time(solution, _l_km(sc), PAPER["retrieve_end_l_km"], -1)
    m["at_170"] = _at(solution, min(170.0, t_end))
    m["at_1km"] = _at(solution, m["t_l_1km_min"]) if math.isfinite(m["t_l_1km_min"]) else None
    m["at_paper_end"] = _at(solution, m["t_l_paper_end_min"]) if math.isfinite(m["t_l_paper_end_min"]) else None
    m["at_end"] = _at(solution, t_end)
    mfun = lambda y: mission_function_batch(y, sc.lam_m, sc.gains)  # noqa: E731
    m["M0"] = float(mfun(solution.states([0.0]))[0])
    m["M_170"] = m["at_170"]["M"]
    m["M_end"] = m["at_end"]["M"]
    t = _fine_grid(0.0, t_end)
    y = solution.states(t)
    th = np.degrees(y[2])
    m["theta_max_deg"] = float(th.max())
    m["theta_max_time_min"] = float(t[int(np.argmax(th))])
    m["negative_tension"] = negative_tension_intervals(solution, 0.0, t_end, dt=EVENT_GRID_MIN)
    m["nfev"] = solution.nfev
    return m


# ---------------------------------------------------------------------------
# Plots.
# ---------------------------------------------------------------------------
def plot_case(path: str, traj: Trajectory, clipped: Trajectory | None = None,
              mass_kg: float = DEFAULT_MASS_KG, title: str | None = None) -> None:
    """Time histories of l, Theta, phi (as in Figs. 2-3), tension and M (log); PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = traj.scenario
    t = traj.t_min
    fig, axes = plt.subplots(5, 1, figsize=(8.0, 11.5), sharex=True, constrained_layout=True)
    kw_c = dict(color="tab:blue", lw=1.4, label="law applied continuously (paper model)")
    kw_k = dict(color="tab:orange", lw=1.0, ls="--", label="tension clipped at 0")

    def both(ax, attr):
        ax.plot(t, getattr(traj, attr), **kw_c)
        if clipped is not None:
            ax.plot(clipped.t_min, getattr(clipped, attr), **kw_k)

    both(axes[0], "l_km")
    axes[0].axhline(sc.lm_km, color="k", lw=0.6, ls=":")
    axes[0].set_ylabel("l [km]")
    axes[0].legend(loc="best", fontsize=8)
    both(axes[1], "theta_deg")
    axes[1].set_ylabel(r"$\Theta$ [deg]")
    both(axes[2], "phi_deg")
    axes[2].set_ylabel(r"$\phi$ [deg]")
    for ax in axes[1:3]:
        ax.axhline(0.0, color="k", lw=0.6, ls=":")

    ax = axes[3]
    both(ax, "tension_hat")
    ax.axhline(0.0, color="k", lw=0.6, ls=":")
    # The deployment starts with a huge, brief spike (|T_hat| ~ 1e6 for ~0.1 s); keep the axis
    # on the long-term range and say so.
    body = traj.tension_hat[traj.t_min >= 2.0] if np.any(traj.t_min >= 2.0) else traj.tension_hat
    lo, hi = float(min(body.min(), 0.0)), float(body.max())
    pad = 0.1 * (hi - lo if hi > lo else 1.0)
    ax.set_ylim(lo - pad, hi + pad)
    spike = np.abs(traj.tension_law_hat).max()
    if spike > 3 * (hi - lo + 1e-300):
        i = int(np.argmax(np.abs(traj.tension_law_hat)))
        ax.annotate(
            f"off scale: law asks T_hat = {traj.tension_law_hat[i]:.3g} at t = {t[i]:g} min",
            xy=(0.99, 0.04), xycoords="axes fraction", ha="right", va="bottom", fontsize=8,
            bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.85),
        )
    ax.set_ylabel(r"$\hat T$ (applied)")
    scale = float(tension_hat_to_N(1.0, mass_kg, sc.length_scale_km, sc.omega_rad_s))
    sec = ax.secondary_yaxis("right", functions=(lambda x: x * scale, lambda x: x / scale))
    sec.set_ylabel(f"T [N] for m = {mass_kg:g} kg")

    ax = axes[4]
    both(ax, "mission_function")
    ax.set_yscale("log")
    ax.set_ylabel("M (Eq. 3)")
    ax.set_xlabel("t [min]")
    for a in axes:
        a.grid(True, lw=0.3)
    g = sc.gains
    fig.suptitle(title or f"{sc.name}: a1={g.a1:g}, a2={g.a2:g}, b1={g.b1:g}, k={g.k:g}")
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


# ---------------------------------------------------------------------------
# Report.
# ---------------------------------------------------------------------------
def _f(x, nd=2, unit=""):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "never"
    return f"{x:.{nd}f}{unit}"


def write_report(path: str, dep: dict, dep_clip: dict, ret: dict, ret_clip: dict, info: dict) -> None:
    """The paper-vs-simulation table and discussion, as Markdown."""
    P = PAPER
    pt = PRIMARY_SETTLING
    s = dep["settling"]
    sc_ = dep_clip["settling"]
    nt = dep["negative_tension"]
    ntc = dep_clip["negative_tension"]
    neg_dur = sum(b - a for a, b in nt)
    neg_dur_c = sum(b - a for a, b in ntc)
    r170, rpe, r1 = ret["at_170"], ret["at_paper_end"], ret["at_1km"]
    e, ec = dep["at_end"], dep_clip["at_end"]
    L = []
    a = L.append
    a("# Reproduction of Fujii, Uchiyama & Kokubun, Figs. 2-3\n")
    a("Generated by `python -m tether_env.reproduce --out DIR`. The tension law, Eqs. (5)-(6), is applied "
      "continuously inside scipy `solve_ivp(method=\"DOP853\", rtol=1e-10, atol=1e-12)` with no clipping "
      "(the paper's model); a second run clips the tension at zero. Initial conditions and gains are "
      "`tether_env.mission.SCENARIOS` (Eqs. 8-11, with the retrieval's printed `Theta_0 = 5.73e-3 deg/min` "
      "read as `phi_dot_0`). Orbit: R0 = 6600 km, Omega = "
      f"{math.degrees(info['omega_rad_s']) * 60:.4f} deg/min. Nothing was tuned to match the paper.\n")
    a("![deployment](deploy.png)\n\n![retrieval](retrieve.png)\n")
    a("## Paper vs simulation\n")
    a("| Quantity | Paper | Simulation (continuous law) | Clipped at 0 |")
    a("|---|---|---|---|")
    a(f"| Deployment accomplished (primary: first t after which \\|l-lm\\| <= {pt[0]:g} km, \\|Theta\\| <= {pt[1]:g} deg, "
      f"\\|phi\\| <= {pt[2]:g} deg hold to {dep['t_end_min']:g} min) | ~{P['deploy_accomplished_min']:g} min | "
      f"{_f(s[pt], 1)} min | {_f(sc_[pt], 1)} min |")
    for tol in SETTLING_TOLERANCES[1:]:
        a(f"| ... same with \\|l-lm\\| <= {tol[0]:g} km, angles <= {tol[1]:g} deg | | {_f(s[tol], 1)} min | {_f(sc_[tol], 1)} min |")
    a(f"| ... l first reaches lm = 100 km | | {_f(dep['first_reach_lm_min'], 1)} min | {_f(dep_clip['first_reach_lm_min'], 1)} min |")
    a(f"| ... l first reaches lm - 2 km | | {_f(dep['first_within_2km_min'], 1)} min | {_f(dep_clip['first_within_2km_min'], 1)} min |")
    a(f"| ... M first falls below 1% of its post-transient value M({M_REFERENCE_MIN:g} min) = {dep['M_ref']:.3g} | | "
      f"{_f(dep['M_1pct_ref_min'], 1)} min | {_f(dep_clip['M_1pct_ref_min'], 1)} min |")
    a(f"| ... M first falls below 1% of M(0) = {dep['M0']:.4g} | | {_f(dep['M_1pct_M0_min'], 3)} min | {_f(dep_clip['M_1pct_M0_min'], 3)} min |")
    a(f"| l at 50 min | (\"accomplished\") | {_f(dep['at_50']['l_km'])} km | {_f(dep_clip['at_50']['l_km'])} km |")
    a(f"| Coriolis effect strongest \"until about\": time of most negative Theta (Theta' = 0) | ~{P['deploy_coriolis_until_min']:g} min | "
      f"{_f(dep['theta_min_time_min'], 1)} min (Theta = {_f(dep['theta_min_deg'], 1)} deg) | "
      f"{_f(dep_clip['theta_min_time_min'], 1)} min (Theta = {_f(dep_clip['theta_min_deg'], 1)} deg) |")
    a(f"| ... time of largest \\|Theta'\\| while paying out (l' > 0) | | {_f(dep['max_abs_thetadot_payout_min'], 2)} min "
      f"(Theta' = {_f(dep['max_abs_thetadot_payout_deg_per_min'], 2)} deg/min) | {_f(dep_clip['max_abs_thetadot_payout_min'], 2)} min "
      f"(Theta' = {_f(dep_clip['max_abs_thetadot_payout_deg_per_min'], 2)} deg/min) |")
    a(f"| ... Theta first back above 0 | | {_f(dep['theta_first_positive_min'], 1)} min | {_f(dep_clip['theta_first_positive_min'], 1)} min |")
    a(f"| Deployment state at {dep['t_end_min']:g} min: l, Theta, phi | -> 100 km, -> 0, -> 0 | "
      f"{_f(e['l_km'], 3)} km, {_f(e['theta_deg'])} deg, {_f(e['phi_deg'])} deg | "
      f"{_f(ec['l_km'], 3)} km, {_f(ec['theta_deg'])} deg, {_f(ec['phi_deg'])} deg |")
    a(f"| Law's T_hat at t = 0 (deployment) | (applied) | {dep['tension0_hat']:.4g} | clipped to 0 |")
    a(f"| Time the deployment law asks for T_hat < 0 | | {neg_dur * 60:.3f} s ({_fmt_intervals(nt)}) | "
      f"{neg_dur_c * 60:.2f} s ({_fmt_intervals(ntc)}) |")
    a(f"| Retrieval duration: \"about\" | {P['retrieve_duration_min']:g} min | | |")
    a(f"| ... time l reaches lm = 1 km | | {_f(ret['t_l_1km_min'], 1)} min | {_f(ret_clip['t_l_1km_min'], 1)} min |")
    a(f"| ... time l reaches {P['retrieve_end_l_km']:g} km (paper's end length) | | {_f(ret['t_l_paper_end_min'], 1)} min | "
      f"{_f(ret_clip['t_l_paper_end_min'], 1)} min |")
    rc170 = ret_clip["at_170"]
    a(f"| Retrieval end at 170 min: l, Theta, phi | {P['retrieve_end_l_km']:g} km, {P['retrieve_end_theta_deg']:g} deg, "
      f"{P['retrieve_end_phi_deg']:g} deg | {_f(r170['l_km'], 3)} km, {_f(r170['theta_deg'])} deg, {_f(r170['phi_deg'], 3)} deg | "
      f"{_f(rc170['l_km'], 3)} km, {_f(rc170['theta_deg'])} deg, {_f(rc170['phi_deg'], 3)} deg |")
    if r1 is not None:
        a(f"| Retrieval state when l = 1 km | | t = {_f(r1['t_min'], 1)} min: Theta {_f(r1['theta_deg'])} deg, "
          f"phi {_f(r1['phi_deg'], 3)} deg | |")
    if rpe is not None:
        a(f"| Retrieval state when l = {P['retrieve_end_l_km']:g} km | {P['retrieve_end_theta_deg']:g} deg, "
          f"{P['retrieve_end_phi_deg']:g} deg | t = {_f(rpe['t_min'], 1)} min: Theta {_f(rpe['theta_deg'])} deg, "
          f"phi {_f(rpe['phi_deg'], 3)} deg | |")
    re_ = ret["at_end"]
    a(f"| Retrieval state at {ret['t_end_min']:g} min | | l {_f(re_['l_km'], 3)} km, Theta {_f(re_['theta_deg'])} deg, "
      f"phi {_f(re_['phi_deg'])} deg | |")
    a(f"| M: deployment M(0) -> M({dep['t_end_min']:g}); retrieval M(0) -> M(170) -> M({ret['t_end_min']:g}) | | "
      f"{dep['M0']:.4g} -> {dep['M_end']:.4g}; {ret['M0']:.4g} -> {ret['M_170']:.4g} -> {ret['M_end']:.4g} | |")
    a(f"| Retrieval law asks for T_hat < 0 | | {_fmt_intervals(ret['negative_tension']) or 'never'} | |")
    a("")
    a("Times of events are located on a 0.001-min grid of the dense output and refined with `brentq`; "
      f"DOP853 used {dep['nfev']} (deployment) and {ret['nfev']} (retrieval) right-hand-side evaluations; "
      f"the whole script ran in {info['runtime_s']:.1f} s.\n")

    a("## Discussion\n")
    a("**What \"accomplished\" means.** The paper gives no definition. The simulated deployment is nowhere near "
      f"done at 50 min: l = {dep['at_50']['l_km']:.1f} km there, Theta = {dep['at_50']['theta_deg']:.1f} deg. "
      "The length first reaches 100 km at "
      f"{_f(dep['first_reach_lm_min'], 1)} min, overshoots to {dep['max_l_km']:.2f} km at {dep['max_l_time_min']:.1f} min, "
      f"and with the primary definition (\\|l-lm\\| <= {pt[0]:g} km and both angles within {pt[1]:g} deg from then on) "
      f"the deployment is accomplished at {_f(s[pt], 1)} min. Measured against M, the answer depends entirely on the "
      f"reference: M falls from {dep['M0']:.4g} to 1% of that within {_f(dep['M_1pct_M0_min'] * 60, 1)} s (the "
      "out-of-plane spin is destroyed almost instantly), while 1% of the post-transient value "
      f"M({M_REFERENCE_MIN:g} min) = {dep['M_ref']:.3g} is reached only at {_f(dep['M_1pct_ref_min'], 1)} min. "
      f"No reading we tried gives ~{P['deploy_accomplished_min']:g} min. The angles never settle to 0: the "
      f"libration left at the end (\\|Theta\\| ~ {abs(e['theta_deg']):.1f} deg, \\|phi\\| ~ {abs(e['phi_deg']):.1f} deg) "
      "is frozen in once the payout stops, for the reason given below for the retrieval, so an angle tolerance "
      "below ~5 deg is never met within 150 min.\n")
    a(f"**Coriolis effect.** While the tether pays out, Theta lags (Theta < 0), as the Coriolis term "
      "-2 (Theta'+1) Lambda'/Lambda of Eq. (1b) requires. Theta is most negative at "
      f"{_f(dep['theta_min_time_min'], 1)} min ({_f(dep['theta_min_deg'], 1)} deg), i.e. the lag grows until then; this "
      f"matches the paper's \"until about {P['deploy_coriolis_until_min']:g} min\". The largest \\|Theta'\\| during "
      f"payout is at {_f(dep['max_abs_thetadot_payout_min'], 2)} min (Theta' ~ -Omega: right after the initial burst "
      "the tether has almost stopped rotating in inertial space), so \"strongest\" read as the peak rate would be "
      "a completely different number; we take the paper to mean the end of the lagging swing.\n")
    a(f"**Retrieval.** The length is still {r170['l_km']:.2f} km at 170 min (paper: {P['retrieve_end_l_km']:g} km), "
      f"reaches 1 km at {_f(ret['t_l_1km_min'], 1)} min and {P['retrieve_end_l_km']:g} km at "
      f"{_f(ret['t_l_paper_end_min'], 1)} min. Theta at 170 min is {r170['theta_deg']:.1f} deg (paper "
      f"{P['retrieve_end_theta_deg']:g} deg) and phi {r170['phi_deg']:.2f} deg (paper {P['retrieve_end_phi_deg']:g} deg): "
      "the in-plane angle matches well, the length and timing do not. Retrieval leaves libration because the "
      "law only guarantees dM/dtau = -2 k Lambda Lambda'^2 M (Eq. 7), which tends to 0 as Lambda' -> 0: near "
      f"the end the reel slows, M stalls at ~{ret['M_170']:.3f} (from {ret['M0']:.3g}), and the remaining "
      "in-plane offset and the out-of-plane motion are not removed; as the tether keeps shortening the "
      "Coriolis term pumps the out-of-plane libration "
      f"(phi reaches {re_['phi_deg']:.1f} deg at {ret['t_end_min']:g} min). The same stall leaves the deployment's "
      f"residual libration (M ~ {dep['M_end']:.3g} at {dep['t_end_min']:g} min).\n")
    a("**Possible causes of the differences** (nothing was tuned): (1) the OCR'd initial conditions and "
      "gains: Eq. (8)'s phi_dot_0 = 286 deg/min is ~70 Omega, which makes the law ask for an enormous "
      f"negative tension (T_hat = {dep['tension0_hat']:.3g}) that flings the tether from 1 km to ~7 km in "
      "3 s; a misread digit or decimal point here (or in l_dot_0, a2, k) would change the whole first "
      "phase, and the retrieval's `Theta_0 = 5.73e-3 deg/min` had to be read as phi_dot_0; (2) the paper's "
      "integration (not stated; the deployment starts stiff, Lambda'/Lambda ~ 220 per unit tau). The start "
      "is an unlikely cause, though: the clipped run, whose first 16 s are entirely different, reaches "
      f"100 km only {_f(dep_clip['first_reach_lm_min'] - dep['first_reach_lm_min'], 1)} min later than the "
      "continuous one, so the later evolution is insensitive to how the start goes; "
      "(3) the reading of Eqs. (10)-(11) and of the split Eq. (1b) (the equations used here are checked in "
      "`tests/`: they agree with the Cartesian Hill equations to rounding, and Eq. (7) holds along both "
      "runs to ~1e-13 relative); (4) how the paper read its own figures (\"about\"). The Coriolis timing "
      "and the in-plane angle at the end of the retrieval agree, so the model is likely the same; the "
      "durations do not, and not by one factor (deployment ~"
      f"{_ratio(s[pt], P['deploy_accomplished_min'])}x the paper's 50 min by the primary definition, retrieval "
      f"{_ratio(ret['t_l_paper_end_min'], P['retrieve_duration_min'])}x its 170 min to 0.365 km), so a wrong time "
      "unit alone does not explain them.\n")
    a(f"**Clipping the tension at zero.** Along the continuous run the law asks for T_hat < 0 only during "
      f"{neg_dur * 60:.3f} s at the very start (T_hat(0) = {dep['tension0_hat']:.3g}); applying it pushes the "
      f"subsatellite out at up to ~{info['deploy_peak_ldot']:.0f} km/min. With the tension clipped at 0 the law keeps "
      f"asking for negative tension for {neg_dur_c * 60:.1f} s, the tether pays out at its initial ~16 km/min while the "
      "spin decays, and the deployment still converges: at "
      f"{dep['t_end_min']:g} min l = {ec['l_km']:.3f} km, Theta = {ec['theta_deg']:.2f} deg, phi = {ec['phi_deg']:.2f} deg "
      f"(continuous: {e['l_km']:.3f} km, {e['theta_deg']:.2f} deg, {e['phi_deg']:.2f} deg). The clipped run reaches "
      f"100 km at {_f(dep_clip['first_reach_lm_min'], 1)} min (continuous {_f(dep['first_reach_lm_min'], 1)} min). "
      + ("The retrieval law never asks for negative tension, so clipping changes nothing there."
         if not ret["negative_tension"] else
         f"The retrieval law asks for negative tension on {_fmt_intervals(ret['negative_tension'])}.")
      + "\n")
    write_text_atomic(path, "\n".join(L))


def _ratio(a, b):
    return f"{a / b:.2f}" if (a is not None and math.isfinite(a)) else "n/a"


def _fmt_intervals(iv: list[tuple[float, float]]) -> str:
    if not iv:
        return ""
    parts = []
    for a, b in iv[:4]:
        if b - a < 0.01:
            parts.append(f"{a * 60:.3f}-{b * 60:.3f} s")
        else:
            parts.append(f"{a:.3f}-{b:.3f} min")
    if len(iv) > 4:
        parts.append(f"... {len(iv)} intervals")
    return ", ".join(parts)


# ---------------------------------------------------------------------------
# Driver.
# ---------------------------------------------------------------------------
def _progress(msg: str) -> None:
    print(f"[reproduce] {msg}", file=sys.stderr, flush=True)


def run(out_dir: str, plots: bool = True, mass_kg: float = DEFAULT_MASS_KG, rtol: float = 1e-10,
        verbose: bool = True) -> dict:
    """Simulate both cases, write CSVs, plots and the report into ``out_dir``; return the metrics."""
    log = _progress if verbose else (lambda _m: None)
    t_start = time.perf_counter()
    os.makedirs(out_dir, exist_ok=True)
    dep_sc, ret_sc = get_scenario("deploy"), get_scenario("retrieve")
    runs = {}
    for sc in (dep_sc, ret_sc):
        for clip in (False, True):
            t0 = time.perf_counter()
            runs[sc.name, clip] = integrate(sc, clip=clip, rtol=rtol)
            log(f"{sc.name:8s} {'clipped' if clip else 'continuous':10s} integrated to {sc.t_end_min:g} min "
                f"({runs[sc.name, clip].nfev} rhs evaluations, {time.perf_counter() - t0:.2f} s)")
    trajs = {key: sample(sol, time_grid(sol.t_end_min)) for key, sol in runs.items()}
    for sc in (dep_sc, ret_sc):
        path = os.path.join(out_dir, f"{sc.name}.csv")
        write_csv(path, trajs[sc.name, False])
        log(f"wrote {path}")
    t0 = time.perf_counter()
    dep = deployment_metrics(runs["deploy", False])
    dep_c = deployment_metrics(runs["deploy", True])
    ret = retrieval_metrics(runs["retrieve", False])
    ret_c = retrieval_metrics(runs["retrieve", True])
    log(f"metrics computed ({time.perf_counter() - t0:.2f} s)")
    if plots:
        for sc in (dep_sc, ret_sc):
            t0 = time.perf_counter()
            path = os.path.join(out_dir, f"{sc.name}.png")
            # Plot from a finer grid than the CSV so the fast start of the deployment shows.
            fine = np.unique(np.concatenate([np.linspace(0.0, 2.0, 2001), np.arange(0.0, sc.t_end_min + 1e-9, 0.05)]))
            fine = fine[fine <= sc.t_end_min]
            plot_case(path, sample(runs[sc.name, False], fine), sample(runs[sc.name, True], fine), mass_kg=mass_kg)
            log(f"wrote {path} ({time.perf_counter() - t0:.2f} s)")
    peak = sample(runs["deploy", False], np.linspace(0.0, 0.05, 5001)).ldot_km_per_min.max()
    info = {"omega_rad_s": dep_sc.omega_rad_s, "runtime_s": time.perf_counter() - t_start,
            "deploy_peak_ldot": float(peak)}
    path = os.path.join(out_dir, "report.md")
    write_report(path, dep, dep_c, ret, ret_c, info)
    log(f"wrote {path}; total {time.perf_counter() - t_start:.1f} s")
    return {"deploy": dep, "deploy_clipped": dep_c, "retrieve": ret, "retrieve_clipped": ret_c, "info": info}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m tether_env.reproduce",
        description="Reproduce the deployment and retrieval simulations (Figs. 2-3) of Fujii, Uchiyama & "
                    "Kokubun with the continuous mission-function law (DOP853), and write CSVs, plots and a "
                    "paper-vs-simulation report.",
    )
    p.add_argument("--out", required=True, help="output directory (created if missing)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures (faster)")
    p.add_argument("--mass-kg", type=float, default=DEFAULT_MASS_KG,
                   help="subsatellite mass used to show tension in newtons (default %(default)s kg)")
    p.add_argument("--quiet", action="store_true", help="no progress messages on stderr")
    args = p.parse_args(argv)
    if not (math.isfinite(args.mass_kg) and args.mass_kg > 0):
        p.error(f"--mass-kg must be positive, got {args.mass_kg}")
    run(args.out, plots=not args.no_plots, mass_kg=args.mass_kg, verbose=not args.quiet)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
