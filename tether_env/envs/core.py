"""The task definition shared by the single and the batched tether envs.

Pure functions over a frozen :class:`TaskParams`: how an action becomes a tension, how a state
becomes an observation, the shaping potential of the reward, the success box and the failure
tests. Each comes as a scalar function (plain floats, for the single env's step path) and a
batched one on ``(6, N)`` states; the formulas live in ``_*`` cores that take the math module
(``math`` or ``numpy``) as an argument, so each is written once.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from typing import Any, Mapping, Sequence

import numpy as np

from tether_env.dynamics import DEFAULT_STEP_RATE
from tether_env.mission import Gains, get_scenario, orbit_rate_rad_s, physical_to_state

OBS_NAMES = (
    "l_over_lref",  # Lambda / Lambda_ref = l / max(l0, lm)
    "length_error",  # Lambda - Lambda_m = (l - lm) / |l0 - lm|
    "dLambda",  # Lambda'
    "sin_theta",
    "cos_theta",
    "asinh_dtheta",  # asinh(Theta')
    "phi_rad",
    "asinh_dphi",  # asinh(phi')
    "time_fraction",  # t / max_time
    "ln_l0_km",  # ln(l0 / 1 km): the episode's mission
    "ln_lm_km",  # ln(lm / 1 km)
)
OBS_DIM = len(OBS_NAMES)

#: The physical-state perturbations that reset can draw, each uniform in [-w, w].
RANDOMIZE_KEYS = (
    "l_km", "ldot_km_per_min", "theta_deg", "thetadot_deg_per_min", "phi_deg", "phidot_deg_per_min",
)

TERMINATION_REASONS = ("", "success", "collapse", "overrun", "phi_limit", "non_finite", "time_limit")
_FAIL_COLLAPSE, _FAIL_OVERRUN, _FAIL_PHI, _FAIL_NONFINITE = 2, 3, 4, 5

#: The reward's libration measure W_r is saturated at this level (the largest value of W's
#: potential part, 3 sin^2 Theta cos^2 phi + 4 sin^2 phi, is 4), so that the deployment's initial
#: phi'^2 ~ 5000 does not swamp the signal.
W_CAP = 4.0

DEFAULT_EPOCH = datetime(2026, 1, 1, 0, 0, 0, tzinfo=timezone.utc)


def _finite(name: str, value: Any) -> float:
    # Only real numbers: float() would also take "5", b"5" and True.
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a real number (int or float), got {value!r} of type {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def _positive(name: str, value: Any) -> float:
    v = _finite(name, value)
    if v <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return v


def _nonneg(name: str, value: Any) -> float:
    v = _finite(name, value)
    if v < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return v


def validate_randomize(ranges: Mapping[str, float] | None) -> dict[str, float]:
    """Half-widths of the uniform reset perturbations; unknown keys and negatives are errors."""
    out = {k: 0.0 for k in RANDOMIZE_KEYS}
    if ranges is None:
        return out
    if not isinstance(ranges, Mapping):
        raise ValueError(f"randomize must be a dict of half-widths with keys {RANDOMIZE_KEYS}, got {ranges!r}")
    for k, v in ranges.items():
        if k not in out:
            raise ValueError(f"unknown randomize key {k!r}; allowed keys are {RANDOMIZE_KEYS}")
        out[k] = _nonneg(f"randomize[{k!r}]", v)
    return out


@dataclass(frozen=True)
class TaskParams:
    """Every number of a tether task, resolved and validated. Built by :func:`make_params`."""

    scenario: str
    l0_km: float
    lm_km: float
    init_physical: tuple[float, float, float, float, float, float]
    gains: Gains
    mass_kg: float
    r0_km: float
    omega_rad_s: float
    control_interval_min: float
    max_time_min: float
    tension_min_N: float
    tension_max_N: float
    length_tol_km: float
    ldot_tol_km_per_min: float
    angle_tol_deg: float
    hold_min: float
    l_min_km: float
    l_max_km: float
    phi_max_deg: float
    time_cost_per_min: float
    success_bonus: float
    failure_penalty: float
    step_rate: float
    randomize: dict[str, float]
    inclination_deg: float
    raan_deg: float
    arg_lat0_deg: float
    epoch: datetime
    #: Log-uniform mission ranges drawn at reset (None: the fixed ``l0_km`` / ``lm_km``).
    l0_range_km: tuple[float, float] | None = None
    lm_range_km: tuple[float, float] | None = None
    #: The mission-dependent values given explicitly (fixed for every mission), of MISSION_KEYS.
    fixed_keys: frozenset = frozenset()
    # Derived, nondimensional.
    length_scale_km: float = field(init=False)
    lam_m: float = field(init=False)
    lam_ref: float = field(init=False)
    dtau: float = field(init=False)
    newton_per_hat: float = field(init=False)
    tension_min_hat: float = field(init=False)
    tension_max_hat: float = field(init=False)
    tol_lam: float = field(init=False)
    tol_dlam: float = field(init=False)
    tol_angle_rad: float = field(init=False)
    hold_steps: int = field(init=False)
    max_steps: int = field(init=False)
    lam_min: float = field(init=False)
    lam_max: float = field(init=False)
    phi_max_rad: float = field(init=False)
    m_tol: float = field(init=False)
    ln_l0_km: float = field(init=False)
    ln_lm_km: float = field(init=False)
    _missions: OrderedDict = field(init=False, repr=False, compare=False)
    _missions_cap: int = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        s = object.__setattr__
        s(self, "_missions", OrderedDict())
        s(self, "_missions_cap", _MISSION_CACHE_SIZE)
        s(self, "ln_l0_km", math.log(self.l0_km))
        s(self, "ln_lm_km", math.log(self.lm_km))
        L = abs(self.l0_km - self.lm_km)
        s(self, "length_scale_km", L)
        s(self, "lam_m", self.lm_km / L)
        s(self, "lam_ref", max(self.l0_km, self.lm_km) / L)
        s(self, "dtau", self.omega_rad_s * 60.0 * self.control_interval_min)
        nph = self.mass_kg * self.omega_rad_s**2 * L * 1000.0
        s(self, "newton_per_hat", nph)
        s(self, "tension_min_hat", self.tension_min_N / nph)
        s(self, "tension_max_hat", self.tension_max_N / nph)
        s(self, "tol_lam", self.length_tol_km / L)
        s(self, "tol_dlam", self.ldot_tol_km_per_min / (L * self.omega_rad_s * 60.0))
        s(self, "tol_angle_rad", math.radians(self.angle_tol_deg))
        s(self, "hold_steps", max(1, math.ceil(self.hold_min / self.control_interval_min - 1e-9)))
        s(self, "max_steps", math.ceil(self.max_time_min / self.control_interval_min - 1e-9))
        s(self, "lam_min", self.l_min_km / L)
        s(self, "lam_max", self.l_max_km / L)
        s(self, "phi_max_rad", math.radians(self.phi_max_deg))
        # The reward's M_r at the corner of the success box.
        a = self.tol_angle_rad
        s(self, "m_tol", _reward_mission(math, self.lam_m + self.tol_lam, self.tol_dlam, a, 0.0, a, 0.0, self))

    @property
    def has_mission_range(self) -> bool:
        """True if reset draws the mission (``l0_range_km`` or ``lm_range_km`` is set)."""
        return self.l0_range_km is not None or self.lm_range_km is not None

    @property
    def deploying(self) -> bool:
        """True if the tether pays out (l0 < lm)."""
        return self.l0_km < self.lm_km

    def initial_state(self, perturbation: Mapping[str, float] | None = None):
        """Nondimensional initial state, with optional physical perturbations added."""
        vals = list(self.init_physical)
        if perturbation:
            for i, k in enumerate(RANDOMIZE_KEYS):
                vals[i] += perturbation.get(k, 0.0)
        return physical_to_state(*vals, self.length_scale_km, self.omega_rad_s)


def make_params(
    scenario: str = "deploy",
    *,
    l0_km: float | None = None,
    lm_km: float | None = None,
    ldot0_km_per_min: float | None = None,
    theta0_deg: float | None = None,
    thetadot0_deg_per_min: float | None = None,
    phi0_deg: float | None = None,
    phidot0_deg_per_min: float | None = None,
    a1: float | None = None,
    a2: float | None = None,
    b1: float | None = None,
    k: float | None = None,
    mass_kg: float = 100.0,
    r0_km: float | None = None,
    control_interval_min: float = 0.1,
    max_time_min: float | None = None,
    tension_min_N: float = 0.0,
    tension_max_N: float | None = None,
    length_tol_km: float | None = None,
    ldot_tol_km_per_min: float | None = None,
    angle_tol_deg: float = 5.0,
    hold_min: float = 5.0,
    l_min_km: float | None = None,
    l_max_km: float | None = None,
    phi_max_deg: float = 80.0,
    time_cost_per_min: float = 0.01,
    success_bonus: float = 5.0,
    failure_penalty: float = 10.0,
    step_rate: float = DEFAULT_STEP_RATE,
    randomize: Mapping[str, float] | None = None,
    inclination_deg: float = 28.5,
    raan_deg: float = 0.0,
    arg_lat0_deg: float = 0.0,
    epoch: datetime | None = None,
    l0_range_km: tuple[float, float] | None = None,
    lm_range_km: tuple[float, float] | None = None,
    **unknown: Any,
) -> TaskParams:
    """Resolve keyword arguments against the paper scenario and validate them (ValueError).

    The mission-dependent values (MISSION_KEYS) left None follow the mission by the rule of
    :func:`mission_defaults`; given ones are fixed for every mission. With ``l0_range_km`` or
    ``lm_range_km`` the result is the family of missions whose every corner mission is checked
    (:func:`params_for_mission`); its own ``l0_km`` / ``lm_km`` are the nominal mission.
    """
    if unknown:
        import inspect

        allowed = [k for k in inspect.signature(make_params).parameters if k not in ("scenario", "unknown")]
        raise ValueError(f"unknown keyword argument(s) {sorted(unknown)}; allowed keys are {allowed}")
    from tether_env.orbit import R_EARTH_KM, A_MAX_KM

    sc = get_scenario(scenario)
    given = {"length_tol_km": length_tol_km, "ldot_tol_km_per_min": ldot_tol_km_per_min, "l_min_km": l_min_km,
             "l_max_km": l_max_km, "tension_max_N": tension_max_N}
    fixed_keys = frozenset(k for k, v in given.items() if v is not None)

    def pick(v, default):
        return default if v is None else v

    l0 = _positive("l0_km", pick(l0_km, sc.l0_km))
    lm = _positive("lm_km", pick(lm_km, sc.lm_km))
    if l0 == lm:
        raise ValueError(f"l0_km and lm_km must differ (Lambda = l/|l0 - lm|), both are {l0}")
    init = (
        l0,
        _finite("ldot0_km_per_min", pick(ldot0_km_per_min, sc.ldot0_km_per_min)),
        _finite("theta0_deg", pick(theta0_deg, sc.theta0_deg)),
        _finite("thetadot0_deg_per_min", pick(thetadot0_deg_per_min, sc.thetadot0_deg_per_min)),
        _finite("phi0_deg", pick(phi0_deg, sc.phi0_deg)),
        _finite("phidot0_deg_per_min", pick(phidot0_deg_per_min, sc.phidot0_deg_per_min)),
    )
    if abs(init[4]) >= 90.0:
        raise ValueError(f"phi0_deg must be in (-90, 90) deg, got {init[4]}")
    gains = Gains(
        a1=_positive("a1", pick(a1, sc.gains.a1)),
        a2=_positive("a2", pick(a2, sc.gains.a2)),
        b1=_positive("b1", pick(b1, sc.gains.b1)),
        k=_positive("k", pick(k, sc.gains.k)),
    )
    mass = _positive("mass_kg", mass_kg)
    r0 = _positive("r0_km", pick(r0_km, sc.r0_km))
    if not R_EARTH_KM < r0 <= A_MAX_KM:  # the host's orbit, for Omega and the ground track
        raise ValueError(f"r0_km must be in ({R_EARTH_KM}, {A_MAX_KM:g}] km (above the Earth, inside its Hill sphere), got {r0}")
    omega = orbit_rate_rad_s(r0)
    dt = _positive("control_interval_min", control_interval_min)
    t_max = _positive("max_time_min", pick(max_time_min, 200.0 if sc.name == "deploy" else 300.0))
    if dt > t_max:
        raise ValueError(f"control_interval_min ({dt}) must not exceed max_time_min ({t_max})")
    t_lo = _nonneg("tension_min_N", tension_min_N)
    rule = mission_defaults(l0, lm, mass, omega, (init[1], init[3], init[4], init[5]))
    t_hi = _positive("tension_max_N", pick(tension_max_N, rule["tension_max_N"]))
    if t_hi <= t_lo:
        raise ValueError(f"tension_max_N ({t_hi}) must exceed tension_min_N ({t_lo})")
    l_min = _positive("l_min_km", pick(l_min_km, rule["l_min_km"]))
    l_max = _positive("l_max_km", pick(l_max_km, rule["l_max_km"]))
    if not (l_min < min(l0, lm) and l_max > max(l0, lm)):
        raise ValueError(
            f"need l_min_km < min(l0_km, lm_km) and l_max_km > max(l0_km, lm_km); got l_min_km={l_min}, "
            f"l_max_km={l_max}, l0_km={l0}, lm_km={lm}"
        )
    if l_max >= r0 - 0.015 * R_EARTH_KM:  # the subsatellite's ground point needs it > ~96 km from the centre
        raise ValueError(f"l_max_km must be < r0_km - {0.015 * R_EARTH_KM:.2f} km = {r0 - 0.015 * R_EARTH_KM:.2f} km, got {l_max}")
    phi_max = _positive("phi_max_deg", phi_max_deg)
    if phi_max >= 90.0:
        raise ValueError(f"phi_max_deg must be < 90 deg (the equations are singular at 90), got {phi_max}")
    step_rate_v = _positive("step_rate", step_rate)
    if not 1e-6 <= step_rate_v <= 0.5:  # smaller ones hit the MAX_SUBSTEPS cap at any interval over ~2 s
        raise ValueError(f"step_rate must be in [1e-06, 0.5] (RK4 accuracy, substep cap), got {step_rate_v}")
    incl = _finite("inclination_deg", inclination_deg)
    if not 0.0 <= incl <= 180.0:
        raise ValueError(f"inclination_deg must be in [0, 180] deg, got {incl}")
    if epoch is None:
        epoch = DEFAULT_EPOCH
    if not isinstance(epoch, datetime):
        raise ValueError(f"epoch must be a datetime (UTC), got {epoch!r}")
    p = TaskParams(
        scenario=sc.name, l0_km=l0, lm_km=lm, init_physical=init, gains=gains, mass_kg=mass, r0_km=r0,
        omega_rad_s=omega, control_interval_min=dt, max_time_min=t_max,
        tension_min_N=t_lo, tension_max_N=t_hi,
        length_tol_km=_positive("length_tol_km", pick(length_tol_km, rule["length_tol_km"])),
        ldot_tol_km_per_min=_positive("ldot_tol_km_per_min", pick(ldot_tol_km_per_min, rule["ldot_tol_km_per_min"])),
        angle_tol_deg=_positive("angle_tol_deg", angle_tol_deg),
        hold_min=_nonneg("hold_min", hold_min),
        l_min_km=l_min, l_max_km=l_max, phi_max_deg=phi_max,
        time_cost_per_min=_nonneg("time_cost_per_min", time_cost_per_min),
        success_bonus=_nonneg("success_bonus", success_bonus),
        failure_penalty=_nonneg("failure_penalty", failure_penalty),
        step_rate=step_rate_v,
        randomize=validate_randomize(randomize),
        inclination_deg=incl,
        raan_deg=_finite("raan_deg", raan_deg),
        arg_lat0_deg=_finite("arg_lat0_deg", arg_lat0_deg),
        epoch=epoch,
        l0_range_km=_length_range("l0_range_km", l0_range_km),
        lm_range_km=_length_range("lm_range_km", lm_range_km),
        fixed_keys=fixed_keys,
    )
    _check_family(p)
    return p


# ---------------------------------------------------------------------------
# Missions: a family of (l0_km, lm_km) and the values that follow them.
# ---------------------------------------------------------------------------
#: The mission ranges the project supports and ships policies for (km), per scenario: the
#: learned-policy benchmark's distribution (``l0_range_km`` / ``lm_range_km``).
MISSION_RANGES_KM: dict[str, dict[str, tuple[float, float]]] = {
    "deploy": {"l0_km": (0.5, 5.0), "lm_km": (20.0, 150.0)},
    "retrieve": {"l0_km": (20.0, 150.0), "lm_km": (0.5, 5.0)},
}

#: TaskParams fields that follow the mission (:func:`mission_defaults`) unless given explicitly.
MISSION_KEYS = ("length_tol_km", "ldot_tol_km_per_min", "l_min_km", "l_max_km", "tension_max_N")

#: The success box at the paper's mission lengths, (lm_km, length_tol_km, ldot_tol_km_per_min),
#: deploying (True) and retrieving (False); both tolerances scale with lm from there.
_BOX_AT_PAPER = {True: (100.0, 2.0, 0.1), False: (1.0, 0.5, 0.1)}

#: Mission lengths the observation's ln(l / 1 km) entries can carry, km.
MISSION_LENGTH_LIMITS_KM = (1e-3, 1e5)

#: Bounds of the observation Box (OBS_NAMES order): loose but finite.
OBS_HIGH = np.array(
    [100.0, 100.0, 1e3, 1.0, 1.0, 50.0, 10.0, 50.0, 1.0,
     math.log(MISSION_LENGTH_LIMITS_KM[1]), math.log(MISSION_LENGTH_LIMITS_KM[1])], dtype=np.float32)
OBS_LOW = -OBS_HIGH
OBS_LOW[0] = OBS_LOW[8] = 0.0
OBS_LOW[9] = OBS_LOW[10] = math.log(MISSION_LENGTH_LIMITS_KM[0])

#: TaskParams fields that differ between the missions of one family (arrays in a MissionBatch).
MISSION_FIELDS = (
    "l0_km", "lm_km", "ln_l0_km", "ln_lm_km", *MISSION_KEYS, "length_scale_km", "lam_m", "lam_ref",
    "newton_per_hat", "tension_min_hat", "tension_max_hat", "tol_lam", "tol_dlam", "lam_min", "lam_max", "m_tol",
)

#: Missions kept per family by :func:`params_for_mission` (about 2.5 kB each), at least. A batch
#: decodes every row's mission on every step, and an LRU smaller than the batch's missions would
#: miss on every row, so a batch raises its family's cache to its own count of missions.
_MISSION_CACHE_SIZE = 1024


def mission_defaults(l0_km: float, lm_km: float, mass_kg: float, omega_rad_s: float,
                     init_rates: Sequence[float] = (0.0, 0.0, 0.0, 0.0)) -> dict[str, float]:
    """The rule by which the success box, the failure limits and the tension range follow a mission.

    Deploying (l0 < lm): ``length_tol_km = 2 lm / 100``, ``ldot_tol_km_per_min = 0.1 lm / 100``;
    retrieving: ``length_tol_km = 0.5 lm / 1``, ``ldot_tol_km_per_min = 0.1 lm / 1`` (the paper's
    box, 2 km and 0.1 km/min at lm = 100 km, 0.5 km and 0.1 km/min at lm = 1 km, scaled with lm).
    ``l_min_km = 0.1 min(l0, lm)``, ``l_max_km = 1.5 max(l0, lm)``, and ``tension_max_N`` = the
    larger of 5 x the radial-equilibrium tension ``3 m Omega^2 max(l0, lm)`` (km -> m) and the
    stopping tension ``m v0^2 / |lm - l0|``, which takes the initial speed relative to the main body
    ``v0`` to rest within the mission's length change, so the initial payout can always be stopped
    before the overrun limit. At the paper's deployment v0 = 273 m/s and the stopping tension is
    75 N, below 5 x 41.6 N = 208 N, so the paper's ceiling is unchanged; deploying 5 -> 20 km with
    the paper's rates it is 1.6 kN. Lengths in km, rates in km/min.

    ``init_rates``: ``(ldot0_km_per_min, thetadot0_deg_per_min, phi0_deg, phidot0_deg_per_min)``.
    """
    ldot, thdot, phi, phidot = init_rates
    to_km_s = math.radians(1.0) / 60.0 * l0_km  # deg/min at l0 -> km/s
    v0_m_s = 1000.0 * math.hypot(ldot / 60.0, thdot * to_km_s * math.cos(math.radians(phi)), phidot * to_km_s)
    lm_ref, tol_l, tol_v = _BOX_AT_PAPER[l0_km < lm_km]
    scale = lm_km / lm_ref
    return {
        "length_tol_km": tol_l * scale,
        "ldot_tol_km_per_min": tol_v * scale,
        "l_min_km": 0.1 * min(l0_km, lm_km),
        "l_max_km": 1.5 * max(l0_km, lm_km),
        "tension_max_N": max(5.0 * 3.0 * mass_kg * omega_rad_s**2 * max(l0_km, lm_km) * 1000.0,
                             mass_kg * v0_m_s**2 / (abs(lm_km - l0_km) * 1000.0)),
    }


def _length_range(name: str, value: Any) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (lo, hi) of lengths in km, or None; got {value!r}") from None
    lo, hi = _positive(f"{name}[0]", lo), _positive(f"{name}[1]", hi)
    if lo > hi:
        raise ValueError(f"{name} must have lo <= hi, got {value!r}")
    return (lo, hi)


def _mission_where(l0_km: float, lm_km: float) -> str:
    return f"(mission l0_km={l0_km:g}, lm_km={lm_km:g})"


def params_for_mission(p: TaskParams, l0_km: float, lm_km: float) -> TaskParams:
    """The TaskParams of mission ``(l0_km, lm_km)`` of the family ``p``, cached (LRU, 1024 missions, or
    the most missions one decoded batch held).

    The MISSION_KEYS follow the mission by :func:`mission_defaults` unless ``p`` fixes them
    (``p.fixed_keys``); everything else is ``p``'s. The initial rates are ``p``'s. The result has no
    mission range. ``p``'s own mission gives ``p`` itself. ValueError if the mission is invalid: lengths
    outside MISSION_LENGTH_LIMITS_KM or equal, limits not around both lengths, tension range empty, or
    limits that would let a non-failing state leave the observation bounds.
    """
    l0, lm = float(l0_km), float(lm_km)
    if l0 == p.l0_km and lm == p.lm_km and not p.has_mission_range:
        return p
    cache = p._missions
    key = (l0, lm)
    mp = cache.get(key)
    if mp is not None:
        cache.move_to_end(key)
        return mp
    mp = _build_mission(p, l0, lm)
    cache[key] = mp
    if len(cache) > p._missions_cap:
        cache.popitem(last=False)
    return mp


def _build_mission(p: TaskParams, l0: float, lm: float) -> TaskParams:
    lo_lim, hi_lim = MISSION_LENGTH_LIMITS_KM
    for name, v in (("l0_km", l0), ("lm_km", lm)):
        if not (math.isfinite(v) and lo_lim <= v <= hi_lim):
            raise ValueError(f"{name} must be in [{lo_lim:g}, {hi_lim:g}] km (the observation carries ln l), got {v!r}")
    if l0 == lm:
        raise ValueError(f"l0_km and lm_km must differ (Lambda = l/|l0 - lm|), both are {l0}")
    ip = p.init_physical
    rule = mission_defaults(l0, lm, p.mass_kg, p.omega_rad_s, (ip[1], ip[3], ip[4], ip[5]))
    vals = {k: (getattr(p, k) if k in p.fixed_keys else rule[k]) for k in MISSION_KEYS}
    mp = replace(p, l0_km=l0, lm_km=lm, init_physical=(l0, *p.init_physical[1:]), l0_range_km=None,
                 lm_range_km=None, **vals)
    _check_mission(mp)
    return mp


def _check_mission(mp: TaskParams) -> None:
    """The mission's own checks (no start widths): limits, tension range, observation bounds."""
    where = _mission_where(mp.l0_km, mp.lm_km)
    lo, hi = min(mp.l0_km, mp.lm_km), max(mp.l0_km, mp.lm_km)
    if not (mp.l_min_km < lo and mp.l_max_km > hi):
        raise ValueError(f"need l_min_km < min(l0_km, lm_km) and l_max_km > max(l0_km, lm_km); got "
                         f"l_min_km={mp.l_min_km:g}, l_max_km={mp.l_max_km:g} {where}")
    if mp.tension_max_N <= mp.tension_min_N:
        raise ValueError(f"tension_max_N ({mp.tension_max_N:g}) must exceed tension_min_N ({mp.tension_min_N:g}) {where}")
    # Every non-failing state has l_min < l < l_max: keep obs[0] and obs[1] inside their bounds.
    if mp.l_max_km / hi > OBS_HIGH[0]:
        raise ValueError(f"l_max_km = {mp.l_max_km:g} is more than {OBS_HIGH[0]:g} x max(l0_km, lm_km) {where}: "
                         f"the observation l / max(l0, lm) is bounded by {OBS_HIGH[0]:g}")
    L = mp.length_scale_km
    for lim_name, lim in (("l_min_km", mp.l_min_km), ("l_max_km", mp.l_max_km)):
        e = (lim - mp.lm_km) / L
        if abs(e) > OBS_HIGH[1]:
            raise ValueError(
                f"{lim_name} = {lim:g} gives (l - lm)/|l0 - lm| = {e:.4g} {where}, beyond the observation bound "
                f"{OBS_HIGH[1]:g}: |l0 - lm| = {L:g} km is too small against the limits; move l0_km and lm_km apart"
            )


