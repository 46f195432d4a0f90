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
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from tether_env.dynamics import DEFAULT_STEP_RATE

try:  # numpy's own clip ufunc, which np.clip calls on an array; called directly it skips the
    clip_array = np._core.umath.clip  # wrapper's per-call cost (a rollout clips ten times a step)
except AttributeError:  # numpy < 2
    clip_array = np.core.umath.clip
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
    #: The last mixed-mission decode of :func:`mission_params_from_obs`: (float32 ln entries' bytes, shape, batch).
    _decoded: tuple | None = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        s = object.__setattr__
        s(self, "_missions", OrderedDict())
        s(self, "_decoded", None)
        # The family's own values first: the mission's derived values read tol_angle_rad.
        s(self, "dtau", self.omega_rad_s * 60.0 * self.control_interval_min)
        s(self, "tol_angle_rad", math.radians(self.angle_tol_deg))
        s(self, "hold_steps", max(1, math.ceil(self.hold_min / self.control_interval_min - 1e-9)))
        s(self, "max_steps", math.ceil(self.max_time_min / self.control_interval_min - 1e-9))
        s(self, "phi_max_rad", math.radians(self.phi_max_deg))
        keys = {k: getattr(self, k) for k in MISSION_KEYS}
        for k, v in _mission_derived(_SCALAR_OPS, self.l0_km, self.lm_km, keys, self).items():
            s(self, k, v)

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


#: The most control intervals an episode may have (``max_time_min / control_interval_min``).
MAX_EPISODE_STEPS = 10**9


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
    from tether_env.orbit import A_MAX_KM, R_EARTH_KM

    sc = get_scenario(scenario)
    given = {"length_tol_km": length_tol_km, "ldot_tol_km_per_min": ldot_tol_km_per_min, "l_min_km": l_min_km,
             "l_max_km": l_max_km, "tension_max_N": tension_max_N}
    fixed_keys = frozenset(k for k, v in given.items() if v is not None)

    def pick(v, default):
        return default if v is None else v

    l0 = _positive("l0_km", pick(l0_km, sc.l0_km))
    lm = _positive("lm_km", pick(lm_km, sc.lm_km))
    lo_lim, hi_lim = MISSION_LENGTH_LIMITS_KM
    for name, v in (("l0_km", l0), ("lm_km", lm)):
        if not lo_lim <= v <= hi_lim:  # obs[9], obs[10] = ln(l0 / 1 km), ln(lm / 1 km) within the observation's bounds
            raise ValueError(f"{name} must be in [{lo_lim:g}, {hi_lim:g}] km (the observation carries ln {name[:2]}), got {v!r}")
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
    if t_max / dt > MAX_EPISODE_STEPS:  # the step count is an integer: 1e308 steps overflow it
        raise ValueError(f"max_time_min / control_interval_min = {t_max / dt:.3g} control intervals; at most "
                         f"{MAX_EPISODE_STEPS:.0e} are allowed (max_time_min {t_max}, control_interval_min {dt})")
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

