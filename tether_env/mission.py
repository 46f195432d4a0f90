"""Mission-function control of Fujii, Uchiyama & Kokubun: Eqs. (2)-(7), units and the paper cases.

The mission function, Eq. (3)::

    M = 1/2 [a1 Lambda'^2 + a2 (Lambda - Lambda_m)^2 + b1 W],
    W = Theta'^2 cos^2 phi + phi'^2 + 3 sin^2 Theta cos^2 phi + 4 sin^2 phi

and the tension law, Eqs. (5)-(6)::

    T_hat = Lambda (phi'^2 + Theta'^2 cos^2 phi + 2 Theta' cos^2 phi + 3 cos^2 Theta cos^2 phi - sin^2 phi)
            + (a2/a1)(Lambda - Lambda_m)
            - 2 (b1/a1)(Theta'^2 cos^2 phi + Theta' cos^2 phi + phi'^2) / Lambda
            + 2 (k/a1) Lambda Lambda' M

make dM/dtau = -2 k Lambda Lambda'^2 M (Eq. 7) along Eqs. (1a)-(1c).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from tether_env.dynamics import _libration_energy, radial_accel_free

__all__ = [
    "MU_EARTH_KM3_S2",
    "PAPER_ORBIT_RADIUS_KM",
    "Gains",
    "Scenario",
    "SCENARIOS",
    "get_scenario",
    "orbit_rate_rad_s",
    "mission_function",
    "mission_function_batch",
    "tension_law",
    "tension_law_batch",
    "tension_hat_to_N",
    "tension_N_to_hat",
    "state_to_physical",
    "physical_to_state",
]

MU_EARTH_KM3_S2 = 398600.4418
PAPER_ORBIT_RADIUS_KM = 6600.0


def orbit_rate_rad_s(r0_km: float = PAPER_ORBIT_RADIUS_KM, mu_km3_s2: float = MU_EARTH_KM3_S2) -> float:
    """Circular-orbit rate Omega = sqrt(mu / R0^3), rad/s. The paper's 6600 km gives 4.048 deg/min."""
    if not (math.isfinite(r0_km) and r0_km > 0):
        raise ValueError(f"orbit radius r0_km must be a positive finite number, got {r0_km!r}")
    if not (math.isfinite(mu_km3_s2) and mu_km3_s2 > 0):
        raise ValueError(f"mu_km3_s2 must be a positive finite number, got {mu_km3_s2!r}")
    try:
        return math.sqrt(mu_km3_s2 / r0_km**3)
    except OverflowError:  # r0_km**3 beyond 1.8e308
        raise ValueError(f"orbit radius r0_km must be below 5e102 km (r0**3 overflows), got {r0_km!r}") from None


@dataclass(frozen=True)
class Gains:
    """Weights of the mission function, Eq. (3), and the decay gain k of Eq. (6). All must be > 0."""

    a1: float
    a2: float
    b1: float
    k: float

    def __post_init__(self):
        for name in ("a1", "a2", "b1", "k"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"gain {name} must be a positive finite number, got {v!r}")


# ---------------------------------------------------------------------------
# Arithmetic cores (floats or arrays).
# ---------------------------------------------------------------------------
def _mission_function(lam, dlam, dth, dphi, s_th, s_ph, c_ph, lam_m, a1, a2, b1):
    e = lam - lam_m
    return 0.5 * (a1 * dlam * dlam + a2 * e * e + b1 * _libration_energy(dth, dphi, s_th, s_ph, c_ph))


def _tension_law(lam, dlam, dth, dphi, s_th, c_th, s_ph, c_ph, lam_m, a1, a2, b1, k):
    m = _mission_function(lam, dlam, dth, dphi, s_th, s_ph, c_ph, lam_m, a1, a2, b1)
    c2 = c_ph * c_ph
    return (
        radial_accel_free(lam, dphi, dth, c_th, s_ph, c_ph)  # Eq. (5), first term
        + (a2 / a1) * (lam - lam_m)
        - 2.0 * (b1 / a1) * (c2 * (dth * dth + dth) + dphi * dphi) / lam
        + 2.0 * (k / a1) * lam * dlam * m  # Eq. (6)
    )