def check_start(mp: TaskParams, widths: Mapping[str, float], name: str = "randomize") -> None:
    """ValueError if a start drawn with these half-widths could fail at once or leave the observation
    bounds: ``l0 -/+ w_l`` at or beyond ``l_min_km`` / ``l_max_km``, ``|phi0| + w_phi >= phi_max_deg``,
    or an initial rate whose observation entry exceeds its bound (``|Lambda'| <= 1e3``,
    ``asinh|Theta'|``, ``asinh|phi'| <= 50``). ``name`` labels the widths in the message."""
    where = _mission_where(mp.l0_km, mp.lm_km)
    l0, ldot0, _, thd0, ph0, phd0 = mp.init_physical
    w = {k: widths.get(k, 0.0) for k in RANDOMIZE_KEYS}
    if l0 - w["l_km"] <= mp.l_min_km:
        raise ValueError(f"{name}['l_km'] = {w['l_km']:g} can start the tether at l = {l0 - w['l_km']:g} km, at or "
                         f"below l_min_km = {mp.l_min_km:g} km {where}; it must be < {l0 - mp.l_min_km:g} km")
    if l0 + w["l_km"] >= mp.l_max_km:
        raise ValueError(f"{name}['l_km'] = {w['l_km']:g} can start the tether at l = {l0 + w['l_km']:g} km, at or "
                         f"beyond l_max_km = {mp.l_max_km:g} km {where}; it must be < {mp.l_max_km - l0:g} km")
    if abs(ph0) + w["phi_deg"] >= mp.phi_max_deg:
        raise ValueError(f"{name}['phi_deg'] = {w['phi_deg']:g} can start at |phi| = {abs(ph0) + w['phi_deg']:g} deg, "
                         f"at or beyond phi_max_deg = {mp.phi_max_deg:g} {where}; it must be < "
                         f"{mp.phi_max_deg - abs(ph0):g} deg")
    w_min = mp.omega_rad_s * 60.0  # rad/min
    d2r = math.pi / 180.0
    dlam = (abs(ldot0) + w["ldot_km_per_min"]) / (mp.length_scale_km * w_min)
    if not dlam <= OBS_HIGH[2]:
        raise ValueError(
            f"ldot0_km_per_min = {ldot0:g} with {name}['ldot_km_per_min'] = {w['ldot_km_per_min']:g} gives "
            f"|Lambda'| = |l_dot| / (|l0 - lm| Omega) up to {dlam:.4g} at reset {where}, Omega = {w_min:.4g} rad/min "
            f"(r0_km = {mp.r0_km:g}), beyond the observation bound {OBS_HIGH[2]:g}"
        )
    from tether_env.dynamics import RATE_MAX

    for key, rate0, j in (("thetadot_deg_per_min", thd0, 5), ("phidot_deg_per_min", phd0, 7)):
        rate = (abs(rate0) + w[key]) * d2r / w_min
        if not rate < RATE_MAX:  # the integrator ends any state past it as non_finite
            raise ValueError(
                f"{key.replace('_deg_per_min', '0_deg_per_min')} = {rate0:g} with {name}[{key!r}] = {w[key]:g} gives a "
                f"rate of {rate:.4g} per radian of orbit at reset {where}, beyond the integrator's limit {RATE_MAX:g}"
            )
        v = math.asinh(rate)
        if not v <= OBS_HIGH[j]:
            raise ValueError(
                f"{key.replace('_deg_per_min', '0_deg_per_min')} = {rate0:g} with {name}[{key!r}] = {w[key]:g} gives asinh(rate / Omega) = "
                f"{v:.4g} at reset {where}, Omega = {w_min:.4g} rad/min (r0_km = {mp.r0_km:g}), beyond the "
                f"observation bound {OBS_HIGH[j]:g}"
            )