#: Missions kept per family by :func:`params_for_mission` (about 2.5 kB each): the envs' resets and
#: one-mission decodes. A decode of mixed missions builds no TaskParams (:meth:`MissionBatch.from_lengths`).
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
    The batched form is :meth:`MissionBatch.from_lengths` (the same formula, :func:`_mission_rule`).
    """
    return _mission_rule(_SCALAR_OPS, l0_km, lm_km, mass_kg, omega_rad_s, init_rates)


# ---------------------------------------------------------------------------
# The mission formulas, written once for one mission (floats) and for a batch (arrays).
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class _Ops:
    """The elementwise operations of the mission formulas: builtins and :mod:`math` on floats
    (:data:`_SCALAR_OPS`), numpy on arrays (:func:`_array_ops`), equal bit for bit."""

    maximum: Callable
    minimum: Callable
    abs: Callable
    where: Callable
    exp: Callable
    log: Callable
    square: Callable  # Python's x**2 (C pow(x, 2.0)), not x*x: they differ in the last bit ~0.1 % of the time
    hypot: Callable  # math.hypot of three arguments


_SCALAR_OPS = _Ops(max, min, abs, lambda c, a, b: a if c else b, math.exp, math.log, lambda x: x**2, math.hypot)


def _mission_rule(ops: _Ops, l0_km, lm_km, mass_kg: float, omega_rad_s: float, init_rates: Sequence[float]) -> dict:
    """:func:`mission_defaults` on floats or on arrays of missions (``ops``)."""
    ldot, thdot, phi, phidot = init_rates
    to_km_s = math.radians(1.0) / 60.0 * l0_km  # deg/min at l0 -> km/s
    v0_m_s = 1000.0 * ops.hypot(ldot / 60.0, thdot * to_km_s * math.cos(math.radians(phi)), phidot * to_km_s)
    deploying = l0_km < lm_km
    lm_ref, tol_l, tol_v = (ops.where(deploying, d, r) for d, r in zip(_BOX_AT_PAPER[True], _BOX_AT_PAPER[False]))
    scale = lm_km / lm_ref
    return {
        "length_tol_km": tol_l * scale,
        "ldot_tol_km_per_min": tol_v * scale,
        "l_min_km": 0.1 * ops.minimum(l0_km, lm_km),
        "l_max_km": 1.5 * ops.maximum(l0_km, lm_km),
        # max(5 x 3 m Omega^2 max(l0, lm), m v0^2 / |lm - l0|), km -> m
        "tension_max_N": ops.maximum(5.0 * 3.0 * mass_kg * omega_rad_s**2 * ops.maximum(l0_km, lm_km) * 1000.0,
                                     mass_kg * ops.square(v0_m_s) / (ops.abs(lm_km - l0_km) * 1000.0)),
    }


def _mission_derived(ops: _Ops, l0_km, lm_km, keys: Mapping[str, Any], p: Any) -> dict:
    """TaskParams' derived mission values (MISSION_FIELDS after the lengths and MISSION_KEYS), on
    floats or arrays: ``keys`` holds the MISSION_KEYS values, ``p`` the family's own (``mass_kg``,
    ``omega_rad_s``, ``tension_min_N``, ``tol_angle_rad``, ``gains``)."""
    L = ops.abs(l0_km - lm_km)  # the length scale |l0 - lm|, km
    lam_m = lm_km / L
    nph = p.mass_kg * p.omega_rad_s**2 * L * 1000.0  # N per unit of T_hat: m Omega^2 L (km -> m)
    tol_lam = keys["length_tol_km"] / L
    tol_dlam = keys["ldot_tol_km_per_min"] / (L * p.omega_rad_s * 60.0)  # km/min -> per radian of orbit
    a = p.tol_angle_rad
    return {
        "ln_l0_km": ops.log(l0_km),
        "ln_lm_km": ops.log(lm_km),
        "length_scale_km": L,
        "lam_m": lam_m,
        "lam_ref": ops.maximum(l0_km, lm_km) / L,
        "newton_per_hat": nph,
        "tension_min_hat": p.tension_min_N / nph,
        "tension_max_hat": keys["tension_max_N"] / nph,
        "tol_lam": tol_lam,
        "tol_dlam": tol_dlam,
        "lam_min": keys["l_min_km"] / L,
        "lam_max": keys["l_max_km"] / L,
        # The reward's M_r at the corner of the success box; its angle terms are the family's
        # (math on floats), so arrays of lam_m / tol_lam / tol_dlam go through the same core.
        "m_tol": _reward_mission(math, lam_m + tol_lam, tol_dlam, a, 0.0, a, 0.0, _LamGains(lam_m, p.gains)),
    }


@dataclass(frozen=True)
class _LamGains:
    """What :func:`_reward_mission` reads of its ``p``."""

    lam_m: Any
    gains: Gains


def _two_product(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(a*b, its rounding error)`` exactly (Dekker's product with Veltkamp's split; what fma
    gives), for products and errors that neither overflow nor underflow."""
    c = 134217729.0 * a  # 2**27 + 1
    a_hi = c - (c - a)
    a_lo = a - a_hi
    c = 134217729.0 * b
    b_hi = c - (c - b)
    b_lo = b - b_hi
    p = a * b
    return p, a_lo * b_lo - (((p - a_hi * b_hi) - a_lo * b_hi) - a_hi * b_lo)