def mission_function(state: Sequence[float], lam_m: float, gains: Gains) -> float:
    """M of Eq. (3) for one nondimensional state (Lambda, Lambda', Theta, Theta', phi, phi')."""
    lam, dlam, th, dth, ph, dphi = state
    return _mission_function(
        lam, dlam, dth, dphi, math.sin(th), math.sin(ph), math.cos(ph), lam_m, gains.a1, gains.a2, gains.b1
    )


def mission_function_batch(state: np.ndarray, lam_m, gains: Gains) -> np.ndarray:
    """M of Eq. (3) for a ``(6, N)`` batch; ``lam_m`` may be a scalar or ``(N,)``."""
    lam, dlam, th, dth, ph, dphi = state
    return _mission_function(lam, dlam, dth, dphi, np.sin(th), np.sin(ph), np.cos(ph), lam_m, gains.a1, gains.a2, gains.b1)


def tension_law(state: Sequence[float], lam_m: float, gains: Gains) -> float:
    """T_hat of Eqs. (5)-(6) for one state. It can be negative; clipping is the caller's choice."""
    lam, dlam, th, dth, ph, dphi = state
    return _tension_law(
        lam, dlam, dth, dphi, math.sin(th), math.cos(th), math.sin(ph), math.cos(ph),
        lam_m, gains.a1, gains.a2, gains.b1, gains.k,
    )


def tension_law_batch(state: np.ndarray, lam_m, gains: Gains) -> np.ndarray:
    """T_hat of Eqs. (5)-(6) for a ``(6, N)`` batch."""
    lam, dlam, th, dth, ph, dphi = state
    return _tension_law(
        lam, dlam, dth, dphi, np.sin(th), np.cos(th), np.sin(ph), np.cos(ph),
        lam_m, gains.a1, gains.a2, gains.b1, gains.k,
    )


# ---------------------------------------------------------------------------
# Units.
# ---------------------------------------------------------------------------
def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return value


def tension_hat_to_N(tension_hat, mass_kg: float, length_scale_km: float, omega_rad_s: float):
    """T = T_hat m Omega^2 |l0 - lm|, in newtons (the length scale is converted to metres)."""
    _check_positive("mass_kg", mass_kg)
    _check_positive("length_scale_km", length_scale_km)
    return tension_hat * (mass_kg * omega_rad_s**2 * length_scale_km * 1000.0)


def tension_N_to_hat(tension_N, mass_kg: float, length_scale_km: float, omega_rad_s: float):
    """Inverse of :func:`tension_hat_to_N`."""
    _check_positive("mass_kg", mass_kg)
    _check_positive("length_scale_km", length_scale_km)
    return tension_N / (mass_kg * omega_rad_s**2 * length_scale_km * 1000.0)


def physical_to_state(
    l_km: float,
    ldot_km_per_min: float,
    theta_deg: float,
    thetadot_deg_per_min: float,
    phi_deg: float,
    phidot_deg_per_min: float,
    length_scale_km: float,
    omega_rad_s: float,
) -> tuple[float, float, float, float, float, float]:
    """Physical (km, km/min, deg, deg/min) to the nondimensional state (Lambda, Lambda', ...)."""
    _check_positive("length_scale_km", length_scale_km)
    w = _check_positive("omega_rad_s", omega_rad_s) * 60.0  # rad/min
    d2r = math.pi / 180.0
    return (
        l_km / length_scale_km,
        ldot_km_per_min / (length_scale_km * w),
        theta_deg * d2r,
        thetadot_deg_per_min * d2r / w,
        phi_deg * d2r,
        phidot_deg_per_min * d2r / w,
    )