def _mission_corners(p: TaskParams) -> list[tuple[float, float]]:
    l0s = p.l0_range_km if p.l0_range_km is not None else (p.l0_km,)
    lms = p.lm_range_km if p.lm_range_km is not None else (p.lm_km,)
    return [(a, b) for a in dict.fromkeys(l0s) for b in dict.fromkeys(lms)]


def _check_family(p: TaskParams) -> None:
    """Check every mission the family can draw. The checks are monotone in l0 and in lm over a range
    that keeps the direction (linear or linear-fractional), so the corner missions decide."""
    if p.has_mission_range:
        l0r = p.l0_range_km or (p.l0_km, p.l0_km)
        lmr = p.lm_range_km or (p.lm_km, p.lm_km)
        if not (l0r[1] < lmr[0] or l0r[0] > lmr[1]):
            raise ValueError(f"the l0 range {l0r} and the lm range {lmr} (km) must not overlap: every mission must "
                             "have l0_km != lm_km and one direction (deploying or retrieving)")
        missions = [params_for_mission(p, a, b) for a, b in _mission_corners(p)]
    else:
        _check_mission(p)
        missions = [p]
    for mp in missions:
        check_start(mp, p.randomize)


def draw_mission(rng: np.random.Generator, p: TaskParams) -> tuple[float, float]:
    """``(l0_km, lm_km)`` of one episode. Without a range, the fixed lengths and no draw. With one,
    exactly two draws ``u = rng.random(2)`` (even if only one length has a range), then
    ``l0 = lo exp(u[0] ln(hi/lo))`` over ``l0_range_km`` and likewise ``lm`` with ``u[1]``."""
    if not p.has_mission_range:
        return p.l0_km, p.lm_km
    u = rng.random(2)
    out = []
    for rng_km, fixed, ui in ((p.l0_range_km, p.l0_km, u[0]), (p.lm_range_km, p.lm_km, u[1])):
        if rng_km is None:
            out.append(fixed)
        else:
            lo, hi = rng_km
            out.append(min(max(lo * math.exp(float(ui) * math.log(hi / lo)), lo), hi))
    return out[0], out[1]