def _hypot_like_math(*args) -> np.ndarray:
    """``math.hypot(*args)`` elementwise on finite float64 arrays, bit for bit: CPython's
    ``vector_norm`` (3.10+: scale by the max's power of two, sum the exact squares with compensation,
    sqrt, one differential correction), in the same operations. Exact while the squares of the
    arguments over the largest one stay normal (ratios above ~1e-154), and for zeros."""
    vec = [np.abs(np.asarray(x, dtype=np.float64)) for x in args]
    vec = np.broadcast_arrays(*vec)
    mx = np.maximum.reduce(vec)
    if len(vec) <= 1:
        return np.array(mx, dtype=np.float64)
    tiny = mx < _DBL_MIN  # CPython rescales subnormal maxima by DBL_MIN first
    if tiny.any():
        vec = [np.where(tiny, x / _DBL_MIN, x) for x in vec]
        mx = np.where(tiny, mx / _DBL_MIN, mx)
    with np.errstate(invalid="ignore", divide="ignore"):  # max == 0 rows: 0/0, replaced below
        scale = np.ldexp(1.0, -np.frexp(mx)[1])
        csum, frac1, frac2 = np.ones_like(mx), np.zeros_like(mx), np.zeros_like(mx)
        for x in vec:  # the (few) arguments, not the rows
            if not x.any():  # an all-zero argument adds exact zeros: skip its work (n stays len(args))
                continue
            x = x * scale  # lossless: a power of two
            hi, lo = _two_product(x, x)
            s = csum + hi
            frac1 = frac1 + lo
            frac2 = frac2 + ((csum - s) + hi)
            csum = s
        h = np.sqrt(csum - 1.0 + (frac1 + frac2))
        hi, lo = _two_product(-h, h)
        s = csum + hi
        frac1 = frac1 + lo
        frac2 = frac2 + ((csum - s) + hi)
        csum = s
        x = csum - 1.0 + (frac1 + frac2)
        h = h + x / (2.0 * h)
        out = np.where(mx == 0.0, mx, h / scale)
    return np.where(tiny, _DBL_MIN * out, out)


_DBL_MIN = 2.2250738585072014e-308


def _elementwise(f: Callable, nin: int) -> Callable:
    """``f`` of :mod:`math` applied to every element, as float64 (the exact, slow fallback)."""
    uf = np.frompyfunc(f, nin, 1)
    return lambda *a: np.asarray(uf(*a), dtype=np.float64)


def _np_square(x):
    # np.power with an array exponent calls C pow() per element, like Python's x**2; a scalar
    # exponent 2 (or x**2 on an array) takes numpy's x*x fast path instead.
    x = np.asarray(x, dtype=np.float64)
    return np.power(x, np.full(x.shape, 2.0))


_ARRAY_OPS: _Ops | None = None


