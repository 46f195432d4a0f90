"""The strongest classical reference: a tuned rate-tracking tension law for both envs.

The law commands a reel rate ``Lambda'_ref`` and tracks it with the tension. With
``x = ln(Lambda / Lambda_m)`` the log length error (< 0 deploying, > 0 retrieving)::

    u_ref = clip(-c_A f + k_theta sin Theta + k_dtheta Theta'
                 + g_phi (1 - phi_fade (1 - |f|)) w_A (phi'^2 - 4 phi^2) / (phi'^2 + 4 phi^2 + eps),
                 -u_max, u_max),      f = clip(x / ln(taper), -1, 1),  c_A = c / (1 + A^2 / phi_a0^2)
    w_A = clip(5 (A / phi_off - 1), 0, 1)   (1 with phi_off = 0),   A = sqrt(phi^2 + phi'^2 / 4)
    Lambda'_ref = Lambda u_ref + kp gate (Lambda_m - Lambda),
                  gate = clip((sin Theta + gate_dth Theta' - gate_s0) / gate_w, 0, 1)
    Lambda'_ref = max(Lambda'_ref, sqrt(2 a_hold T_max (hold_frac Lambda_m - Lambda)))
                  while Lambda < hold_frac Lambda_m
    T_hat = F_free + k_d (Lambda' - Lambda'_ref)

* ``-c clip(x / ln taper)``: far from the mission length the tether is reeled at the constant log
  rate ``c`` (per radian of orbit); within a factor ``taper`` of it the rate tapers to zero
  linearly in ln l (as in :class:`agents.LengthRatePolicy`). Reeling in at ``u = -c`` holds the
  in-plane angle near the steady Coriolis lead ``1/2 asin(4c/3)`` of Eq. (1b).
* ``k_theta sin Theta``: from Eq. (1b), ``Theta'' = -2 (1 + Theta') u - 3/2 sin 2 Theta``: a log
  rate that grows with Theta pushes Theta back, so paying out less while the tether trails (and
  more on the forward swing) keeps the libration small while the length changes.
* ``k_dtheta Theta'``: the planar libration energy obeys ``dW/dtau = -4 u (Theta'^2 + Theta')``
  (physics notes), so ``u`` in phase with Theta' drains it.
* ``g_phi`` term: reeling in when phi' = 0 and paying out when |phi'| is largest drains the
  out-of-plane libration (Eq. 1c), which the deployment's initial phi' leaves large and a
  retrieval pumps up as 1/l.
* ``kp``, ``gate``, ``hold_frac`` (deploying; off by default): the phase-aware schedule of the
  physics notes. The braking curve stops the initial burst near the hold length
  ``hold_frac Lambda_m`` with the fraction ``a_hold`` of the tension ceiling; there the length
  holds while the tether swings back from its Coriolis lag (Theta < 0, the gate shut), and the
  absolute-rate term ``kp (Lambda_m - Lambda)``, which unlike a log rate stays large at a short
  tether, finishes the payout once the gate opens on the forward swing. While it pays out, the
  gate also caps the lag near ``asin(gate_s0)``.
* ``phi_off`` (off by default): the modulation stops once the out-of-plane amplitude ``A`` has
  fallen to ``phi_off`` (it ramps over the last 20 %). Its reel-rate swing peaks as phi crosses
  zero, just when the tether could enter the success box, whose reel-rate tolerance (0.1 % of
  lm per min, ``u`` = 0.014) no modulation deep enough to drain phi would meet; a libration of
  ``A`` of about 10 deg stays within 5 deg for more than the 5-min hold around a zero crossing.
* ``phi_a0`` (off by default): slows the reel log rate while the out-of-plane amplitude
  ``A = sqrt(phi^2 + phi'^2 / 4)`` is large, so that the ``g_phi`` modulation drains it first.
* ``brake_frac``: deploying, a tether faster than the law asks coasts (zero tension) until it
  meets the braking curve that full tension (scaled by ``brake_frac``) would follow to stop at
  the mission length: the least early tension, hence the least out-of-plane swing
  (``benchmarks/deploy_feasibility.py``). It only ever brakes a payout (``Lambda' > 0``).
* ``F_free``: the tension-free radial acceleration of Eq. (1a)
  (:func:`tether_env.dynamics.radial_accel_free`), so that ``Lambda'' = k_d (Lambda u_ref - Lambda')``
  wherever the tension range allows; the env clips the tension (a tether cannot push).

Each row of a batch uses its own mission (read from the observation). The gains are tuned per
scenario by :mod:`agents.tune_classical` (Optuna CMA-ES) on training seeds only, disjoint from
the final comparison's; the tuned values ship in ``agents/rate_tracking_gains.json`` and are the
defaults.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from agents.mission_function import TensionLawPolicy, find_task_params, frozen_mission
from tether_env.dynamics import radial_accel_free
from tether_env.envs.core import clip_array

__all__ = ["GainRows", "RateTrackingGains", "RateTrackingPolicy", "rate_tracking_tension_hat", "rate_tracking_tension_hat_rows",
           "load_tuned_gains",
           "load_tuned_schedule", "load_tuned_regions", "tuned_law_record", "law_from_record", "check_schedule", "check_region", "in_region", "GAINS_FILE"]

GAINS_FILE = Path(__file__).with_name("rate_tracking_gains.json")


@dataclass(frozen=True)
class RateTrackingGains:
    """Gains of :func:`rate_tracking_tension_hat`; nondimensional, rates per radian of orbit.

    Attributes:
        c: reel log rate far from the mission length, |Lambda'/Lambda|.
        taper: length ratio over which the rate tapers to zero (> 1).
        k_theta: in-plane angle feedback on the log rate, per unit sin Theta.
        k_dtheta: in-plane rate feedback, per unit Theta'.
        g_phi: out-of-plane modulation depth (0 turns it off).
        eps: rad^2 floor of the out-of-plane modulation's denominator.
        u_max: largest commanded |log rate|.
        k_d: rate-loop gain, T_hat per unit Lambda' error.
        phi_fade: in [0, 1]: how much of the out-of-plane modulation fades out at the mission
            length (depth ``g_phi (1 - phi_fade (1 - |f|))``); 1 lets the length settle there.
        brake_frac: in [0, 1]: coast along the braking curve of this fraction of the tension
            ceiling while paying out (0 turns it off); with ``hold_frac`` > 0 only short of the
            hold length.
        kp: absolute-rate gain: adds ``kp (Lambda_m - Lambda)`` to the commanded Lambda', a reel
            rate that, unlike the log rate, stays large at a short tether (0 turns it off).
        gate_s0, gate_w, gate_dth: the in-plane phase gate of the ``kp`` term,
            ``clip((sin Theta + gate_dth Theta' - gate_s0) / gate_w, 0, 1)``: it holds the length
            while the tether lags (Theta < 0) and pays out once it swings forward. The defaults
            (-2, 1, 0) keep the gate open.
        phi_a0: rad; slows the reel log rate to ``c / (1 + A^2 / phi_a0^2)`` while the
            out-of-plane amplitude ``A = sqrt(phi^2 + phi'^2 / 4)`` is large, so that the
            modulation can drain it before reeling in pumps it further (0 turns it off).
        hold_frac, a_hold: short of the hold length, the commanded Lambda' is at least the braking curve
            ``sqrt(2 a_hold T_max (hold_frac Lambda_m - Lambda))`` that stops the initial burst
            at the hold length ``hold_frac Lambda_m`` with the fraction ``a_hold`` of the tension
            ceiling, where the gated ``kp`` term takes over (0 turns it off).
        phi_off: rad; the out-of-plane modulation stops once ``A`` falls to ``phi_off``, ramping
            down between ``1.2 phi_off`` and ``phi_off`` (0 turns the cut-off off).
    """

    c: float = 0.3
    taper: float = 3.0
    k_theta: float = 0.0
    k_dtheta: float = 0.0
    g_phi: float = 0.6
    eps: float = 3e-4
    u_max: float = 5.0
    k_d: float = 5.0
    phi_fade: float = 0.0
    brake_frac: float = 0.0
    kp: float = 0.0
    gate_s0: float = -2.0
    gate_w: float = 1.0
    gate_dth: float = 0.0
    phi_a0: float = 0.0
    hold_frac: float = 0.0
    a_hold: float = 0.5
    phi_off: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"RateTrackingGains.{f.name} must be a finite number, got {v!r}")
            if f.name not in ("k_theta", "k_dtheta", "gate_s0", "gate_dth") and v < 0:
                raise ValueError(f"RateTrackingGains.{f.name} must be >= 0, got {v!r}")
        if self.taper <= 1.0:
            raise ValueError(f"RateTrackingGains.taper must be > 1, got {self.taper!r}")
        for name in ("phi_fade", "brake_frac", "hold_frac", "a_hold"):
            if getattr(self, name) > 1.0:
                raise ValueError(f"RateTrackingGains.{name} must be in [0, 1], got {getattr(self, name)!r}")
        if self.gate_w <= 0.0:
            raise ValueError(f"RateTrackingGains.gate_w must be > 0, got {self.gate_w!r}")
        if self.eps <= 0.0 or self.u_max <= 0.0:
            raise ValueError(f"RateTrackingGains.eps and u_max must be > 0, got {self.eps!r}, {self.u_max!r}")


def rate_tracking_tension_hat(state: np.ndarray, lam_m: Any, g: RateTrackingGains,
                              tension_max_hat: Any = None) -> np.ndarray:
    """Nondimensional tension of the rate-tracking law (module docstring).

    Args:
        state: ``(6, ...)`` nondimensional states ``(Lambda, Lambda', Theta, Theta', phi, phi')``, rad.
        lam_m: mission length Lambda_m, scalar or broadcastable to ``state[0]``.
        g: the gains.
        tension_max_hat: the mission's largest T_hat (scalar or broadcastable); needed only for
            ``brake_frac`` > 0.

    Returns:
        T_hat of the shape of ``state[0]``, unclipped (the env clips to its tension range).
    """
    lam, dlam, th, dth, ph, dph = state
    f = clip_array(np.log(lam / lam_m) / math.log(g.taper), -1.0, 1.0)
    a, b = dph * dph, 4.0 * ph * ph
    amp2 = ph * ph + 0.25 * a  # A^2, the out-of-plane amplitude squared
    depth = g.g_phi * (1.0 - g.phi_fade * (1.0 - np.abs(f)))
    if g.phi_off > 0.0:  # the modulation shuts off as A falls to phi_off
        depth = depth * clip_array(5.0 * (np.sqrt(amp2) / g.phi_off - 1.0), 0.0, 1.0)
    c = g.c if g.phi_a0 == 0.0 else g.c / (1.0 + amp2 / g.phi_a0**2)
    u = -c * f + g.k_theta * np.sin(th) + g.k_dtheta * dth + depth * (a - b) / (a + b + g.eps)
    u = clip_array(u, -g.u_max, g.u_max)
    free = radial_accel_free(lam, dph, dth, np.cos(th), np.sin(ph), np.cos(ph))  # Eq. (1a)
    ref = lam * u
    if g.kp:
        gate = clip_array((np.sin(th) + g.gate_dth * dth - g.gate_s0) / g.gate_w, 0.0, 1.0)
        ref = ref + g.kp * gate * (lam_m - lam)
    if g.hold_frac > 0.0 and tension_max_hat is not None:
        gap = g.hold_frac * lam_m - lam  # the curve only floors the payout short of the hold length
        ref = np.where(gap > 0.0, np.maximum(ref, np.sqrt(2.0 * g.a_hold * tension_max_hat * np.maximum(gap, 0.0))), ref)
    t_hat = free + g.k_d * (dlam - ref)
    if g.brake_frac > 0.0 and tension_max_hat is not None:
        # Coast along the braking curve: every early newton shortens the tether and adds to the
        # out-of-plane swing (h = Lambda^2 phi' is carried, Eq. 1c), so brake as late as it may.
        v_brake = np.sqrt(2.0 * g.brake_frac * tension_max_hat * np.maximum(lam_m - lam, 0.0))
        coast = (dlam > 0.0) & (dlam > lam * u) & (dlam < v_brake)  # coasting only brakes a payout
        if g.hold_frac > 0.0:
            coast &= lam < g.hold_frac * lam_m  # only the initial burst coasts, not the hold
        t_hat = np.where(coast, 0.0, t_hat)
    return t_hat


class GainRows:
    """Per-row gains for :func:`rate_tracking_tension_hat_rows`: each :class:`RateTrackingGains`
    field as an array (the row's gain set's value), with the scalars the law derives from a set
    (``log_taper = math.log(taper)``, ``a0_sq = phi_a0**2``) computed per set as the law computes them.

    Args:
        entries: the gain sets.
        idx: each row's index in ``entries`` (any shape: the rows' shape).
    """

    def __init__(self, entries: list[RateTrackingGains], idx: np.ndarray):
        idx = np.asarray(idx, dtype=np.int64)
        self.shape = idx.shape
        for f in fields(RateTrackingGains):
            setattr(self, f.name, np.array([getattr(g, f.name) for g in entries], dtype=np.float64)[idx])
        self.log_taper = np.array([math.log(g.taper) for g in entries])[idx]
        self.a0_sq = np.array([g.phi_a0**2 for g in entries])[idx]
        # Which rows take each branch of the scalar law (a branch no row takes is skipped).
        self.off, self.slowed = self.phi_off > 0.0, self.phi_a0 != 0.0
        self.gated, self.held, self.braked = self.kp != 0.0, self.hold_frac > 0.0, self.brake_frac > 0.0


def rate_tracking_tension_hat_rows(state: np.ndarray, lam_m: Any, g: GainRows, tension_max_hat: Any = None) -> np.ndarray:
    """:func:`rate_tracking_tension_hat` with each row's own gains (``g``), in one pass over the
    batch: row ``i`` gets the bits the scalar law gives it with its gain set (the same operations
    in the same order, each branch on the rows whose set takes it), so a batch of several gain sets
    costs one call instead of one per set. ``lam_m`` and ``tension_max_hat`` broadcast to the rows."""
    lam, dlam, th, dth, ph, dph = state
    f = clip_array(np.log(lam / lam_m) / g.log_taper, -1.0, 1.0)
    a, b = dph * dph, 4.0 * ph * ph
    amp2 = ph * ph + 0.25 * a
    depth = g.g_phi * (1.0 - g.phi_fade * (1.0 - np.abs(f)))
    if g.off.any():  # the modulation shuts off as A falls to phi_off (rows with phi_off > 0)
        off = np.where(g.off, g.phi_off, 1.0)  # a divisor for every row; the others keep depth
        depth = np.where(g.off, depth * clip_array(5.0 * (np.sqrt(amp2) / off - 1.0), 0.0, 1.0), depth)
    c = g.c
    if g.slowed.any():
        c = np.where(g.slowed, g.c / (1.0 + amp2 / np.where(g.slowed, g.a0_sq, 1.0)), g.c)
    u = -c * f + g.k_theta * np.sin(th) + g.k_dtheta * dth + depth * (a - b) / (a + b + g.eps)
    u = clip_array(u, -g.u_max, g.u_max)
    free = radial_accel_free(lam, dph, dth, np.cos(th), np.sin(ph), np.cos(ph))  # Eq. (1a)
    ref = lam * u
    if g.gated.any():
        gate = clip_array((np.sin(th) + g.gate_dth * dth - g.gate_s0) / g.gate_w, 0.0, 1.0)
        ref = np.where(g.gated, ref + g.kp * gate * (lam_m - lam), ref)
    if g.held.any() and tension_max_hat is not None:
        gap = g.hold_frac * lam_m - lam
        floor = np.sqrt(2.0 * g.a_hold * tension_max_hat * np.maximum(gap, 0.0))
        ref = np.where(g.held & (gap > 0.0), np.maximum(ref, floor), ref)
    t_hat = free + g.k_d * (dlam - ref)
    if g.braked.any() and tension_max_hat is not None:
        v_brake = np.sqrt(2.0 * g.brake_frac * tension_max_hat * np.maximum(lam_m - lam, 0.0))
        coast = (dlam > 0.0) & (dlam > lam * u) & (dlam < v_brake) & g.braked
        coast &= np.where(g.held, lam < g.hold_frac * lam_m, True)
        t_hat = np.where(coast, 0.0, t_hat)
    return t_hat


def load_tuned_gains(scenario: str) -> RateTrackingGains:
    """The shipped tuned base gains of ``"deploy"`` or ``"retrieve"`` (the schedule's first entry)."""
    return load_tuned_schedule(scenario)[0][1]


def tuned_law_record(scenario: str) -> dict[str, Any]:
    """The shipped tuned law of ``"deploy"`` or ``"retrieve"`` as plain data: the entry of
    :data:`GAINS_FILE` (``"gains"``, and optionally ``"schedule"`` and ``"regions"``), which
    :func:`law_from_record` reads. A learned policy on the law stores it, so that a retune of the
    shipped gains cannot change it. A missing file or entry is an error, never a fallback."""
    if scenario not in ("deploy", "retrieve"):
        raise ValueError(f"scenario must be 'deploy' or 'retrieve', got {scenario!r}")
    try:
        data = json.loads(GAINS_FILE.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"the tuned gains file {GAINS_FILE} is missing: it ships with the agents package "
                                "(reinstall tether-env), or write it with python -m agents.tune_classical --write") from None
    except (OSError, ValueError) as e:
        raise ValueError(f"cannot read the tuned gains file {GAINS_FILE}: {e}") from None
    if not isinstance(data, dict) or not isinstance(data.get(scenario), dict) or "gains" not in data[scenario]:
        raise ValueError(f"{GAINS_FILE} has no tuned {scenario!r} gains (an entry {{'{scenario}': {{'gains': ...}}}})")
    return data[scenario]


def law_from_record(record: Any) -> tuple[list[tuple[float, RateTrackingGains]],
                                          list[tuple[tuple[float, float], tuple[float, float], RateTrackingGains]]]:
    """``(schedule, regions)`` of a law record (:func:`tuned_law_record`'s form): the base gains at
    ``l0_min_km = 0``, then the ``"schedule"`` entries (``{"l0_min_km": ..., "gains": {...}}``), and
    the ``"regions"`` (``{"l0_km": [lo, hi], "lm_km": [lo, hi], "gains": {...}}``). ValueError
    naming the first bad entry."""
    def gains(g: Any, where: str) -> RateTrackingGains:
        try:
            return RateTrackingGains(**g)
        except TypeError as e:
            raise ValueError(f"a law record's {where} gains must be a mapping of {[f.name for f in fields(RateTrackingGains)]}, "
                             f"got {g!r} ({e})") from None

    if not isinstance(record, dict) or "gains" not in record:
        raise ValueError(f"a law record is a mapping with 'gains' (and optionally 'schedule', 'regions'), got {record!r}")
    try:
        schedule = [(0.0, gains(record["gains"], "base"))]
        schedule += [(float(e["l0_min_km"]), gains(e["gains"], "schedule")) for e in record.get("schedule", [])]
        regions = [(*check_region(e["l0_km"], e["lm_km"]), gains(e["gains"], "region")) for e in record.get("regions", [])]
    except (KeyError, TypeError) as e:
        raise ValueError(f"a law record's schedule or regions entry is malformed: {type(e).__name__}: {e}") from None
    return check_schedule(schedule), regions


def load_tuned_schedule(scenario: str) -> list[tuple[float, RateTrackingGains]]:
    """The shipped gain schedule: ``[(l0_min_km, gains), ...]`` in increasing ``l0_min_km``, the first
    at 0. A mission uses the last entry whose ``l0_min_km`` its start length reaches."""
    return law_from_record(tuned_law_record(scenario))[0]


def check_region(l0_km: Any, lm_km: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    """ValueError unless ``l0_km`` and ``lm_km`` are ``(low, high)`` pairs of finite lengths, 0 < low < high."""
    out = []
    for name, box in (("l0_km", l0_km), ("lm_km", lm_km)):
        try:
            lo, hi = (float(v) for v in box)
        except (TypeError, ValueError):
            raise ValueError(f"a gain region's {name} must be a (low, high) pair, got {box!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
            raise ValueError(f"a gain region's {name} must have 0 < low < high, got {box!r}")
        out.append((lo, hi))
    return out[0], out[1]


def in_region(region: tuple, l0_km: Any, lm_km: Any) -> Any:
    """Whether missions (scalars or arrays) lie in ``region = ((l0_lo, l0_hi), (lm_lo, lm_hi))``, bounds included."""
    (l0_lo, l0_hi), (lm_lo, lm_hi) = region
    return (l0_km >= l0_lo) & (l0_km <= l0_hi) & (lm_km >= lm_lo) & (lm_km <= lm_hi)


def load_tuned_regions(scenario: str) -> list[tuple[tuple[float, float], tuple[float, float], RateTrackingGains]]:
    """The shipped gain regions: ``[((l0_lo, l0_hi), (lm_lo, lm_hi), gains), ...]``. A mission with
    ``l0_lo <= l0 <= l0_hi`` and ``lm_lo <= lm <= lm_hi`` flies the region's gains instead of its
    schedule entry (the last such region, if several)."""
    return law_from_record(tuned_law_record(scenario))[1]


def check_schedule(schedule) -> list[tuple[float, RateTrackingGains]]:
    """ValueError unless ``schedule`` is ``[(0, gains), (l0_min_km, gains), ...]``, strictly increasing."""
    sched = list(schedule)
    if not sched or sched[0][0] != 0.0:
        raise ValueError(f"a gain schedule starts at l0_min_km = 0, got {[e[0] for e in sched]}")
    for (a, _), (b, _) in zip(sched, sched[1:]):
        if not (math.isfinite(b) and b > a):
            raise ValueError(f"gain schedule l0_min_km must increase strictly, got {[e[0] for e in sched]}")
    for _, g in sched:
        if not isinstance(g, RateTrackingGains):
            raise ValueError(f"gain schedule entries must be RateTrackingGains, got {g!r}")
    return sched


class RateTrackingPolicy(TensionLawPolicy):
    """The tuned rate-tracking law (module docstring) as a policy with SB3's ``predict``.

    Args:
        env: a tether env (possibly wrapped or vectorized), an SB3 VecEnv, or its TaskParams.
        gains: the gains, or a schedule ``[(0, gains), (l0_min_km, gains), ...]`` by the mission's
            start length (gain scheduling); None takes the tuned schedule shipped for the env's
            scenario (:func:`load_tuned_schedule`).
        regions: ``[((l0_lo, l0_hi), (lm_lo, lm_hi), gains), ...]``: missions inside a region's box
            fly its gains (:func:`load_tuned_regions`); None takes the shipped regions when
            ``gains`` is None, and none when gains are given.
    """

    def __init__(self, env: Any, gains: RateTrackingGains | list | None = None, regions: list | None = None):
        self.params = find_task_params(env)
        if regions is None:
            regions = load_tuned_regions(self.params.scenario) if gains is None else []
        self.regions = [(*check_region(a, b), g) for a, b, g in regions]
        for *_, g in self.regions:
            if not isinstance(g, RateTrackingGains):
                raise ValueError(f"gain region entries must be RateTrackingGains, got {g!r}")
        if gains is None:
            gains = load_tuned_schedule(self.params.scenario)
        if isinstance(gains, RateTrackingGains):
            gains = [(0.0, gains)]
        if not isinstance(gains, (list, tuple)):
            raise ValueError(f"gains must be a RateTrackingGains or a schedule list, got {gains!r}")
        self.schedule = check_schedule(gains)
        self.gains = self.schedule[0][1]
        #: ``(mission, state shape, plan)`` of the last :meth:`law` call on a read-only mission
        #: (:meth:`_plan`): a rollout's decoded missions stay the same object between resets.
        self._plan_cache: tuple[Any, tuple, tuple] | None = None

    @classmethod
    def from_record(cls, env: Any, record: Any) -> "RateTrackingPolicy":
        """The law with the gains of a law record (:func:`law_from_record`), not the shipped file's."""
        schedule, regions = law_from_record(record)
        return cls(env, schedule, regions)

    def entries(self) -> list[RateTrackingGains]:
        """Every gain set the policy flies: the schedule's, then the regions'."""
        return [g for _, g in self.schedule] + [g for *_, g in self.regions]

    def entry_index(self, l0_km: Any, lm_km: Any) -> np.ndarray:
        """Index in :meth:`entries` of the gains each mission flies: the last schedule entry whose
        ``l0_min_km`` it reaches, unless it lies in a region (the last such region)."""
        l0, lm = np.asarray(l0_km, dtype=float), np.asarray(lm_km, dtype=float)
        idx = np.zeros(np.broadcast(l0, lm).shape, dtype=np.int64)
        for i, (l0_min, _) in enumerate(self.schedule[1:], start=1):
            idx = np.where(l0 >= l0_min, i, idx)
        for j, (box_l0, box_lm, _) in enumerate(self.regions, start=len(self.schedule)):
            idx = np.where(in_region((box_l0, box_lm), l0, lm), j, idx)
        return idx

    def gains_for(self, l0_km: float, lm_km: float) -> RateTrackingGains:
        """The gains a mission from ``l0_km`` to ``lm_km`` flies."""
        return self.entries()[int(self.entry_index(l0_km, lm_km))]

    def _plan(self, mission: Any, shape: tuple) -> tuple:
        """How :meth:`law` runs a batch of states of ``shape`` flying ``mission``: ``(gains, None)``
        when every row flies one gain set (entries of equal gains count as one), else
        ``(None, rows)`` with each row's gains as a :class:`GainRows`.

        Kept for the last mission object while it cannot change: a TaskParams (frozen) or a
        read-only MissionBatch (``mission_params_from_obs`` returns the same one while a rollout's
        missions stay), so that the law does not recompute the entries and masks on every step.
        The cache holds the mission itself, so its identity cannot be reused by another object.
        """
        last = self._plan_cache
        if last is not None and last[0] is mission and last[1] == shape:
            return last[2]
        entries = self.entries()
        # Entries with equal gains (e.g. several regions that fly one set) run as one group: the
        # law is elementwise, so a row's tension does not depend on which rows share its call.
        same = np.array([next(j for j, h in enumerate(entries) if h == g) for g in entries], dtype=np.int64)
        idx = same[self.entry_index(mission.l0_km, mission.lm_km)]
        first = int(idx.flat[0])
        if np.all(idx == first):  # one gain set for every row (a fixed mission, or one entry's missions)
            plan: tuple = (entries[first], None)
        else:  # each row its own set's gains, in one call
            plan = (None, GainRows(entries, np.broadcast_to(idx, shape)))
        if frozen_mission(mission):
            self._plan_cache = (mission, shape, plan)
        return plan

    def law(self, state: np.ndarray, mission: Any) -> np.ndarray:
        shape = state[0].shape
        gains, rows = self._plan(mission, shape)
        if rows is None:
            return rate_tracking_tension_hat(state, mission.lam_m, gains, mission.tension_max_hat)
        return rate_tracking_tension_hat_rows(state, mission.lam_m, rows, mission.tension_max_hat)

    def gains_dict(self) -> dict[str, float]:
        return asdict(self.gains)