def resolve_mission(rng: np.random.Generator, p: TaskParams, mission: Mapping[str, float] | None = None) -> TaskParams:
    """The TaskParams of the next episode: :func:`draw_mission`, then ``mission`` (a reset option
    ``{"l0_km": x, "lm_km": y}``, either key optional) overrides the drawn lengths."""
    l0, lm = draw_mission(rng, p)
    if mission is not None:
        if not isinstance(mission, Mapping) or not set(mission) <= {"l0_km", "lm_km"}:
            raise ValueError(f"options['mission'] must be a dict with keys 'l0_km' and/or 'lm_km', got {mission!r}")
        l0 = _positive("options['mission']['l0_km']", mission.get("l0_km", l0))
        lm = _positive("options['mission']['lm_km']", mission.get("lm_km", lm))
    return params_for_mission(p, l0, lm)


class MissionBatch:
    """The TaskParams of N missions of one family, duck-typed for the ``_batch`` functions: each of
    MISSION_FIELDS is an ``(N,)`` float64 array (or ``(...)`` for observation rows), every other
    attribute is the family's (``gains``, ``dtau``, ``phi_max_rad``, ...)."""

    def __init__(self, family: TaskParams, missions: list[TaskParams]):
        self.family = family
        for k in MISSION_FIELDS:
            setattr(self, k, np.array([getattr(m, k) for m in missions], dtype=np.float64))

    def __getattr__(self, name: str):
        if name == "family":  # not yet set (copy/unpickle)
            raise AttributeError(name)
        return getattr(self.family, name)

    @property
    def deploying(self) -> np.ndarray:
        return self.l0_km < self.lm_km

    def set(self, i: int, mp: TaskParams) -> None:
        """Make row ``i`` mission ``mp``."""
        for k in MISSION_FIELDS:
            getattr(self, k)[i] = getattr(mp, k)

    def take(self, idx) -> "MissionBatch":
        """The rows ``idx``."""
        new = object.__new__(MissionBatch)
        new.family = self.family
        for k in MISSION_FIELDS:
            setattr(new, k, getattr(self, k)[idx])
        return new

    def reshape(self, shape) -> "MissionBatch":
        new = object.__new__(MissionBatch)
        new.family = self.family
        for k in MISSION_FIELDS:
            setattr(new, k, getattr(self, k).reshape(shape))
        return new