def _array_ops() -> _Ops:
    """The array operations of the mission formulas, checked once against the float ones.

    numpy's float64 exp / log / pow call the C library's, as :mod:`math` and Python's ``**`` do,
    unless numpy has its own SIMD version for the CPU (AVX512F and up), which can differ in the
    last bit. A sample decides: any function that differs from the float one on it is replaced by
    the float one applied to each element (exact, slower)."""
    global _ARRAY_OPS
    if _ARRAY_OPS is None:
        rng = np.random.default_rng(12345)
        lo, hi = (math.log(v) for v in MISSION_LENGTH_LIMITS_KM)
        x_ln = rng.uniform(lo, hi, 4096).astype(np.float32).astype(np.float64)  # what decoding takes exp of
        x_len = np.exp(rng.uniform(lo, hi, 4096))
        x_v = rng.uniform(0.0, 5000.0, 4096)  # speeds, m/s
        args = [rng.uniform(-1.0, 1.0, 4096) * 10.0 ** rng.uniform(-6, 3, 4096) for _ in range(3)]

        def same(arr_f, fl_f, *xs):
            got = arr_f(*xs)
            want = np.array([fl_f(*v) for v in zip(*(x.tolist() for x in xs))])
            return np.array_equal(got, want)

        exp = np.exp if same(np.exp, math.exp, x_ln) else _elementwise(math.exp, 1)
        log = np.log if same(np.log, math.log, x_len) else _elementwise(math.log, 1)
        square = _np_square if same(_np_square, lambda v: v**2, x_v) else _elementwise(lambda v: v**2, 1)
        hypot = _hypot_like_math if same(_hypot_like_math, math.hypot, *args) else _elementwise(math.hypot, 3)
        _ARRAY_OPS = _Ops(np.maximum, np.minimum, np.abs, np.where, exp, log, square, hypot)
    return _ARRAY_OPS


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
    """The TaskParams of mission ``(l0_km, lm_km)`` of the family ``p``, cached (LRU, 1024 missions).
    Many missions at once, as arrays: :meth:`MissionBatch.from_lengths` (the same values).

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
    if len(cache) > _MISSION_CACHE_SIZE:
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
    """N missions of one family as a struct of arrays, duck-typed as TaskParams for the ``_batch``
    functions: each of MISSION_FIELDS is a float64 array (``(N,)``, or ``(...)`` for observation
    rows), every other attribute is the family's (``gains``, ``dtau``, ``phi_max_rad``, ...).

    Built from the missions' TaskParams (``MissionBatch(family, missions)``, a gather), from the
    lengths by array arithmetic (:meth:`from_lengths`, what decoding an observation uses), or from
    the field arrays (:meth:`from_fields`). The first two agree bit for bit (tests/test_missions.py)."""

    def __init__(self, family: TaskParams, missions: Sequence[TaskParams]):
        self.family = family
        for k in MISSION_FIELDS:
            setattr(self, k, np.array([getattr(m, k) for m in missions], dtype=np.float64))

    @classmethod
    def from_fields(cls, family: TaskParams, fields: Mapping[str, np.ndarray]) -> "MissionBatch":
        """The batch with these MISSION_FIELDS arrays (all of them, one shape)."""
        missing = set(MISSION_FIELDS) - set(fields)
        if missing:
            raise ValueError(f"MissionBatch fields missing: {sorted(missing)}")
        new = object.__new__(cls)
        new.family = family
        for k in MISSION_FIELDS:
            setattr(new, k, np.asarray(fields[k], dtype=np.float64))
        return new

    @classmethod
    def from_lengths(cls, family: TaskParams, l0_km: Any, lm_km: Any) -> "MissionBatch":
        """The missions ``(l0_km[i], lm_km[i])`` of the family (arrays of one shape, or broadcastable),
        every field by array arithmetic with :func:`params_for_mission`'s formulas
        (:func:`_mission_rule`, :func:`_mission_derived`). ValueError, with
        :func:`params_for_mission`'s message for the first one, if a mission is not valid."""
        l0, lm = np.broadcast_arrays(np.asarray(l0_km, dtype=np.float64), np.asarray(lm_km, dtype=np.float64))
        shape = l0.shape
        l0, lm = l0.reshape(-1), lm.reshape(-1)
        lo_lim, hi_lim = MISSION_LENGTH_LIMITS_KM
        # The lengths first (NaN fails every comparison), so that the formulas see no zero scale.
        _raise_first(family, l0, lm, ~((lo_lim <= l0) & (l0 <= hi_lim) & (lo_lim <= lm) & (lm <= hi_lim)) | (l0 == lm))
        ops = _array_ops()
        ip = family.init_physical
        rule = _mission_rule(ops, l0, lm, family.mass_kg, family.omega_rad_s, (ip[1], ip[3], ip[4], ip[5]))
        keys = {k: np.full(l0.shape, getattr(family, k)) if k in family.fixed_keys else rule[k] for k in MISSION_KEYS}
        f = {"l0_km": l0, "lm_km": lm, **keys, **_mission_derived(ops, l0, lm, keys, family)}
        _raise_first(family, l0, lm, _invalid_missions(f, family))
        return cls.from_fields(family, {k: v.reshape(shape) for k, v in f.items()})

    def __getattr__(self, name: str):
        if name == "family":  # not yet set (copy/unpickle)
            raise AttributeError(name)
        return getattr(self.family, name)

    def __len__(self) -> int:
        return len(self.l0_km)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.l0_km.shape

    @property
    def deploying(self) -> np.ndarray:
        return self.l0_km < self.lm_km

    def set(self, i: int, mp: TaskParams) -> None:
        """Make row ``i`` mission ``mp``."""
        for k in MISSION_FIELDS:
            getattr(self, k)[i] = getattr(mp, k)

    def assign(self, idx: Any, other: "MissionBatch") -> None:
        """Make rows ``idx`` the missions of ``other`` (one row of ``other`` per index)."""
        for k in MISSION_FIELDS:
            getattr(self, k)[idx] = getattr(other, k)

    def take(self, idx) -> "MissionBatch":
        """The rows ``idx``."""
        return MissionBatch.from_fields(self.family, {k: getattr(self, k)[idx] for k in MISSION_FIELDS})

    def reshape(self, shape) -> "MissionBatch":
        return MissionBatch.from_fields(self.family, {k: getattr(self, k).reshape(shape) for k in MISSION_FIELDS})

    def freeze(self) -> "MissionBatch":
        """Make the arrays read-only (a shared, cached batch); returns self."""
        for k in MISSION_FIELDS:
            getattr(self, k).flags.writeable = False
        return self