def state_to_physical(state, length_scale_km: float, omega_rad_s: float):
    """Nondimensional state (one state or ``(6, N)``) to physical units.

    Returns ``(l_km, ldot_km_per_min, theta_deg, thetadot_deg_per_min, phi_deg, phidot_deg_per_min)``.
    """
    lam, dlam, th, dth, ph, dphi = state
    w = omega_rad_s * 60.0
    r2d = 180.0 / math.pi
    return (
        lam * length_scale_km,
        dlam * length_scale_km * w,
        th * r2d,
        dth * w * r2d,
        ph * r2d,
        dphi * w * r2d,
    )


# ---------------------------------------------------------------------------
# The paper's two cases.
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Scenario:
    """A deployment or retrieval case: initial state in physical units, mission length, gains."""

    name: str
    l0_km: float
    lm_km: float
    gains: Gains
    ldot0_km_per_min: float = 0.0
    theta0_deg: float = 0.0
    thetadot0_deg_per_min: float = 0.0
    phi0_deg: float = 0.0
    phidot0_deg_per_min: float = 0.0
    r0_km: float = PAPER_ORBIT_RADIUS_KM
    #: How long the reproduction simulates, min.
    t_end_min: float = 150.0
    note: str = field(default="", compare=False)

    def __post_init__(self):
        _check_positive("l0_km", self.l0_km)
        _check_positive("lm_km", self.lm_km)
        if self.l0_km == self.lm_km:
            raise ValueError(
                f"l0_km and lm_km must differ (Lambda = l/|l0 - lm| needs a nonzero scale), both are {self.l0_km}"
            )
        vals = (self.ldot0_km_per_min, self.theta0_deg, self.thetadot0_deg_per_min, self.phi0_deg, self.phidot0_deg_per_min)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"scenario {self.name!r}: initial rates and angles must be finite, got {vals}")
        if abs(self.phi0_deg) >= 90.0:
            raise ValueError(f"phi0_deg must be in (-90, 90) deg, got {self.phi0_deg}")
        _check_positive("r0_km", self.r0_km)

    @property
    def length_scale_km(self) -> float:
        """|l0 - lm|, km: the unit of Lambda."""
        return abs(self.l0_km - self.lm_km)

    @property
    def omega_rad_s(self) -> float:
        return orbit_rate_rad_s(self.r0_km)

    @property
    def lam_m(self) -> float:
        """Lambda_m = lm / |l0 - lm|."""
        return self.lm_km / self.length_scale_km

    def initial_state(self) -> tuple[float, float, float, float, float, float]:
        return physical_to_state(
            self.l0_km, self.ldot0_km_per_min, self.theta0_deg, self.thetadot0_deg_per_min,
            self.phi0_deg, self.phidot0_deg_per_min, self.length_scale_km, self.omega_rad_s,
        )

    def with_(self, **changes) -> "Scenario":
        return replace(self, **changes)


SCENARIOS: dict[str, Scenario] = {
    # Eqs. (8)-(9).
    "deploy": Scenario(
        name="deploy", l0_km=1.0, lm_km=100.0, ldot0_km_per_min=15.6, phidot0_deg_per_min=286.0,
        gains=Gains(a1=0.6, a2=50.0, b1=1.0, k=40.0), t_end_min=150.0,
        note="Eqs. (8)-(9)",
    ),
    # Eqs. (10)-(11); the printed 'Theta_0 = 5.73e-3 deg/min' is read as phi_dot_0 (a rate that
    # disturbs the out-of-plane motion, see the physics notes).
    "retrieve": Scenario(
        name="retrieve", l0_km=100.0, lm_km=1.0, phidot0_deg_per_min=5.73e-3,
        gains=Gains(a1=0.6, a2=10.0, b1=3.0, k=20.0), t_end_min=250.0,
        note="Eqs. (10)-(11)",
    ),
}


def get_scenario(name: str) -> Scenario:
    """The paper case ``"deploy"`` or ``"retrieve"``."""
    try:
        return SCENARIOS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown scenario {name!r}; choose one of {sorted(SCENARIOS)}") from None