def mission_params_from_obs(obs, p: TaskParams) -> "TaskParams | MissionBatch":
    """The mission parameters of each observation row, from its ``ln_l0_km`` / ``ln_lm_km`` entries.

    ``obs``: ``(OBS_DIM,)`` or ``(..., OBS_DIM)``; ``p``: the family (:func:`find_task_params` of
    the env). Rows whose entries are the float32 of the family's own mission get ``p``'s exact
    lengths (so the paper's case is decoded exactly); other rows get ``exp`` of the float32 entries
    (relative error ~3e-7) through :func:`params_for_mission`. Returns ``p`` (or the row's
    TaskParams) when all rows share one mission, else a :class:`MissionBatch` with arrays of shape
    ``obs.shape[:-1]``. ValueError if an entry is not a valid mission.
    """
    o = np.asarray(obs)
    if o.shape[-1] != OBS_DIM:
        raise ValueError(f"observation must have last dimension {OBS_DIM}, got shape {o.shape}")
    ln = o[..., OBS_DIM - 2:].astype(np.float32).reshape(-1, 2)
    if not np.isfinite(ln).all():
        raise ValueError("observation's mission entries ln_l0_km, ln_lm_km must be finite")
    if (ln == ln[0]).all():  # one mission (the common case): no unique()
        return _decode_mission(p, ln[0])
    uniq, inv = np.unique(ln, axis=0, return_inverse=True)
    if len(uniq) > p._missions_cap:  # the whole batch must fit, or the LRU misses on every row
        object.__setattr__(p, "_missions_cap", len(uniq))
    missions = [_decode_mission(p, row) for row in uniq]
    return MissionBatch(p, [missions[i] for i in inv.reshape(-1)]).reshape(o.shape[:-1])


