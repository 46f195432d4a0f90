"""Equations of motion of a tethered subsatellite, Fujii, Uchiyama & Kokubun, Eqs. (1a)-(1c).

Frame (see ``docs/envs.md``): origin at the main body's centre of mass C on a circular orbit of rate
Omega; X radially outward, Y along the orbital velocity, Z along the orbital angular velocity.
The subsatellite sits at ``l (cos phi cos Theta, cos phi sin Theta, sin phi)``.

Everything here is nondimensional: ``tau = Omega t``, ``()' = d/dtau``,
``Lambda = l / |l0 - lm|`` and ``T_hat = T / (m Omega^2 |l0 - lm|)``.

The state is ``(Lambda, Lambda', Theta, Theta', phi, phi')`` with angles in radians. Two forms of
every function are given: a scalar one on plain floats with :mod:`math` (the single env's step
path) and a batched one on ``(6, N)`` numpy arrays (the vector env). Both call the same
arithmetic core, so each equation is written once.

Derivation (checked in the tests): with the Hill-frame Lagrangian per unit mass
``L = |r'|^2/2 + (x y' - y x') + 3x^2/2 - z^2/2`` and the tension as the generalized force
``-T_hat`` on Lambda, Lagrange's equations give Eqs. (1a)-(1c) below.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = [
    "STATE_NAMES",
    "radial_accel_free",
    "accelerations",
    "rhs",
    "rhs_batch",
    "libration_energy",
    "libration_energy_rate",
    "rate_scale",
    "substep_count",
    "substep_count_batch",
    "step_hold",
    "step_hold_batch",
    "validate_state",
    "DEFAULT_STEP_RATE",
    "MAX_SUBSTEPS",
    "MAX_HOLD_SUBSTEPS",
    "ADAPT_RATIO",
    "RATE_MAX",
]

STATE_NAMES = ("Lambda", "dLambda", "Theta", "dTheta", "phi", "dphi")

#: Default largest ``h * rate_scale`` of one RK4 substep (see :func:`substep_count`).
DEFAULT_STEP_RATE = 0.05
#: Hard cap on the RK4 substeps planned at once (at an interval's start, or at a re-plan).
MAX_SUBSTEPS = 4000
#: Hard cap on the RK4 substeps of one control interval, re-plans included (:func:`step_hold`).
MAX_HOLD_SUBSTEPS = 10 * MAX_SUBSTEPS
#: A substep whose end state has ``h * rate_scale > ADAPT_RATIO * step_rate`` re-plans the rest of
#: its interval (:func:`step_hold`): the state has sped up at least this many-fold within the hold.
ADAPT_RATIO = 2.0
#: Largest |Lambda'|, |Theta'|, |phi'| (per radian of orbit) a step may return; beyond it the
#: integration has diverged (the deployment starts at phi' = 70.7), and the step returns NaNs.
RATE_MAX = 1e12
_HALF_PI = 0.5 * math.pi


# ---------------------------------------------------------------------------
# Arithmetic cores: only + - * /, so they work on floats and on numpy arrays alike.
# ---------------------------------------------------------------------------
def radial_accel_free(lam, dphi, dth, c_th, s_ph, c_ph):
    """Tension-free part of Lambda'': ``Lambda'' + T_hat`` from Eq. (1a).

    ``Lambda (phi'^2 + cos^2 phi (Theta'^2 + 2 Theta' + 3 cos^2 Theta) - sin^2 phi)``. The same
    expression is the first term of the tension law, Eq. (5).
    """
    return lam * (dphi * dphi + c_ph * c_ph * (dth * dth + 2.0 * dth + 3.0 * c_th * c_th) - s_ph * s_ph)


def accelerations(lam, dlam, dth, dphi, s_th, c_th, s_ph, c_ph, tension_hat):
    """``(Lambda'', Theta'', phi'')`` from Eqs. (1a)-(1c), given the trig values of the angles.

    Eq. (1b) divided by ``Lambda cos phi``:
    ``Theta'' = 2 (Theta' + 1) (phi' tan phi - Lambda'/Lambda) - 3 sin Theta cos Theta``.
    Eq. (1c) divided by ``Lambda``:
    ``phi'' = -2 Lambda' phi'/Lambda - sin phi cos phi ((Theta' + 1)^2 + 3 cos^2 Theta)``.
    """
    w = dth + 1.0  # in-plane rate seen from inertial space
    ddlam = radial_accel_free(lam, dphi, dth, c_th, s_ph, c_ph) - tension_hat
    ddth = 2.0 * w * (dphi * s_ph / c_ph - dlam / lam) - 3.0 * s_th * c_th
    ddphi = -2.0 * dlam * dphi / lam - s_ph * c_ph * (w * w + 3.0 * c_th * c_th)
    return ddlam, ddth, ddphi


def _libration_energy(dth, dphi, s_th, s_ph, c_ph):
    # The b1 bracket of Eq. (3).
    c2 = c_ph * c_ph
    return dth * dth * c2 + dphi * dphi + 3.0 * s_th * s_th * c2 + 4.0 * s_ph * s_ph


def _libration_energy_rate(lam, dlam, dth, dphi, c_ph):
    # dW/dtau = -4 (Lambda'/Lambda)(Theta'^2 cos^2 phi + Theta' cos^2 phi + phi'^2), from Eqs. (1b)-(1c).
    c2 = c_ph * c_ph
    return -4.0 * dlam / lam * (c2 * (dth * dth + dth) + dphi * dphi)


def _rate_scale(lam, dlam, dth, dphi):
    # Fastest rate in the state: stretching |Lambda'|/Lambda, rotation |Theta'| + 1, |phi'|, and
    # the libration frequencies (sqrt 3 and 2, so at least 2).
    return max(abs(dlam) / lam, abs(dth) + 1.0, abs(dphi), 2.0)


# ---------------------------------------------------------------------------
# Scalar forms (plain floats).
# ---------------------------------------------------------------------------
def rhs(state: Sequence[float], tension_hat: float) -> tuple[float, float, float, float, float, float]:
    """Time derivative of the state, Eqs. (1a)-(1c), for one tether. ``tension_hat`` is T_hat."""
    lam, dlam, th, dth, ph, dphi = state
    ddlam, ddth, ddphi = accelerations(
        lam, dlam, dth, dphi, math.sin(th), math.cos(th), math.sin(ph), math.cos(ph), tension_hat
    )
    return dlam, ddlam, dth, ddth, dphi, ddphi


def libration_energy(state) -> float | np.ndarray:
    """W = Theta'^2 cos^2 phi + phi'^2 + 3 sin^2 Theta cos^2 phi + 4 sin^2 phi (Eq. 3's b1 bracket).

    Accepts one state (6 floats) or a batch ``(6, N)``.
    """
    if isinstance(state, np.ndarray) and state.ndim == 2:
        _, _, th, dth, ph, dphi = state
        return _libration_energy(dth, dphi, np.sin(th), np.sin(ph), np.cos(ph))
    _, _, th, dth, ph, dphi = state
    return _libration_energy(dth, dphi, math.sin(th), math.sin(ph), math.cos(ph))


def libration_energy_rate(state) -> float | np.ndarray:
    """dW/dtau along Eqs. (1b)-(1c); it does not depend on the tension. One state or ``(6, N)``."""
    if isinstance(state, np.ndarray) and state.ndim == 2:
        lam, dlam, _, dth, ph, dphi = state
        return _libration_energy_rate(lam, dlam, dth, dphi, np.cos(ph))
    lam, dlam, _, dth, ph, dphi = state
    return _libration_energy_rate(lam, dlam, dth, dphi, math.cos(ph))


def rate_scale(state: Sequence[float]) -> float:
    """Fastest rate of the state, in 1/tau; RK4 substeps are sized against it."""
    lam, dlam, _, dth, _, dphi = state
    return _rate_scale(lam, dlam, dth, dphi)


def _count(x: float) -> int:
    # ceil(x) clipped to [1, MAX_SUBSTEPS]; NaN gives 1, inf MAX_SUBSTEPS.
    if x <= 1.0 or x != x:
        return 1
    return math.ceil(x) if x < MAX_SUBSTEPS else MAX_SUBSTEPS


def substep_count(state: Sequence[float], dtau: float, step_rate: float = DEFAULT_STEP_RATE) -> int:
    """RK4 substeps for one hold of length ``dtau``: ``ceil(dtau * rate_scale / step_rate)``,
    clipped to [1, MAX_SUBSTEPS] (an overflow to inf gives MAX_SUBSTEPS, NaN gives 1).

    The count adapts to the state at the start of the interval, so the stiff start of a deployment
    (Lambda'/Lambda ~ 220, phi' ~ 70) takes many substeps and the slow phase takes one or two.
    Within the interval :func:`step_hold` re-plans it when the state speeds up (see there).
    """
    return _count(dtau * rate_scale(state) / step_rate)


def step_hold(
    state: Sequence[float],
    tension_hat: float,
    dtau: float,
    n_sub: int,
    phi_max_rad: float | None = None,
    step_rate: float | None = None,
) -> tuple[float, float, float, float, float, float]:
    """Advance one tether by ``dtau`` with T_hat held constant, by ``n_sub`` classical RK4 steps.

    With ``step_rate`` (the env passes its own), the substeps adapt within the hold: after a
    substep whose end state's ``h * rate_scale`` exceeds :data:`ADAPT_RATIO` ``* step_rate``, the
    rest of the interval is re-divided by :func:`substep_count`'s rule from that state (at most
    :data:`MAX_HOLD_SUBSTEPS` substeps in all). So a tension that reels the tether in within one
    hold (Lambda'/Lambda growing many-fold) is followed, where a count fixed at the interval's start
    diverges. The count set at the start bounds ``h * rate_scale`` by ``step_rate`` there, so an
    ordinary interval never re-plans and gives the same numbers as a fixed count.

    The equations are singular at Lambda = 0 and |phi| = 90 deg; a state run through them comes
    out huge but finite. So the integration stops at the first substep with ``Lambda <= 0`` or
    ``|phi| >= phi_max_rad`` (0 < phi_max_rad <= pi/2; the env passes its failure limit) and
    returns that state, for the caller to classify. With ``phi_max_rad=None`` the limit is
    90 deg and leaving the domain returns NaNs.

    Returns NaNs too when the state stops being finite or a rate exceeds :data:`RATE_MAX`
    (a diverged integration); the caller decides what that means.
    """
    h = dtau / n_sub
    h2 = 0.5 * h
    h6 = h / 6.0
    y0, y1, y2, y3, y4, y5 = state
    T = tension_hat
    f = rhs
    pm = _HALF_PI if phi_max_rad is None else phi_max_rad
    nan = math.nan
    left, done = n_sub, 0
    adapt = step_rate is not None
    limit = ADAPT_RATIO * step_rate if adapt else math.inf
    try:
        while left > 0:
            k0, k1, k2, k3, k4, k5 = f((y0, y1, y2, y3, y4, y5), T)
            l0, l1, l2, l3, l4, l5 = f((y0 + h2 * k0, y1 + h2 * k1, y2 + h2 * k2, y3 + h2 * k3, y4 + h2 * k4, y5 + h2 * k5), T)
            m0, m1, m2, m3, m4, m5 = f((y0 + h2 * l0, y1 + h2 * l1, y2 + h2 * l2, y3 + h2 * l3, y4 + h2 * l4, y5 + h2 * l5), T)
            n0, n1, n2, n3, n4, n5 = f((y0 + h * m0, y1 + h * m1, y2 + h * m2, y3 + h * m3, y4 + h * m4, y5 + h * m5), T)
            y0 += h6 * (k0 + 2.0 * (l0 + m0) + n0)
            y1 += h6 * (k1 + 2.0 * (l1 + m1) + n1)
            y2 += h6 * (k2 + 2.0 * (l2 + m2) + n2)
            y3 += h6 * (k3 + 2.0 * (l3 + m3) + n3)
            y4 += h6 * (k4 + 2.0 * (l4 + m4) + n4)
            y5 += h6 * (k5 + 2.0 * (l5 + m5) + n5)
            left -= 1
            done += 1
            if not (y0 > 0.0 and -pm < y4 < pm):  # also True for NaN
                if phi_max_rad is None:
                    return nan, nan, nan, nan, nan, nan
                break
            if adapt and left > 0:
                rate = _rate_scale(y0, y1, y3, y5)
                if h * rate > limit and done < MAX_HOLD_SUBSTEPS:
                    rest = h * left  # the time left in the interval, re-divided from this state
                    left = min(_count(rest * rate / step_rate), MAX_HOLD_SUBSTEPS - done)
                    h = rest / left
                    h2 = 0.5 * h
                    h6 = h / 6.0
    except (ZeroDivisionError, OverflowError, ValueError):
        return nan, nan, nan, nan, nan, nan
    if not (abs(y1) < RATE_MAX and abs(y3) < RATE_MAX and abs(y5) < RATE_MAX):
        return nan, nan, nan, nan, nan, nan
    return y0, y1, y2, y3, y4, y5


# ---------------------------------------------------------------------------
# Batched forms: state (6, N), tension (N,) or scalar.
# ---------------------------------------------------------------------------
def rhs_batch(state: np.ndarray, tension_hat) -> np.ndarray:
    """Time derivative of a ``(6, N)`` batch of states, Eqs. (1a)-(1c); returns ``(6, N)``."""
    lam, dlam, th, dth, ph, dphi = state
    s_th, c_th = np.sin(th), np.cos(th)
    s_ph, c_ph = np.sin(ph), np.cos(ph)
    ddlam, ddth, ddphi = accelerations(lam, dlam, dth, dphi, s_th, c_th, s_ph, c_ph, tension_hat)
    out = np.empty_like(state)
    out[0] = dlam
    out[1] = ddlam
    out[2] = dth
    out[3] = ddth
    out[4] = dphi
    out[5] = ddphi
    return out


def _count_batch(x: np.ndarray) -> np.ndarray:
    # _count on an array: ceil(x) clipped to [1, MAX_SUBSTEPS], NaN to 1.
    n = np.ceil(x)
    n = np.where(np.isnan(n), 1.0, n)  # inf clips to MAX_SUBSTEPS below
    return np.clip(n, 1, MAX_SUBSTEPS).astype(np.int64)


def _rate_scale_batch(y: np.ndarray) -> np.ndarray:
    # _rate_scale of each column of a (6, N) batch (the same float operations).
    return np.maximum.reduce([np.abs(y[1]) / y[0], np.abs(y[3]) + 1.0, np.abs(y[5]), np.full(y.shape[1], 2.0)])


def substep_count_batch(state: np.ndarray, dtau: float, step_rate: float = DEFAULT_STEP_RATE) -> np.ndarray:
    """Per-tether RK4 substep counts for a ``(6, N)`` batch; same rule as :func:`substep_count`."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _count_batch(dtau * _rate_scale_batch(np.asarray(state)) / step_rate)


def step_hold_batch(
    state: np.ndarray,
    tension_hat: np.ndarray,
    dtau: float,
    n_sub: np.ndarray,
    phi_max_rad: float | None = None,
    step_rate: float | None = None,
) -> np.ndarray:
    """Advance a ``(6, N)`` batch by ``dtau`` with per-tether T_hat held, each by its own RK4 count.

    Tether i takes ``n_sub[i]`` steps of ``dtau / n_sub[i]``, re-planned within the hold with
    ``step_rate`` exactly as :func:`step_hold` would, so a batch reproduces single-tether runs to
    rounding, including where a tether stops (``Lambda <= 0`` or ``|phi| >= phi_max_rad``) and
    which come back as NaN columns (non-finite, past :data:`RATE_MAX`, or out of the domain when
    ``phi_max_rad`` is None). Tethers that are done drop out of the loop.
    """
    y = np.array(state, dtype=np.float64, copy=True)
    left = np.array(n_sub, dtype=np.int64)  # substeps left in each hold (a copy: it counts down)
    done = np.zeros(left.shape, dtype=np.int64)
    T = np.broadcast_to(np.asarray(tension_hat, dtype=np.float64), left.shape)
    h = dtau / left
    pm = _HALF_PI if phi_max_rad is None else phi_max_rad
    adapt = step_rate is not None
    limit = ADAPT_RATIO * step_rate if adapt else math.inf
    stopped = np.zeros(left.shape, dtype=bool)  # at Lambda <= 0 or |phi| >= phi_max
    with np.errstate(all="ignore"):
        # Phase 1: every tether is still stepping; no indexing until one stops or re-plans.
        k, n_min = 0, int(left.min()) if left.size else 0
        while k < n_min:
            y = _rk4_batch(y, T, h)
            k += 1
            out = ~((y[0] > 0.0) & (np.abs(y[4]) < pm))
            if out.any():
                stopped |= out
                break
            if adapt and k < n_min:
                rate = _rate_scale_batch(y)
                if (h * rate > limit).any():
                    break
        left -= k
        done += k
        left[stopped] = 0
        if adapt:
            _replan(y, h, left, done, limit, step_rate)
        # Phase 2: only those with substeps left.
        while True:
            idx = np.flatnonzero(left > 0)
            if idx.size == 0:
                break
            yk = _rk4_batch(y[:, idx], T[idx], h[idx])
            y[:, idx] = yk
            left[idx] -= 1
            done[idx] += 1
            out = ~((yk[0] > 0.0) & (np.abs(yk[4]) < pm))
            if out.any():
                left[idx[out]] = 0
                stopped[idx[out]] = True
            if adapt:
                _replan(y, h, left, done, limit, step_rate, idx)
        bad = ~((np.abs(y[1]) < RATE_MAX) & (np.abs(y[3]) < RATE_MAX) & (np.abs(y[5]) < RATE_MAX))
    if phi_max_rad is None:
        bad |= stopped
    if bad.any():
        y[:, bad] = np.nan
    return y


def _replan(y, h, left, done, limit, step_rate, idx=None) -> None:
    # step_hold's re-plan, in place, for the tethers (of idx) with substeps left whose last
    # substep ended too fast for its h.
    idx = np.flatnonzero(left > 0) if idx is None else idx[left[idx] > 0]
    if idx.size == 0:
        return
    rate = _rate_scale_batch(y[:, idx])
    hot = (h[idx] * rate > limit) & (done[idx] < MAX_HOLD_SUBSTEPS)
    if not hot.any():
        return
    j = idx[hot]
    rest = h[j] * left[j]
    n = np.minimum(_count_batch(rest * rate[hot] / step_rate), MAX_HOLD_SUBSTEPS - done[j])
    left[j] = n
    h[j] = rest / n


def _rk4_batch(y: np.ndarray, T: np.ndarray, h: np.ndarray) -> np.ndarray:
    # Classical RK4, written so each operation matches step_hold's float order.
    h2 = 0.5 * h
    k = rhs_batch(y, T)
    l = rhs_batch(y + h2 * k, T)
    m = rhs_batch(y + h2 * l, T)
    n = rhs_batch(y + h * m, T)
    return y + (h / 6.0) * (k + 2.0 * (l + m) + n)


# ---------------------------------------------------------------------------
def validate_state(state: Sequence[float], name: str = "state") -> tuple[float, ...]:
    """Check a nondimensional state and return it as a tuple of floats.

    Raises ValueError for a wrong length, non-finite values, Lambda <= 0 or |phi| >= 90 deg
    (where Eqs. (1b)-(1c) are singular).
    """
    vals = tuple(float(v) for v in np.asarray(state, dtype=np.float64).reshape(-1))
    if len(vals) != 6:
        raise ValueError(f"{name} must have 6 entries {STATE_NAMES}, got {len(vals)}")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name} must be finite, got {vals}")
    if vals[0] <= 0.0:
        raise ValueError(f"{name}: Lambda must be > 0 (tether length), got {vals[0]}")
    if abs(vals[4]) >= 0.5 * math.pi:
        raise ValueError(
            f"{name}: |phi| must be < 90 deg (the equations are singular there), got {math.degrees(vals[4])} deg"
        )
    return vals
