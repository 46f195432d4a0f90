"""The strongest classical reference: a lead-angle, rate-tracking tension law for both envs.

The law is a cascade of three loops, each on a quantity the dynamics make natural:

1. **Length -> lead angle.** With ``x = ln(Lambda / Lambda_m)`` the log length error, the in-plane
   angle is asked to follow ``Theta_ref = theta_max tanh(c x)``, with the sign that makes the
   Coriolis force do the reeling: a deployment (x < 0) trails (Theta_ref < 0), a retrieval
   (x > 0) leads (Theta_ref > 0). At a steady lead, Eq. (1b) with Theta' = 0 needs the log rate
   ``u = Lambda'/Lambda = -3/4 sin 2 Theta`` (physics notes: "retrieval speed"), so the reeling
   rate follows from the angle, and it vanishes as the length error does.
2. **Lead angle -> log rate.** Eq. (1b) in the plane reads
   ``Theta'' = -2 q u - 3/2 sin 2 Theta`` with ``q = 1 + Theta'``. Asking for
   ``Theta'' = -k_p (Theta - Theta_ref) - k_v Theta'`` gives the commanded log rate
   ``u_cmd = [k_p (Theta - Theta_ref) + k_v Theta' - 3/2 sin 2 Theta] / (2 q)``, clipped to
   ``[-u_in, u_out]``. It is modulated by the out-of-plane term of :class:`agents.LengthRatePolicy`
   (``g_phi (phi'^2 - 4 phi^2) / (phi'^2 + 4 phi^2 + eps)``): reeling in when phi' = 0 and paying
   out when |phi'| is largest drains the out-of-plane libration energy (Eq. 1c), which the
   deployment's initial phi' leaves large and a retrieval pumps up.
3. **Log rate -> tension.** ``T_hat = F_free + k_d (Lambda' - Lambda u_cmd)``, where ``F_free`` is
   the tension-free radial acceleration of Eq. (1a) (:func:`tether_env.dynamics.radial_accel_free`):
   the tension that makes ``Lambda'' = k_d (Lambda u_cmd - Lambda')``. The env clips it to its
   tension range (a tether cannot push), which is what limits the deployment's initial burst.

The gains are tuned per env by :mod:`agents.tune_classical` on training seeds only (disjoint from
the tuning of learned policies and from the final comparison); the tuned values ship in
``agents/rate_tracking_gains.json`` and are the defaults.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from agents.mission_function import TensionLawPolicy, find_task_params
from tether_env.dynamics import radial_accel_free
from tether_env.envs.core import state_from_obs

__all__ = ["RateTrackingGains", "RateTrackingPolicy", "rate_tracking_tension_hat", "load_tuned_gains"]

GAINS_FILE = Path(__file__).with_name("rate_tracking_gains.json")


@dataclass(frozen=True)
class RateTrackingGains:
    """Gains of :func:`rate_tracking_tension_hat` (all nondimensional, per radian of orbit).

    Attributes:
        theta_max_deg: largest lead (retrieval) or lag (deployment) angle asked for, deg.
        c: slope of the lead-angle reference in the log length error.
        k_p: angle-loop stiffness (1/rad^2 of orbit).
        k_v: angle-loop damping.
        u_out: largest commanded pay-out log rate Lambda'/Lambda.
        u_in: largest commanded reel-in log rate (magnitude).
        k_d: rate-loop gain (T_hat per unit Lambda' error).
        g_phi: out-of-plane modulation depth (0 turns it off).
        k_x: direct log-length feedback added to the commanded rate (capture near the end).
    """

    theta_max_deg: float = 45.0
    c: float = 2.0
    k_p: float = 4.0
    k_v: float = 3.0
    u_out: float = 3.0
    u_in: float = 1.0
    k_d: float = 5.0
    g_phi: float = 0.6
    k_x: float = 0.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"RateTrackingGains.{f.name} must be a finite number, got {v!r}")
            if f.name != "theta_max_deg" and v < 0:
                raise ValueError(f"RateTrackingGains.{f.name} must be >= 0, got {v!r}")
        if not 0.0 < self.theta_max_deg < 90.0:
            raise ValueError(f"RateTrackingGains.theta_max_deg must be in (0, 90) deg, got {self.theta_max_deg!r}")


#: Floor of q = 1 + Theta' in the angle loop's division (the loop loses authority as q -> 0).
Q_MIN = 0.2
#: rad^2 floor of the out-of-plane modulation's denominator, so that it fades once phi is tiny.
PHI_EPS = 3e-4


def rate_tracking_tension_hat(state: np.ndarray, lam_m: Any, g: RateTrackingGains) -> np.ndarray:
    """Nondimensional tension of the rate-tracking law for a ``(6, N)`` batch of states.

    Args:
        state: ``(Lambda, Lambda', Theta, Theta', phi, phi')`` rows, nondimensional, radians.
        lam_m: mission length Lambda_m, scalar or ``(N,)``.
        g: the gains.

    Returns:
        ``(N,)`` T_hat, unclipped (the env clips to its tension range).
    """
    lam, dlam, th, dth, ph, dph = state
    th_w = np.remainder(th + np.pi, 2.0 * np.pi) - np.pi
    x = np.log(lam / lam_m)
    # Retrieval (x > 0) leads, deployment (x < 0) trails.
    th_ref = math.radians(g.theta_max_deg) * np.tanh(g.c * x)
    q = np.maximum(1.0 + dth, Q_MIN)
    u = (g.k_p * (th_w - th_ref) + g.k_v * dth - 1.5 * np.sin(2.0 * th_w)) / (2.0 * q) - g.k_x * x
    a, b = dph * dph, 4.0 * ph * ph
    u = u + g.g_phi * (a - b) / (a + b + PHI_EPS)
    u = np.clip(u, -g.u_in, g.u_out)
    free = radial_accel_free(lam, dph, dth, np.cos(th), np.sin(ph), np.cos(ph))  # Eq. (1a)
    return free + g.k_d * (dlam - lam * u)


def load_tuned_gains(scenario: str) -> RateTrackingGains:
    """The shipped tuned gains for ``"deploy"`` or ``"retrieve"`` (defaults if none are shipped)."""
    if GAINS_FILE.exists():
        data = json.loads(GAINS_FILE.read_text())
        if scenario in data:
            return RateTrackingGains(**data[scenario]["gains"])
    return RateTrackingGains()


class RateTrackingPolicy(TensionLawPolicy):
    """The lead-angle rate-tracking law (module docstring) as a policy with SB3's ``predict``.

    Args:
        env: a tether env (possibly wrapped or vectorized), an SB3 VecEnv, or its TaskParams.
        gains: the gains; None takes the tuned ones shipped for the env's scenario.
    """

    def __init__(self, env: Any, gains: RateTrackingGains | None = None):
        self.params = find_task_params(env)
        if gains is None:
            gains = load_tuned_gains(self.params.scenario)
        if not isinstance(gains, RateTrackingGains):
            raise ValueError(f"gains must be a RateTrackingGains, got {gains!r}")
        self.gains = gains

    def tension_hat(self, obs: np.ndarray) -> np.ndarray:
        p = self.params
        state = state_from_obs(obs, p)
        t = rate_tracking_tension_hat(state.reshape(6, -1), p.lam_m, self.gains)
        return t.reshape(state.shape[1:])

    def gains_dict(self) -> dict[str, float]:
        return asdict(self.gains)