def _decode_mission(p: TaskParams, row: np.ndarray) -> TaskParams:
    if row[0] == np.float32(p.ln_l0_km) and row[1] == np.float32(p.ln_lm_km):
        # A family with a range has its nominal mission as one of its missions.
        return params_for_mission(p, p.l0_km, p.lm_km) if p.has_mission_range else p
    return params_for_mission(p, math.exp(float(row[0])), math.exp(float(row[1])))


def observation_space():
    """The float32 Box of the observation (OBS_NAMES, bounds OBS_LOW / OBS_HIGH). The construction
    checks (:func:`check_start`, :func:`params_for_mission`) keep every non-failing state inside."""
    from gymnasium import spaces

    return spaces.Box(OBS_LOW.copy(), OBS_HIGH.copy(), dtype=np.float32)


def sample_perturbation(rng: np.random.Generator, ranges: Mapping[str, float]) -> dict[str, float]:
    """Draw one uniform perturbation per key, in RANDOMIZE_KEYS order (so draws are reproducible)."""
    u = rng.uniform(-1.0, 1.0, size=len(RANDOMIZE_KEYS))
    return {k: float(u[i]) * ranges[k] for i, k in enumerate(RANDOMIZE_KEYS)}


# ---------------------------------------------------------------------------
# Cores (xp is math or numpy).
# ---------------------------------------------------------------------------
def _reward_mission(xp, lam, dlam, th, dth, ph, dphi, p: TaskParams):
    # M_r = 1/2 [a1 L'^2 + a2 (L - Lm)^2 + b1 W_cap tanh(W_r / W_cap)], where W_r is Eq. (3)'s W with
    # 3 sin^2 Theta replaced by 6 (1 - cos Theta): equal to second order at Theta = 0, but largest
    # (not zero) for a flipped tether at Theta = 180 deg, which is not the mission state.
    c2 = xp.cos(ph) ** 2
    s_ph = xp.sin(ph)
    w_r = dth * dth * c2 + dphi * dphi + 6.0 * (1.0 - xp.cos(th)) * c2 + 4.0 * s_ph * s_ph
    g = p.gains
    e = lam - p.lam_m
    return 0.5 * (g.a1 * dlam * dlam + g.a2 * e * e + g.b1 * W_CAP * xp.tanh(w_r / W_CAP))