def _invalid_missions(f: Mapping[str, np.ndarray], p: TaskParams) -> np.ndarray:
    """Rows of the field arrays ``f`` that :func:`_check_mission` refuses."""
    l0, lm = f["l0_km"], f["lm_km"]
    lo, hi = np.minimum(l0, lm), np.maximum(l0, lm)
    L = f["length_scale_km"]
    bad = ~((f["l_min_km"] < lo) & (f["l_max_km"] > hi))
    bad |= f["tension_max_N"] <= p.tension_min_N
    bad |= f["l_max_km"] / hi > OBS_HIGH[0]
    for lim in (f["l_min_km"], f["l_max_km"]):
        bad |= np.abs((lim - lm) / L) > OBS_HIGH[1]
    return bad


def _raise_first(p: TaskParams, l0: np.ndarray, lm: np.ndarray, bad: np.ndarray) -> None:
    """ValueError for the first ``bad`` mission, with the scalar path's message."""
    if not bad.any():
        return
    i = int(np.flatnonzero(bad)[0])
    _build_mission(p, float(l0[i]), float(lm[i]))  # raises with the reason
    raise ValueError(f"mission {_mission_where(float(l0[i]), float(lm[i]))} is not valid")  # pragma: no cover


def mission_params_from_obs(obs, p: TaskParams) -> "TaskParams | MissionBatch":
    """The mission parameters of each observation row, from its ``ln_l0_km`` / ``ln_lm_km`` entries.

    ``obs``: ``(OBS_DIM,)`` or ``(..., OBS_DIM)``; ``p``: the family (:func:`find_task_params` of
    the env). Rows whose entries are the float32 of the family's own mission get ``p``'s exact
    lengths (so the paper's case is decoded exactly); other rows get ``exp`` of the float32 entries
    (relative error ~3e-7). Returns ``p`` (or the row's TaskParams, :func:`params_for_mission`)
    when all rows share one mission, else a read-only :class:`MissionBatch` with arrays of shape
    ``obs.shape[:-1]`` (:meth:`MissionBatch.from_lengths`: array arithmetic, no per-row objects; the
    last such batch is kept on ``p`` and returned again while the entries are the same). ValueError
    if an entry is not a valid mission.
    """
    o = np.asarray(obs)
    if o.shape[-1] != OBS_DIM:
        raise ValueError(f"observation must have last dimension {OBS_DIM}, got shape {o.shape}")
    ln = o[..., OBS_DIM - 2:].astype(np.float32).reshape(-1, 2)
    shape = o.shape[:-1]
    key = ln.tobytes()
    last = p._decoded
    # A rollout's rows keep their missions between resets: decode once per change (only finite
    # entries are kept, so a hit needs no finiteness check).
    if last is not None and last[1] == shape and last[0] == key:
        return last[2]
    if not np.isfinite(ln).all():
        raise ValueError("observation's mission entries ln_l0_km, ln_lm_km must be finite")
    if (ln == ln[0]).all():  # one mission (the common case)
        return _decode_mission(p, ln[0])
    own = (ln[:, 0] == np.float32(p.ln_l0_km)) & (ln[:, 1] == np.float32(p.ln_lm_km))
    x = ln.astype(np.float64)
    far = (np.abs(x) > _LN_FAR).any(axis=1)  # exp would overflow; far outside MISSION_LENGTH_LIMITS_KM anyway
    if far.any():
        i = int(np.flatnonzero(far)[0])
        raise ValueError(f"observation's mission entries ln_l0_km, ln_lm_km = {x[i].tolist()} (row {i}) give lengths "
                         f"outside [{MISSION_LENGTH_LIMITS_KM[0]:g}, {MISSION_LENGTH_LIMITS_KM[1]:g}] km")
    exp = _array_ops().exp
    l0 = np.where(own, p.l0_km, exp(x[:, 0]))
    lm = np.where(own, p.lm_km, exp(x[:, 1]))
    batch = MissionBatch.from_lengths(p, l0, lm).reshape(shape).freeze()
    object.__setattr__(p, "_decoded", (key, shape, batch))
    return batch


#: |ln(l / 1 km)| beyond which an observation's mission entry is refused before exp (e^700 ~ 1e304).
_LN_FAR = 700.0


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
    return clip_array(a, -1.0, 1.0)
