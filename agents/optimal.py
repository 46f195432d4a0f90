"""The time-optimal tension schedule of one exact start: the physical bound a policy is compared with.

The env holds the tension for a control interval and integrates Eqs. (1a)-(1c) with ``n_k`` classical
RK4 substeps (:func:`tether_env.dynamics.step_hold`, ``n_k`` from the interval's start state by
:func:`tether_env.dynamics.substep_count`). This module transcribes exactly that map in CasADi and
solves, by IPOPT, the multiple-shooting feasibility problem of a deadline of ``N`` intervals:

* decision variables: the states ``X_0..X_N`` at the interval boundaries (``X_0`` fixed to the
  start) and one action ``a_k`` in [-1, 1] per interval (the env's affine tension map,
  :func:`tether_env.envs.core.action_to_tension_hat`);
* defects ``X_{k+1} = RK4^{n_k}(X_k, T_hat(a_k))`` with ``n_k`` fixed per interval from the guess's
  states and re-solved while the solution's own counts differ, so the schedule flies on the env
  exactly (to rounding);
* the env's failure limits at every boundary, with a small margin: ``lam_min < Lambda < lam_max``,
  ``|phi| < phi_max``; no tumbling, ``|Theta| <= theta_max`` (unwrapped, :data:`THETA_MAX_DEG`);
* the last ``hold_steps`` boundaries inside the success box (Theta unwrapped), each tolerance
  shrunk by :data:`BOX_MARGIN` so that rounding cannot fail the flown check;
* objective: a small penalty on action changes (the problem is one of feasibility).

The minimum mission time is then the smallest feasible integer ``N`` (times the control interval),
found by bisection between an infeasible and a feasible deadline; every NLP is warm-started from
the tuned rate-tracking law's own flight (time-compressed for a shorter deadline), from the
shortest feasible solution so far (compressed the same way) and, optionally, from constant-tension
flights. A deadline counts as feasible only when IPOPT converges *and* the schedule, flown on a
fresh env by :func:`fly_schedule`, succeeds. IPOPT is a local solver: an "infeasible" deadline is
one where none of these starts led to a feasible point (IPOPT's status is recorded), not a proof.

Command line::

    python -m agents.optimal --env TetherDeploy-v0 --out DIR
    python -m agents.optimal --env TetherRetrieve-v0 --l0-km 100 --lm-km 1 --out DIR [--seed S]

Needs the ``optimal`` extra (``casadi``, IPOPT bundled).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from tether_env import dynamics, env_scenario
from tether_env.atomic import atomic_write, write_text_atomic
from tether_env.envs import core
from tether_env.mission import state_to_physical

__all__ = [
    "BOX_MARGIN",
    "ENV_IDS",
    "LIMIT_MARGIN",
    "THETA_MAX_DEG",
    "FlownOutcome",
    "HorizonSolve",
    "MissionStart",
    "BOUND_TABLE_VERSION",
    "SHIPPED_BOUNDS",
    "NoFeasibleSchedule",
    "OptimalResult",
    "casadi_interval",
    "eval_starts",
    "load_bounds",
    "set_bounds",
    "shipped_bounds_path",
    "scenario_start",
    "solve_eval_starts",
    "start_key",
    "fly_law",
    "fly_schedule",
    "guess_check",
    "main",
    "mission_start",
    "optimal_schedule",
    "resample_guess",
    "solve_horizon",
]

ENV_IDS = ("TetherDeploy-v0", "TetherRetrieve-v0")
#: No tumbling: the largest |Theta| (deg, unwrapped) at any boundary. A tether that swings through
#: 180 deg and wraps back into the box is not a deployment (as in benchmarks/fastest_openloop.py).
THETA_MAX_DEG = 90.0
#: Each success-box tolerance is shrunk by this fraction in the NLP (2 %).
BOX_MARGIN = 0.02
#: The failure limits (lam_min, lam_max, phi_max) are tightened by this fraction in the NLP (1 %).
LIMIT_MARGIN = 0.01
#: IPOPT statuses that count as a converged (feasible) NLP.
_SOLVED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


# ---------------------------------------------------------------------------
# The start and the flown check.
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class MissionStart:
    """One exact start of an env: what ``gym.make(env_id, **env_kwargs).reset(seed=seed)`` gives.

    ``state`` is nondimensional (Lambda, Lambda', Theta, Theta', phi, phi'); ``physical`` the same in
    km, km/min, deg, deg/min. ``params`` is the episode's TaskParams (``env.unwrapped.mission_params``).
    """

    env_id: str
    env_kwargs: dict
    seed: int
    state: tuple
    physical: tuple
    params: Any = field(repr=False, compare=False)
    options: dict | None = None

    def key(self) -> str:
        """The start's key in a bound table: a hash of the env id, the mission, the control interval
        and the exact start state (floats by repr), so that a changed start finds no stale bound."""
        return start_key(self.env_id, self.params, self.state)


def _make_env(env_id: str, env_kwargs: dict):
    import gymnasium as gym

    import tether_env  # noqa: F401  (registers the ids)

    return gym.make(env_id, **env_kwargs)


def start_key(env_id: str, params: Any, state: Sequence[float]) -> str:
    """See :meth:`MissionStart.key` (16 hex digits)."""
    import hashlib

    text = json.dumps([env_id, repr(float(params.l0_km)), repr(float(params.lm_km)),
                       repr(float(params.control_interval_min)), [repr(float(v)) for v in state]])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def mission_start(env_id: str, l0_km: float | None = None, lm_km: float | None = None, seed: int | None = None,
                  options: dict | None = None, **env_kwargs: Any) -> MissionStart:
    """The start of ``env_id`` (lengths in km; None: the scenario's) after ``reset(seed, options)``.

    ``seed=None`` is the exact start: ``reset(seed=0)``, checked to equal the family's
    unperturbed initial state (so the env must not randomize it; a ValueError says so otherwise).
    ``options``: the reset options of an evaluation scenario (``randomize``, ``mission``).
    """
    if env_id not in ENV_IDS:
        raise ValueError(f"env_id must be one of {ENV_IDS}, got {env_id!r}")
    kw = dict(env_kwargs)
    if l0_km is not None:
        kw["l0_km"] = l0_km
    if lm_km is not None:
        kw["lm_km"] = lm_km
    env = _make_env(env_id, kw)
    try:
        env.reset(seed=0 if seed is None else int(seed), options=options)
        u = env.unwrapped
        p = u.mission_params
        state = tuple(float(v) for v in u.state)
    finally:
        env.close()
    if seed is None and state != tuple(p.initial_state()):
        raise ValueError(f"reset(seed=0) of {env_id} with {kw} is randomized ({p.randomize}); pass a seed for a drawn start")
    phys = tuple(float(v) for v in state_to_physical(state, p.length_scale_km, p.omega_rad_s))
    return MissionStart(env_id, kw, 0 if seed is None else int(seed), state, phys, p, options)


@dataclass
class FlownOutcome:
    """A schedule flown on a fresh env from the same start.

    ``t_end_min``: the env's time (min) at the last step flown (the mission time of a success);
    ``reason``: the env's termination reason ("" if the schedule ran out first). ``margins``: per
    step (after the step), nondimensional distances to each limit of the NLP's constraints (>= 0
    satisfied): ``tension`` (1 - |a|), ``lam_min``, ``lam_max``, ``phi``, ``theta`` (unwrapped, to
    theta_max), and ``box`` (the least of the four box tolerances less the error, only over the
    last ``hold_steps`` steps flown, else NaN).
    """

    success: bool
    steps: int
    t_end_min: float
    reason: str
    states: np.ndarray
    margins: dict
    min_margin: float

    def summary(self) -> dict:
        return {"success": self.success, "steps": self.steps, "t_end_min": self.t_end_min, "reason": self.reason,
                "min_margin": self.min_margin,
                "min_margins": {k: float(np.nanmin(v)) if np.isfinite(v).any() else None for k, v in self.margins.items()}}


def _margins(states: np.ndarray, actions: np.ndarray, p, hold_steps: int, theta_max_rad: float) -> dict:
    lam, dlam, th, _, ph, _ = states[:, 1:]
    m = {
        "tension": 1.0 - np.abs(actions),
        "lam_min": lam - p.lam_min,
        "lam_max": p.lam_max - lam,
        "phi": p.phi_max_rad - np.abs(ph),
        "theta": theta_max_rad - np.abs(th),
    }
    box = np.full(lam.shape, np.nan)
    k0 = max(0, lam.size - hold_steps)
    box[k0:] = np.min([p.tol_lam - np.abs(lam[k0:] - p.lam_m), p.tol_dlam - np.abs(dlam[k0:]),
                       p.tol_angle_rad - np.abs(th[k0:]), p.tol_angle_rad - np.abs(ph[k0:])], axis=0)
    m["box"] = box
    return m


def fly_schedule(env_id: str, start: MissionStart, actions: Sequence[float],
                 theta_max_deg: float = THETA_MAX_DEG) -> FlownOutcome:
    """Step a fresh ``env_id`` env, reset to ``start``, with ``actions`` (one per control interval)
    until it terminates or the actions run out; the outcome and the per-step constraint margins."""
    env = _make_env(env_id, start.env_kwargs)
    try:
        env.reset(seed=start.seed, options=start.options)
        u = env.unwrapped
        if tuple(u.state) != tuple(start.state):
            raise ValueError(f"the env's start {u.state} is not the given start {start.state}")
        p = u.mission_params
        states = [tuple(u.state)]
        flown = []
        info: dict = {"t_min": 0.0, "termination_reason": "", "is_success": False}
        for a in actions:
            a = float(a)
            _, _, term, trunc, info = env.step(np.array([a], dtype=np.float64))  # float64: the exact action
            states.append(tuple(u.state))
            flown.append(min(1.0, max(-1.0, a)))
            if term or trunc:
                break
    finally:
        env.close()
    x = np.array(states, dtype=np.float64).T
    a = np.array(flown, dtype=np.float64)
    m = _margins(x, a, p, p.hold_steps, math.radians(theta_max_deg))
    vals = [v[np.isfinite(v)] for v in m.values()]
    low = min((float(v.min()) for v in vals if v.size), default=math.nan)
    if not np.isfinite(x).all():
        low = -math.inf
    return FlownOutcome(bool(info["is_success"]), len(a), float(info["t_min"]), str(info["termination_reason"]), x, m, low)


def fly_law(start: MissionStart) -> tuple[np.ndarray, np.ndarray, dict]:
    """Fly the tuned rate-tracking law from ``start``: states (6, K+1), actions (K,), the last info."""
    from agents.rate_tracking import RateTrackingPolicy

    env = _make_env(start.env_id, start.env_kwargs)
    try:
        obs, info = env.reset(seed=start.seed, options=start.options)
        u = env.unwrapped
        pol = RateTrackingPolicy(env)
        states, acts = [tuple(u.state)], []
        while True:
            a, _ = pol.predict(obs, deterministic=True)
            a = float(np.clip(np.asarray(a, dtype=np.float64).reshape(-1)[0], -1.0, 1.0))
            obs, _, term, trunc, info = env.step(np.array([a]))
            states.append(tuple(u.state))
            acts.append(a)
            if term or trunc:
                break
    finally:
        env.close()
    return np.array(states).T, np.array(acts), info


# ---------------------------------------------------------------------------
# The transcription.
# ---------------------------------------------------------------------------
_INTERVALS: dict = {}


def casadi_interval(n_sub: int, dtau: float):
    """The env's interval map as a CasADi SX Function ``(x[6], T_hat) -> x_next``: ``n_sub`` classical
    RK4 substeps of ``dtau / n_sub`` (tau units) with T_hat held, the operations of
    :func:`tether_env.dynamics.step_hold` in its order (the right-hand side is
    :func:`tether_env.dynamics.accelerations` itself, on SX). Cached per ``(n_sub, dtau)``."""
    import casadi as ca

    key = (int(n_sub), float(dtau))
    if key in _INTERVALS:
        return _INTERVALS[key]
    x = ca.SX.sym("x", 6)
    T = ca.SX.sym("T")

    def f(y):
        lam, dlam, th, dth, ph, dphi = (y[i] for i in range(6))
        ddlam, ddth, ddphi = dynamics.accelerations(lam, dlam, dth, dphi, ca.sin(th), ca.cos(th), ca.sin(ph), ca.cos(ph), T)
        return [dlam, ddlam, dth, ddth, dphi, ddphi]

    h = dtau / n_sub
    h2, h6 = 0.5 * h, h / 6.0
    y = [x[i] for i in range(6)]
    for _ in range(int(n_sub)):
        k = f(y)
        l_ = f([y[i] + h2 * k[i] for i in range(6)])
        m = f([y[i] + h2 * l_[i] for i in range(6)])
        n = f([y[i] + h * m[i] for i in range(6)])
        y = [y[i] + h6 * (k[i] + 2.0 * (l_[i] + m[i]) + n[i]) for i in range(6)]
    fn = ca.Function(f"rk4_{n_sub}", [x, T], [ca.vertcat(*y)])
    _INTERVALS[key] = fn
    return fn


def substep_counts(X: np.ndarray, p) -> np.ndarray:
    """The env's RK4 count of each interval, from the states at the intervals' starts (X: (6, N+1))."""
    return np.array([dynamics.substep_count(tuple(X[:, k]), p.dtau, p.step_rate) for k in range(X.shape[1] - 1)], dtype=np.int64)


@dataclass
class HorizonSolve:
    """One deadline's NLP: IPOPT's status, whether it converged and its schedule flew to a success."""

    N: int
    status: str
    converged: bool
    feasible: bool
    X: np.ndarray | None
    A: np.ndarray | None
    n_sub: np.ndarray | None
    iterations: int
    seconds: float
    guess: str
    flown: FlownOutcome | None = None
    recounts: int = 0

    def summary(self) -> dict:
        return {"N": self.N, "status": self.status, "converged": self.converged, "feasible": self.feasible,
                "iterations": self.iterations, "seconds": round(self.seconds, 3), "guess": self.guess,
                "recounts": self.recounts, "flown": None if self.flown is None else self.flown.summary()}


#: Absolute margin (rad) inside the no-tumbling bound: IPOPT may overstep a bound by ~1e-8
#: (its bound_relax_factor), and the flown check holds |Theta| <= theta_max itself.
_THETA_EPS = 1e-6


def _bounds(p, N: int, start: Sequence[float], theta_max_rad: float, box_margin: float, limit_margin: float):
    inf = math.inf
    theta_max_rad = theta_max_rad - _THETA_EPS
    lo = np.tile(np.array([p.lam_min * (1 + limit_margin), -inf, -theta_max_rad, -inf, -p.phi_max_rad * (1 - limit_margin), -inf]),
                 (N + 1, 1)).T
    hi = np.tile(np.array([p.lam_max * (1 - limit_margin), inf, theta_max_rad, inf, p.phi_max_rad * (1 - limit_margin), inf]),
                 (N + 1, 1)).T
    lo[:, 0] = hi[:, 0] = start
    s = 1.0 - box_margin
    k0 = N + 1 - p.hold_steps  # the last hold_steps boundaries: hold counts 1..hold_steps
    box_lo = np.array([p.lam_m - s * p.tol_lam, -s * p.tol_dlam, -s * p.tol_angle_rad, -inf, -s * p.tol_angle_rad, -inf])
    box_hi = np.array([p.lam_m + s * p.tol_lam, s * p.tol_dlam, s * p.tol_angle_rad, inf, s * p.tol_angle_rad, inf])
    lo[:, k0:] = np.maximum(lo[:, k0:], box_lo[:, None])
    hi[:, k0:] = np.minimum(hi[:, k0:], box_hi[:, None])
    return lo, hi


_SOLVERS: dict = {}


def _solve_counts(p, start, N, X0, A0, n_sub, theta_max_rad, box_margin, limit_margin, reg, max_iter, tol, verbose,
                  pinned=()):
    import casadi as ca

    t_lo, t_span = p.tension_min_hat, p.tension_max_hat - p.tension_min_hat
    lbg, ubg = [np.zeros(6 * N)], [np.zeros(6 * N)]
    caps = {k: int(n_sub[k]) * p.step_rate / p.dtau * (1.0 - 1e-7) for k in pinned}
    for k in pinned:
        lbg.append(np.array([-np.inf, -np.inf, -(caps[k] - 1.0), -caps[k]]))
        ubg.append(np.array([0.0, 0.0, caps[k] - 1.0, caps[k]]))
    lo, hi = _bounds(p, N, start, theta_max_rad, box_margin, limit_margin)
    lbw = np.concatenate([lo.T.reshape(-1), -np.ones(N)])
    ubw = np.concatenate([hi.T.reshape(-1), np.ones(N)])
    w0 = np.concatenate([np.asarray(X0, dtype=np.float64).T.reshape(-1), np.clip(A0, -1, 1)])
    w0 = np.clip(w0, np.where(np.isfinite(lbw), lbw, -1e300), np.where(np.isfinite(ubw), ubw, 1e300))
    opts = {"ipopt.print_level": 5 if verbose else 0, "print_time": False, "ipopt.max_iter": int(max_iter),
            "ipopt.tol": tol, "ipopt.constr_viol_tol": 1e-10, "ipopt.acceptable_constr_viol_tol": 1e-9,
            "ipopt.mu_strategy": "adaptive", "ipopt.sb": "yes"}
    # The NLP depends on the start only through its bounds: the solver of one (N, counts, pins,
    # settings) serves every guess of that deadline (building it, derivatives included, is ~30 %
    # of a solve).
    key = (N, tuple(int(v) for v in n_sub), tuple(sorted(caps.items())), float(reg), float(tol), int(max_iter),
           bool(verbose), float(p.dtau), float(t_lo), float(t_span))
    solver = _SOLVERS.get(key)
    if solver is None:
        X = ca.SX.sym("X", 6, N + 1)
        A = ca.SX.sym("A", 1, N)
        g = []
        for k in range(N):
            T = t_lo + 0.5 * (A[0, k] + 1.0) * t_span  # core.action_to_tension_hat
            g.append(X[:, k + 1] - casadi_interval(int(n_sub[k]), p.dtau)(X[:, k], T))
        # A pinned interval keeps the env's count at n_k: rate_scale(X_k) <= n_k step_rate / dtau
        # (dynamics.substep_count), each term of the max as a smooth inequality.
        for k in pinned:
            lam, dlam, dth, dphi = X[0, k], X[1, k], X[3, k], X[5, k]
            g.append(ca.vertcat(dlam - caps[k] * lam, -dlam - caps[k] * lam, dth, dphi))
        obj = reg * ca.sumsqr(A[0, 1:] - A[0, :-1])
        w = ca.vertcat(ca.vec(X), ca.vec(A))
        solver = ca.nlpsol("tether_min_time", "ipopt", {"x": w, "f": obj, "g": ca.vertcat(*g)}, opts)
        _SOLVERS.clear()  # one at a time: a solver holds its whole expression graph
        _SOLVERS[key] = solver
    sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
    st = solver.stats()
    wv = np.asarray(sol["x"]).reshape(-1)
    Xs = wv[: 6 * (N + 1)].reshape(N + 1, 6).T
    As = np.clip(wv[6 * (N + 1):], -1.0, 1.0)
    return str(st["return_status"]), int(st.get("iter_count", -1)), Xs, As


def solve_horizon(start: MissionStart, N: int, X_guess: np.ndarray, A_guess: np.ndarray, guess_name: str = "",
                  theta_max_deg: float = THETA_MAX_DEG, box_margin: float = BOX_MARGIN, limit_margin: float = LIMIT_MARGIN,
                  reg: float = 1e-4, max_iter: int = 400, tol: float = 1e-8, max_recounts: int = 4,
                  verbose: bool = False, prefix: Sequence[float] = ()) -> HorizonSolve:
    """The feasibility NLP of a deadline of ``N`` control intervals, from the guess ``X_guess`` (6, N+1)
    and ``A_guess`` (N,). The RK4 counts come from the guess's states; while the solution's own
    counts differ it is re-solved from itself with them (at most ``max_recounts`` times); an interval
    whose count changes again is pinned to the smaller count by bounding its start's rates (the
    count sits on a step of ``substep_count``'s ceil). A converged schedule is flown on the env
    (:func:`fly_schedule`) even if its counts did not settle: ``feasible`` means the flight succeeded
    with every margin >= 0.

    ``prefix``: actions already flown from ``start`` (a receding-horizon re-solve, agents.nmpc). The
    NLP then starts from the exact state those actions reach on the env, and the flown check flies
    ``prefix`` followed by the schedule from ``start`` (so ``flown`` counts the prefix's steps too)."""
    p = start.params
    if N <= p.hold_steps:
        raise ValueError(f"N must exceed hold_steps = {p.hold_steps}, got {N}")
    t0 = time.perf_counter()
    prefix = [float(a) for a in prefix]
    x_start = start.state
    if prefix:  # the env is deterministic: replaying the prefix gives the current state bit for bit
        done = fly_schedule(start.env_id, start, prefix, theta_max_deg)
        if done.steps != len(prefix) or done.reason:
            raise ValueError(f"prefix of {len(prefix)} actions ends the episode after {done.steps} ({done.reason!r}); "
                             "a re-solve needs a running episode")
        x_start = tuple(float(v) for v in done.states[:, -1])
    n_sub = substep_counts(np.asarray(X_guess), p)
    X0, A0 = np.asarray(X_guess, dtype=np.float64), np.asarray(A_guess, dtype=np.float64)
    iters = 0
    pinned: set[int] = set()
    for r in range(max_recounts + 1):
        status, it, Xs, As = _solve_counts(p, x_start, N, X0, A0, n_sub, math.radians(theta_max_deg), box_margin,
                                           limit_margin, reg, max_iter, tol, verbose, sorted(pinned))
        iters += it
        converged = status in _SOLVED
        if not converged:
            return HorizonSolve(N, status, False, False, Xs, As, n_sub, iters, time.perf_counter() - t0, guess_name, None, r)
        own = substep_counts(Xs, p)
        if np.array_equal(own, n_sub):
            break
        changed = np.flatnonzero(own != n_sub)
        if r > 0:  # a second change: pin those intervals to the smaller count
            new = own.copy()
            new[changed] = np.minimum(own[changed], n_sub[changed])
            pinned.update(int(k) for k in changed)
            own = new
        n_sub, X0, A0 = own, Xs, As
    else:
        status = "substep_counts_not_settled"
    flown = fly_schedule(start.env_id, start, prefix + As.tolist(), theta_max_deg)
    ok = flown.success and flown.min_margin >= 0.0
    return HorizonSolve(N, status, True, ok, Xs, As, n_sub, iters, time.perf_counter() - t0, guess_name, flown, r)


def resample_guess(X: np.ndarray, A: np.ndarray, N_new: int, hold_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Time-compress (or stretch) a trajectory of ``N = len(A)`` intervals to ``N_new``: the approach
    (all but the last ``hold_steps`` intervals) is resampled linearly in time, its rates scaled by the
    time factor; the hold at the end is kept as it is. ``hold_steps=0`` resamples the whole path."""
    N = len(A)
    pre, pre_new = N - hold_steps, N_new - hold_steps
    if pre < 1 or pre_new < 1:
        raise ValueError(f"both deadlines must exceed hold_steps = {hold_steps}, got {N} and {N_new}")
    s = np.arange(pre_new + 1) * (pre / pre_new)
    Xa = np.array([np.interp(s, np.arange(pre + 1), X[i, : pre + 1]) for i in range(6)])
    Xa[[1, 3, 5]] *= pre / pre_new  # d/dtau of a compressed path
    sa = np.clip((np.arange(pre_new) + 0.5) * (pre / pre_new) - 0.5, 0, pre - 1)
    Aa = np.interp(sa, np.arange(pre), A[:pre])
    Xn = np.concatenate([Xa, X[:, pre + 1:]], axis=1)
    An = np.concatenate([Aa, A[pre:]])
    Xn[:, 0] = X[:, 0]
    return Xn, An


def _constant_guess(start: MissionStart, a: float, N: int) -> tuple[np.ndarray, np.ndarray]:
    # A constant-tension flight, states held at their last finite value after a failure.
    p = start.params
    x = [tuple(start.state)]
    for _ in range(N):
        s = x[-1]
        new = dynamics.step_hold(s, core.action_to_tension_hat(a, p), p.dtau, dynamics.substep_count(s, p.dtau, p.step_rate),
                                 p.phi_max_rad)
        x.append(new if core.failure_code(new, p) == 0 else s)
    return np.array(x).T, np.full(N, float(a))


def _constant_guesses(start: MissionStart, n: int, N: int) -> list[tuple[str, Callable[[], tuple[np.ndarray, np.ndarray]]]]:
    # ``n`` constant-tension guesses of N intervals, the actions spread evenly inside (-1, 1).
    levels = [-1.0 + 2.0 * (j + 1) / (n + 1) for j in range(n)]
    return [(f"const_{a:+.2f}", lambda a=a: _constant_guess(start, a, N)) for a in levels]


@dataclass
class OptimalResult:
    """The minimum mission time of one start and its schedule.

    ``t_opt_min = N_opt * control_interval_min`` (the hold included), ``actions`` (N_opt,) in [-1, 1],
    ``tension_N`` the same in newtons; ``bracket`` = (N_infeasible, N_opt) in intervals (the lower
    end None if not solved); ``solves``: every NLP's summary in order; ``flown``: the optimum's flown
    outcome; ``law``: the tuned law's outcome from the same start.
    """

    env_id: str
    start: MissionStart
    N_opt: int
    t_opt_min: float
    actions: np.ndarray
    tension_N: np.ndarray
    states: np.ndarray
    status: str
    bracket: tuple
    bracket_status: tuple
    flown: FlownOutcome
    law: dict
    solves: list
    seconds: float
    constraints: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        p = self.start.params
        return {
            "env_id": self.env_id, "scenario": p.scenario, "l0_km": p.l0_km, "lm_km": p.lm_km, "seed": self.start.seed,
            "env_kwargs": self.start.env_kwargs, "options": self.start.options, "key": self.start.key(),
            "t_opt_min": self.t_opt_min, "N_opt": self.N_opt, "control_interval_min": p.control_interval_min,
            "start": {"nondimensional": dict(zip(dynamics.STATE_NAMES, self.start.state)),
                      "physical": dict(zip(("l_km", "ldot_km_per_min", "theta_deg", "thetadot_deg_per_min", "phi_deg",
                                            "phidot_deg_per_min"), self.start.physical))},
            "solver_status": self.status,
            "bracket_intervals": list(self.bracket), "bracket_min": [None if n is None else n * p.control_interval_min
                                                                   for n in self.bracket],
            "bracket_status": list(self.bracket_status),
            "flown": self.flown.summary(), "law": self.law,
            "constraints": self.constraints,
            "solves": self.solves, "seconds": round(self.seconds, 2),
        }


class NoFeasibleSchedule(RuntimeError):
    """The solver found no feasible schedule at the upper deadline (e.g. too few IPOPT iterations)."""


def optimal_schedule(env_id: str, l0_km: float | None = None, lm_km: float | None = None, seed: int | None = None,
                     n_constant_guesses: int = 0, max_iter: int = 400, log: Callable[[str], None] | None = None,
                     n_low: int | None = None, env_kwargs: dict | None = None, theta_max_deg: float = THETA_MAX_DEG,
                     box_margin: float = BOX_MARGIN, limit_margin: float = LIMIT_MARGIN, start: MissionStart | None = None,
                     schedule: Sequence[float] | None = None, **solve_kw: Any) -> OptimalResult:
    """The minimum mission time (min) of one start of ``env_id`` (lengths km; ``seed=None``: the exact
    start, see :func:`mission_start`) and its tension schedule.

    Bisection on the deadline N between ``n_low`` (assumed infeasible; default ``hold_steps``, a
    mission that must be in the box one interval after the start, and solved at the end if it is
    the bracket's lower end) and the tuned law's own mission time (feasible: the law flew it). Each
    deadline is tried from the shortest feasible solution so far and from the law's flight, both
    time-compressed, then from ``n_constant_guesses`` constant-tension flights; the first feasible
    one counts. A flown success earlier than the deadline lowers the upper end at once.
    ``env_kwargs``: more keyword arguments of ``gym.make`` (e.g. ``control_interval_min``);
    ``theta_max_deg``, ``box_margin``, ``limit_margin`` and ``solve_kw``: those of :func:`solve_horizon`.
    ``start``: a :class:`MissionStart` made already (then the mission arguments are not used).
    ``schedule``: actions known to fly from the start to a success (e.g. :mod:`agents.nmpc`'s): solved
    at its own deadline from its flight first, so that the bisection starts below it when it is
    shorter than the law (ValueError if it does not fly to a success).
    """
    log = log or (lambda s: None)
    t0 = time.perf_counter()
    if start is None:
        start = mission_start(env_id, l0_km, lm_km, seed, **(env_kwargs or {}))
    elif start.env_id != env_id:
        raise ValueError(f"the start is of {start.env_id}, not of {env_id!r}")
    p = start.params
    X_law, A_law, info = fly_law(start)
    law = {"success": bool(info["is_success"]), "t_end_min": float(info["t_min"]), "reason": info["termination_reason"]}
    log(f"law: {law}")
    solves: list[HorizonSolve] = []

    def attempt(N: int, guesses: list[tuple[str, Callable[[], tuple[np.ndarray, np.ndarray]]]]) -> tuple[HorizonSolve, str]:
        # The first feasible solve of the guesses, else the last; and the verdicts of all, joined.
        verdicts: list[str] = []
        for name, make in guesses:
            Xg, Ag = make()
            r = solve_horizon(start, N, Xg, Ag, guess_name=name, max_iter=max_iter, theta_max_deg=theta_max_deg,
                              box_margin=box_margin, limit_margin=limit_margin, **solve_kw)
            solves.append(r)
            log(f"N={N} ({N * p.control_interval_min:.1f} min) guess={name}: {r.status}, feasible={r.feasible}, "
                f"{r.iterations} it, {r.seconds:.1f} s" + ("" if r.flown is None else
                                                           f", flown {r.flown.reason or 'no end'} at {r.flown.t_end_min:.1f} min"))
            v = r.status if r.flown is None or r.feasible else (
                f"{r.status} but flown {r.flown.reason or 'without success'}" if not r.flown.success
                else f"{r.status} but flown with a margin of {r.flown.min_margin:.3g}")
            if v not in verdicts:
                verdicts.append(v)
            if r.feasible:
                break
        return r, "/".join(verdicts)

    def guesses_for(N: int) -> list:
        g = []
        if best is not None:
            g.append((f"best_N{best.N}", lambda: resample_guess(best.X, best.A, N, p.hold_steps)))
        if law["success"]:
            g.append(("law", lambda: resample_guess(X_law, A_law, N, p.hold_steps)))
        return g + _constant_guesses(start, n_constant_guesses, N)

    best: HorizonSolve | None = None
    lo = p.hold_steps if n_low is None else int(n_low)
    lo_status = "assumed"
    if law["success"] and len(A_law) - lo > 1:
        # The law's own flight proves its deadline: the bisection starts below it, unsolved there.
        hi = len(A_law)
    else:
        hi = len(A_law) if law["success"] else p.max_steps
        r, _ = attempt(hi, guesses_for(hi) if law["success"] else
                       [("law_held", lambda: _extend(X_law, A_law, hi))] + guesses_for(hi))
        if not r.feasible:
            raise NoFeasibleSchedule(f"no feasible schedule at the upper deadline N = {hi} ({r.status})")
        best = _cut(r)  # a flown success before the deadline lowers it at once
        hi = best.N
    if schedule is not None:
        given = fly_schedule(env_id, start, schedule, theta_max_deg)
        if not given.success:
            raise ValueError(f"schedule does not fly to a success from this start ({given.reason or 'no end'} "
                             f"after {given.steps} steps)")
        if given.steps < hi:
            A_given = np.asarray([float(a) for a in schedule][:given.steps])
            r, _ = attempt(given.steps, [("schedule", lambda: (given.states, A_given))])
            if r.feasible:
                best, hi = _cut(r), min(hi, r.N)
    while True:
        while hi - lo > 1:
            mid = (lo + hi) // 2
            r, verdict = attempt(mid, guesses_for(mid))
            if r.feasible:
                best = _cut(r)
                hi = best.N
                if hi <= lo:  # a success below a deadline found infeasible: that end is void
                    lo, lo_status = hi - 1, "assumed"
            else:
                lo, lo_status = mid, verdict
        if lo_status != "assumed" or lo <= p.hold_steps:
            break
        # The bracket's lower end was never solved (the initial bound, or a success below it): solve it.
        r, verdict = attempt(lo, guesses_for(lo))
        if not r.feasible:
            lo_status = verdict
            break
        best = _cut(r)  # feasible after all: the bisection goes on below it
        hi = best.N
        lo, lo_status = (p.hold_steps if n_low is None else min(int(n_low), hi - 1)), "assumed"
    if best is None:  # nothing below the law's deadline: the optimum is the law's deadline, solved there
        r, _ = attempt(hi, guesses_for(hi))
        if not r.feasible:
            raise NoFeasibleSchedule(f"no feasible schedule at the law's deadline N = {hi} ({r.status})")
        best = _cut(r)
    flown = best.flown if best.flown.steps == best.N else fly_schedule(env_id, start, best.A, theta_max_deg)
    return OptimalResult(env_id, start, best.N, best.N * p.control_interval_min, best.A.copy(), np.array(
        [core.action_to_tension_hat(a, p) * p.newton_per_hat for a in best.A]), best.X, best.status, (lo, hi),
        (lo_status, best.status), flown, law, [s.summary() for s in solves], time.perf_counter() - t0,
        {"theta_max_deg": theta_max_deg, "box_margin": box_margin, "limit_margin": limit_margin})


def guess_check(start: MissionStart, N_opt: int, n_constant: int = 3, max_iter: int = 400,
                **solve_kw: Any) -> list[dict]:
    """Several initial guesses at the optimum's deadline ``N_opt`` and at the one below it: the
    law's flight and ``n_constant`` constant-tension flights, each time-compressed or flown to that
    deadline, solved from scratch (not from the optimum). Guesses that agree find ``N_opt``
    feasible and ``N_opt - 1`` not. One dict per solve: ``N``, ``guess``, ``status``, ``feasible``."""
    p = start.params
    X_law, A_law, info = fly_law(start)
    out = []
    for N in (N_opt, N_opt - 1):
        if N <= p.hold_steps:
            continue
        guesses = [("law", lambda N=N: resample_guess(X_law, A_law, N, p.hold_steps))] if info["is_success"] else []
        for name, make in guesses + _constant_guesses(start, n_constant, N):
            r = solve_horizon(start, N, *make(), guess_name=name, max_iter=max_iter, **solve_kw)
            out.append({"N": N, "t_min": N * p.control_interval_min, "guess": name, "status": r.status,
                        "feasible": r.feasible, "iterations": r.iterations, "seconds": round(r.seconds, 2)})
    return out


def _cut(r: HorizonSolve) -> HorizonSolve:
    # A feasible solve whose flight succeeded after ``steps`` < N intervals: its first ``steps`` intervals.
    f, steps = r.flown, r.flown.steps
    if steps == r.N:
        return r
    return HorizonSolve(steps, r.status, True, True, r.X[:, : steps + 1], r.A[:steps], r.n_sub[:steps], r.iterations,
                        r.seconds, r.guess + f"_cut{steps}", f, r.recounts)


def _extend(X: np.ndarray, A: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    # A failed or short flight padded to N intervals (last state and action held).
    k = len(A)
    if k >= N:
        return X[:, : N + 1], A[:N]
    return (np.concatenate([X, np.repeat(X[:, -1:], N - k, axis=1)], axis=1),
            np.concatenate([A, np.full(N - k, A[-1] if k else 0.0)]))


# ---------------------------------------------------------------------------
# The bound table: every start of the evaluation sets.
# ---------------------------------------------------------------------------
#: Version of the bound table's format.
BOUND_TABLE_VERSION = 1
#: The shipped bound table of an env, in the package (``agents/``).
SHIPPED_BOUNDS = "pretrained/bounds/{env_id}.json"


def scenario_start(env_id: str, evalset: Any, scenario: Mapping[str, Any]) -> MissionStart:
    """The start of one scenario (``{"seed", "options"}``) of an evaluation set (its env kwargs)."""
    return mission_start(env_id, seed=int(scenario["seed"]), options=scenario.get("options"), **evalset.env_kwargs)


def eval_starts(env_id: str, names: Any = None, n_episodes: int = 10, n_missions: int | None = None,
                env_kwargs: dict | None = None) -> list[tuple[str, int, MissionStart]]:
    """``(set name, episode, start)`` of every episode of the evaluation sets ``names`` (default all,
    at their default sizes, as ``train.py --evaluate`` builds them); a start shared by two sets (the
    paper case is the randomized set's episode 0) comes once, under its first set."""
    from agents.evaluation.sets import DEFAULT_EVAL_MISSIONS, EVAL_SET_NAMES, eval_sets

    sets = eval_sets(env_id, env_kwargs, EVAL_SET_NAMES if names is None else names, n_episodes=n_episodes,
                     n_missions=DEFAULT_EVAL_MISSIONS if n_missions is None else n_missions)
    out, seen = [], set()
    for name, es in sets.items():
        for i, sc in enumerate(es.scenarios):
            st = scenario_start(env_id, es, sc)
            if st.key() not in seen:
                seen.add(st.key())
                out.append((name, i, st))
    return out


def table_entry(res: OptimalResult, set_name: str, episode: int) -> dict:
    """One start's row of the bound table: the start, the bound and its bracket, the law's time, the
    schedule (the env's actions, one per interval) and the solver's effort."""
    j = res.to_json()
    return {"key": j["key"], "set": set_name, "episode": int(episode), "seed": j["seed"], "l0_km": j["l0_km"],
            "lm_km": j["lm_km"], "start": j["start"]["physical"], "t_opt_min": j["t_opt_min"], "N_opt": j["N_opt"],
            "bracket_min": j["bracket_min"], "bracket_status": j["bracket_status"], "solver_status": j["solver_status"],
            "flown": {k: j["flown"][k] for k in ("success", "steps", "t_end_min", "reason", "min_margin")},
            "law_t_min": j["law"]["t_end_min"] if j["law"]["success"] else None, "seconds": j["seconds"],
            "n_solves": len(j["solves"]), "actions": [float(a) for a in res.actions]}


def _claim(path: Path) -> bool:
    """Claim a start for this process (``path``: its ``.claim`` file, holding the pid): False if a
    live process holds it; a dead one's claim is taken over, so a killed run resumes."""
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        try:
            pid = int(path.read_text() or "0")
            os.kill(pid, 0)
            if pid != os.getpid():
                return False
        except (ValueError, ProcessLookupError, FileNotFoundError):
            pass
        except PermissionError:  # alive, another user's
            return False
        write_text_atomic(path, str(os.getpid()))
        return True
    with os.fdopen(fd, "w") as f:
        f.write(str(os.getpid()))
    return True


def solve_eval_starts(env_id: str, out: str | os.PathLike, log: Callable[[str], None] | None = None,
                      starts: list[tuple[str, int, MissionStart]] | None = None, **kw: Any) -> Path:
    """Solve every start of :func:`eval_starts` into ``out/starts/<key>.json``, then write
    ``out/bounds.json`` from every start solved so far (``"complete"`` says whether all are).

    A start solved already is skipped, so a killed run resumes; several processes may share ``out``
    (each start is claimed by one, :func:`_claim`). ``starts``: other ``(set, episode, start)`` rows
    than the evaluation sets'. ``kw``: those of :func:`optimal_schedule`."""
    log = log or (lambda s: None)
    out = Path(out)
    (out / "starts").mkdir(parents=True, exist_ok=True)
    starts = eval_starts(env_id) if starts is None else starts
    for k, (name, ep, st) in enumerate(starts):
        path = out / "starts" / f"{st.key()}.json"
        claim = path.with_suffix(".claim")
        if path.exists() or not _claim(claim):
            continue
        log(f"[{k + 1}/{len(starts)}] {name} episode {ep}: {st.params.l0_km:.4g} -> {st.params.lm_km:.4g} km")
        try:
            res = optimal_schedule(env_id, start=st, **kw)
            row = table_entry(res, name, ep)
        except NoFeasibleSchedule as e:
            row = {"key": st.key(), "set": name, "episode": ep, "seed": st.seed, "l0_km": st.params.l0_km,
                   "lm_km": st.params.lm_km, "t_opt_min": None, "solver_status": str(e)}
        write_text_atomic(path, json.dumps(row, default=_json_default) + "\n")
        claim.unlink(missing_ok=True)
        log(f"  t_opt {row['t_opt_min']} min (law {row.get('law_t_min')}), {row.get('seconds')} s")
    return write_bound_table(env_id, out, starts, kw)


def write_bound_table(env_id: str, out: Path, starts: list, kw: dict) -> Path:
    """``out/bounds.json`` from the solved starts in ``out/starts`` (see :func:`solve_eval_starts`)."""
    rows = {}
    for _, _, st in starts:
        path = out / "starts" / f"{st.key()}.json"
        if path.exists():
            rows[st.key()] = json.loads(path.read_text())
    table = {"version": BOUND_TABLE_VERSION, "env_id": env_id, "complete": len(rows) == len(starts),
             "n_starts": len(starts), "constraints": {"theta_max_deg": kw.get("theta_max_deg", THETA_MAX_DEG),
                                                       "box_margin": kw.get("box_margin", BOX_MARGIN),
                                                       "limit_margin": kw.get("limit_margin", LIMIT_MARGIN)},
             "command": f"python -m agents.optimal --env {env_id} --eval-sets --out DIR", "starts": rows}
    path = out / "bounds.json"
    write_text_atomic(path, json.dumps(table, indent=1, default=_json_default) + "\n")
    return path


def shipped_bounds_path(env_id: str) -> Path:
    """The shipped bound table of ``env_id`` (package data)."""
    if env_id not in ENV_IDS:
        raise ValueError(f"env_id must be one of {ENV_IDS}, got {env_id!r}")
    return Path(__file__).resolve().parent / SHIPPED_BOUNDS.format(env_id=env_id)


def load_bounds(env_id: str, path: str | os.PathLike | None = None) -> dict[str, dict]:
    """The bound table's rows by start key (:meth:`MissionStart.key`); the shipped table by default,
    an empty dict if it is not there."""
    p = Path(path) if path is not None else shipped_bounds_path(env_id)
    if not p.is_file():
        return {}
    from agents.safe_io import read_json_limited

    table = read_json_limited(p, max_bytes=16 << 20)  # a schedule per start: about 1 MB a table
    if not isinstance(table, dict) or table.get("version") != BOUND_TABLE_VERSION or table.get("env_id") != env_id:
        raise ValueError(f"{p} is not a version-{BOUND_TABLE_VERSION} bound table of {env_id}")
    return dict(table["starts"])


def set_bounds(env_id: str, evalset: Any, table: Mapping[str, dict] | None = None) -> list[float | None]:
    """The bound (``t_opt_min``, min) of each episode of an evaluation set
    (:class:`agents.evaluation.sets.EvalSet`), looked up by its start's key in ``table`` (default:
    the shipped table, :func:`load_bounds`); None where the table has no bound for that start."""
    table = load_bounds(env_id) if table is None else table
    if not table:
        return [None] * len(evalset.scenarios)
    out = []
    for sc in evalset.scenarios:
        row = table.get(scenario_start(env_id, evalset, sc).key())
        out.append(None if row is None or row.get("t_opt_min") is None else float(row["t_opt_min"]))
    return out


# ---------------------------------------------------------------------------
# Output and the command line.
# ---------------------------------------------------------------------------
def schedule_csv(res: OptimalResult) -> str:
    """One row per control interval: its start time (min), the action, the tension (N)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t_min", "action", "tension_N"])
    dt = res.start.params.control_interval_min
    for k, (a, t) in enumerate(zip(res.actions, res.tension_N)):
        w.writerow([f"{k * dt:.6g}", repr(float(a)), repr(float(t))])
    return buf.getvalue()


def plot(res: OptimalResult, path: str | os.PathLike) -> None:
    """Length (km), in-plane and out-of-plane angles (deg) and tension (N) against time (min), with the
    tuned law's flight from the same start for comparison."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = res.start.params
    X_law, A_law, _ = fly_law(res.start)
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for X, A, lab, st in ((res.flown.states, res.actions[: res.flown.steps], f"optimal ({res.t_opt_min:.1f} min)", "-"),
                          (X_law, A_law, f"rate-tracking law ({len(A_law) * p.control_interval_min:.1f} min)", "--")):
        t = np.arange(X.shape[1]) * p.control_interval_min
        l_km, _, th, _, ph, _ = state_to_physical(X, p.length_scale_km, p.omega_rad_s)
        ax[0].plot(t, l_km, st, label=lab)
        ax[1].plot(t, th, st, label=lab)
        ax[2].plot(t, ph, st, label=lab)
        tn = np.array([core.action_to_tension_hat(a, p) * p.newton_per_hat for a in A])
        ax[3].step(t[:-1], tn, st, where="post", label=lab)
    ax[0].axhline(p.lm_km, color="k", lw=0.5)
    ax[0].set_ylabel("length (km)")
    ax[1].set_ylabel("Theta (deg)")
    ax[2].set_ylabel("phi (deg)")
    ax[3].set_ylabel("tension (N)")
    ax[3].set_xlabel("time (min)")
    ax[0].legend()
    ax[0].set_title(f"{res.env_id}: {p.l0_km:g} -> {p.lm_km:g} km, minimum time {res.t_opt_min:.1f} min")
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)


def write_outputs(res: OptimalResult, out: str | os.PathLike, extra: dict | None = None) -> dict[str, Path]:
    """``optimal.json`` (with ``extra``'s entries), ``schedule.csv`` and ``optimal.png`` in ``out``
    (created), each atomically."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "optimal.json", "csv": out / "schedule.csv", "png": out / "optimal.png"}
    write_text_atomic(paths["json"], json.dumps({**res.to_json(), **(extra or {})}, indent=2, default=_json_default) + "\n")
    write_text_atomic(paths["csv"], schedule_csv(res))
    plot(res, paths["png"])
    return paths


def _json_default(o: Any):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON: {type(o).__name__}")


def _seed(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed must be an integer >= 0, got {s!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"--seed must be an integer >= 0, got {s!r}")
    return v


def _float_arg(flag: str, ok, allowed: str):
    """An argparse type: a float for which ``ok(v)`` holds, else an error naming ``flag``, the value and ``allowed``."""
    def parse(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and ok(v)):
            raise argparse.ArgumentTypeError(f"{flag} must be {allowed}, got {s!r}")
        return v
    return parse


_positive_min = _float_arg("--control-interval-min", lambda v: v > 0, "a time > 0 (min)")
_theta_max = _float_arg("--theta-max-deg", lambda v: 0 < v <= 180, "an angle in (0, 180] deg")


def _length(name: str):
    lo, hi = core.MISSION_LENGTH_LIMITS_KM

    def parse(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            v = math.nan
        if not (math.isfinite(v) and lo <= v <= hi):
            raise argparse.ArgumentTypeError(f"{name} must be a length in [{lo:g}, {hi:g}] km, got {s!r}")
        return v

    return parse


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m agents.optimal", description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", required=True, choices=ENV_IDS, help="env id")
    ap.add_argument("--l0-km", type=_length("--l0-km"), default=None, help="start length (km; default: the scenario's)")
    ap.add_argument("--lm-km", type=_length("--lm-km"), default=None, help="mission length (km; default: the scenario's)")
    ap.add_argument("--seed", type=_seed, default=None,
                    help="reset seed of the start (default: the exact, unperturbed start of reset(seed=0))")
    ap.add_argument("--control-interval-min", type=_positive_min, default=None,
                    help="the env's tension hold time (min; default: the env's, 0.1)")
    ap.add_argument("--theta-max-deg", type=_theta_max, default=THETA_MAX_DEG,
                    help="no tumbling: the largest |Theta| (deg, unwrapped) at any step (default: %(default)s)")
    ap.add_argument("--out", required=True, help="output directory (created; not an existing file)")
    ap.add_argument("--eval-sets", action="store_true",
                    help="solve every start of the evaluation sets (paper, randomized, missions) into OUT/starts and "
                         "write the bound table OUT/bounds.json; resumes where OUT/starts has rows, and several "
                         "processes may share OUT")
    ap.add_argument("--constant-guesses", type=int, default=0, help="extra constant-tension initial guesses per deadline")
    ap.add_argument("--max-iter", type=int, default=400, help="IPOPT iterations per NLP (default: %(default)s)")
    ap.add_argument("--check-guesses", action="store_true",
                    help="then solve the optimum's deadline and the one below it from the law's flight and 3 "
                         "constant tensions, each from scratch, and record whether they agree (guess_check)")
    ap.add_argument("--quiet", action="store_true", help="print only the result")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        ap.error(f"--out {args.out!r} is an existing file; give a directory")
    from agents.safe_io import check_out_dir

    try:  # before the solve: an --out no directory can be made in (/proc/x, under a file) fails now
        check_out_dir(args.out)
    except ValueError as e:
        ap.error(str(e))
    if args.constant_guesses < 0 or args.max_iter < 1:
        ap.error(f"--constant-guesses must be >= 0 and --max-iter >= 1, got {args.constant_guesses} and {args.max_iter}")
    try:
        import casadi  # noqa: F401
    except ImportError:
        ap.error("casadi is not installed; pip install 'tether-env[optimal]'")
    scenario = env_scenario(args.env)
    env_kwargs = {} if args.control_interval_min is None else {"control_interval_min": args.control_interval_min}
    try:
        p = core.make_params(scenario, **{k: v for k, v in (("l0_km", args.l0_km), ("lm_km", args.lm_km)) if v is not None},
                             **env_kwargs)
    except ValueError as e:
        given = " ".join(f"{k} {v:g}" for k, v in (("--l0-km", args.l0_km), ("--lm-km", args.lm_km),
                                                    ("--control-interval-min", args.control_interval_min)) if v is not None)
        ap.error(f"{given or 'the default mission'} is not a valid mission of {args.env}: {e}")
    if p.deploying != (scenario == "deploy"):
        ap.error(f"{args.env} needs --l0-km {'<' if scenario == 'deploy' else '>'} --lm-km, got {p.l0_km:g} and {p.lm_km:g} km")
    log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    if args.eval_sets:
        if args.l0_km is not None or args.lm_km is not None or args.seed is not None or env_kwargs:
            ap.error("--eval-sets solves the evaluation sets' own starts; drop --l0-km, --lm-km, --seed and "
                     "--control-interval-min")
        path = solve_eval_starts(args.env, args.out, log=print, n_constant_guesses=args.constant_guesses,
                                 max_iter=args.max_iter, theta_max_deg=args.theta_max_deg)
        table = json.loads(path.read_text())
        solved = [r for r in table["starts"].values() if r.get("t_opt_min") is not None]
        print(f"{args.env}: {len(table['starts'])}/{table['n_starts']} starts in {path}, {len(solved)} with a bound")
        return 0
    try:
        res = optimal_schedule(args.env, args.l0_km, args.lm_km, args.seed, n_constant_guesses=args.constant_guesses,
                               max_iter=args.max_iter, log=log, env_kwargs=env_kwargs, theta_max_deg=args.theta_max_deg)
    except NoFeasibleSchedule as e:  # the solver found no schedule (e.g. too few --max-iter): an outcome, not a crash
        ap.exit(1, f"{ap.prog}: error: {e}; --max-iter {args.max_iter} (raise it, or --constant-guesses "
                   f"{args.constant_guesses}, to search harder)\n")
    extra = {}
    if args.check_guesses:
        extra["guess_check"] = guess_check(res.start, res.N_opt, max_iter=args.max_iter, theta_max_deg=args.theta_max_deg)
        for N in sorted({c["N"] for c in extra["guess_check"]}, reverse=True):
            rows = [c for c in extra["guess_check"] if c["N"] == N]
            print(f"N = {N} ({N * p.control_interval_min:.1f} min): feasible from "
                  f"{sum(c['feasible'] for c in rows)}/{len(rows)} guesses ({', '.join(c['guess'] + ': ' + c['status'] for c in rows)})")
    paths = write_outputs(res, args.out, extra)
    lo, hi = res.bracket
    print(f"{args.env} {p.l0_km:g} -> {p.lm_km:g} km: minimum time {res.t_opt_min:.1f} min (N = {res.N_opt} intervals; "
          f"N = {lo} {res.bracket_status[0]}); flown: {res.flown.reason} at {res.flown.t_end_min:.1f} min; "
          f"law {res.law['t_end_min']:.1f} min; {res.seconds:.0f} s")
    print(f"wrote {paths['json']}, {paths['csv']}, {paths['png']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