def _potential(xp, lam, dlam, th, dth, ph, dphi, p: TaskParams):
    # Phi = -ln(1 + M_r / M_tol).
    return -xp.log1p(_reward_mission(xp, lam, dlam, th, dth, ph, dphi, p) / p.m_tol)


def potential(state, p: TaskParams) -> float:
    """The reward's shaping potential Phi(s) for one state (see the env docstring)."""
    return _potential(math, *state, p)


def potential_batch(state: np.ndarray, p: TaskParams) -> np.ndarray:
    return _potential(np, *state, p)


def in_box(state, p: TaskParams) -> bool:
    """Is the state inside the success box (length, length rate and both angles, Theta wrapped)?"""
    lam, dlam, th, dth, ph, dphi = state
    th_w = math.remainder(th, 2.0 * math.pi)
    return (
        abs(lam - p.lam_m) <= p.tol_lam
        and abs(dlam) <= p.tol_dlam
        and abs(th_w) <= p.tol_angle_rad
        and abs(ph) <= p.tol_angle_rad
    )


def in_box_batch(state: np.ndarray, p: TaskParams) -> np.ndarray:
    lam, dlam, th, dth, ph, dphi = state
    th_w = np.remainder(th + np.pi, 2.0 * np.pi) - np.pi
    return (
        (np.abs(lam - p.lam_m) <= p.tol_lam)
        & (np.abs(dlam) <= p.tol_dlam)
        & (np.abs(th_w) <= p.tol_angle_rad)
        & (np.abs(ph) <= p.tol_angle_rad)
    )


def failure_code(state, p: TaskParams) -> int:
    """0 if the state is fine, else the index in TERMINATION_REASONS of why the episode fails."""
    lam, dlam, th, dth, ph, dphi = state
    if not (math.isfinite(lam) and math.isfinite(dlam) and math.isfinite(th)
            and math.isfinite(dth) and math.isfinite(ph) and math.isfinite(dphi)):
        return _FAIL_NONFINITE
    if lam <= p.lam_min:
        return _FAIL_COLLAPSE
    if lam >= p.lam_max:
        return _FAIL_OVERRUN
    if abs(ph) >= p.phi_max_rad:
        return _FAIL_PHI
    return 0


def failure_code_batch(state: np.ndarray, p: TaskParams) -> np.ndarray:
    lam, _, _, _, ph, _ = state
    code = np.zeros(state.shape[1], dtype=np.int64)
    with np.errstate(invalid="ignore"):
        code[np.abs(ph) >= p.phi_max_rad] = _FAIL_PHI
        code[lam >= p.lam_max] = _FAIL_OVERRUN
        code[lam <= p.lam_min] = _FAIL_COLLAPSE
    code[~np.isfinite(state).all(axis=0)] = _FAIL_NONFINITE
    return code


def _observe(xp, lam, dlam, th, dth, ph, dphi, t_frac, p: TaskParams):
    return (
        lam / p.lam_ref,
        lam - p.lam_m,
        dlam,
        xp.sin(th),
        xp.cos(th),
        xp.asinh(dth),
        ph,
        xp.asinh(dphi),
        t_frac,
        p.ln_l0_km,
        p.ln_lm_km,
    )


def observe(state, t_frac: float, p: TaskParams) -> np.ndarray:
    """float32 observation of one state; layout in OBS_NAMES."""
    return np.array(_observe(math, *state, t_frac, p), dtype=np.float32)


def observe_batch(state: np.ndarray, t_frac: np.ndarray, p: "TaskParams | MissionBatch") -> np.ndarray:
    """``(N, OBS_DIM)`` float32 observations of a ``(6, N)`` batch (``p`` one mission or N)."""
    out = np.empty((state.shape[1], OBS_DIM), dtype=np.float32)
    for j, col in enumerate(_observe(np, *state, t_frac, p)):
        out[:, j] = col  # float64 -> float32 as astype rounds
    return out


def state_from_obs(obs, p: TaskParams) -> np.ndarray:
    """Invert the observation: ``(..., OBS_DIM)`` -> ``(6, ...)`` nondimensional state, each row with
    its own mission (:func:`mission_params_from_obs` of the family ``p``).

    Theta comes back wrapped to (-pi, pi]; the equations depend on it only through sin and cos.
    ``obs[0] = 0`` (the clipped observation of a collapse) gives Lambda = 0.
    """
    return state_and_mission_from_obs(obs, p)[0]


def state_and_mission_from_obs(obs, p: TaskParams) -> "tuple[np.ndarray, TaskParams | MissionBatch]":
    """:func:`state_from_obs` and :func:`mission_params_from_obs` in one pass."""
    o = np.asarray(obs, dtype=np.float64)
    if o.shape[-1] != OBS_DIM:
        raise ValueError(f"observation must have last dimension {OBS_DIM}, got shape {o.shape}")
    if not np.isfinite(o).all():
        raise ValueError("observation must be finite")
    mp = mission_params_from_obs(obs, p)
    o = np.moveaxis(o, -1, 0)
    if (o[0] < 0).any():
        raise ValueError(f"observation[0] = l / max(l0, lm) must be >= 0 (a tether length), got {o[0].min()}")
    return np.stack([o[0] * mp.lam_ref, o[2], np.arctan2(o[3], o[4]), np.sinh(o[5]), o[6], np.sinh(o[7])]), mp


def action_to_tension_hat(a: float, p: TaskParams) -> float:
    """Affine map of a clipped action in [-1, 1] to T_hat in [tension_min, tension_max]."""
    return p.tension_min_hat + 0.5 * (a + 1.0) * (p.tension_max_hat - p.tension_min_hat)


def tension_hat_to_action(t_hat, p: TaskParams):
    """Inverse of :func:`action_to_tension_hat`, clipped to [-1, 1]."""
    a = 2.0 * (np.asarray(t_hat, dtype=np.float64) - p.tension_min_hat) / (p.tension_max_hat - p.tension_min_hat) - 1.0
    return np.clip(a, -1.0, 1.0)
