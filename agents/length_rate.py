"""A classical reference: reel at a constant logarithmic rate, tapering near the mission length."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agents.mission_function import TensionLawPolicy, find_task_params
from tether_env.envs.core import state_from_obs

__all__ = ["LengthRatePolicy"]


class LengthRatePolicy(TensionLawPolicy):
    """Exponential length-rate law, a classical (Rupp-type) tension law for comparison.

    ``T_hat = 3 Lambda + k_d (Lambda' - Lambda'_ref)``, with the reference rate
    ``Lambda'_ref = c Lambda clip(ln(Lambda_m / Lambda) / ln(taper), -1, 1)``.

    Far from the mission length the tether is reeled at the constant logarithmic rate ``c`` (per
    radian of orbit), under which the Coriolis force holds the in-plane angle at the steady lead
    or lag ``1/2 asin(4c/3)`` (9.7 deg for c = 0.25) instead of pumping it; within a factor
    ``taper`` of the mission length the rate tapers to zero linearly in ln l, so the angle settles.
    ``3 Lambda`` is the tension that holds a tether at rest on the local vertical, and ``k_d``
    damps the rate error. The law ignores the angles; it is a reference, not a libration damper.

    Args:
        env: a tether env (possibly wrapped or vectorized) or its TaskParams.
        rate_per_rad: ``c``; 0.3 retrieves 100 km -> 3 km in about 165 min.
        taper: ratio of lengths over which the rate tapers (3: from 3 km to 1 km in retrieval).
        k_d: rate-error gain (nondimensional tension per unit Lambda').
    """

    def __init__(self, env: Any, rate_per_rad: float = 0.3, taper: float = 3.0, k_d: float = 5.0):
        for name, v, lo in (("rate_per_rad", rate_per_rad, 0.0), ("taper", taper, 1.0), ("k_d", k_d, 0.0)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > lo):
                raise ValueError(f"{name} must be a finite number > {lo}, got {v!r}")
        self.params = find_task_params(env)
        self.rate_per_rad = float(rate_per_rad)
        self.log_taper = math.log(taper)
        self.k_d = float(k_d)

    def tension_hat(self, obs: np.ndarray) -> np.ndarray:
        p = self.params
        lam, dlam = state_from_obs(obs, p)[:2]
        frac = np.clip(np.log(p.lam_m / lam) / self.log_taper, -1.0, 1.0)
        dlam_ref = self.rate_per_rad * lam * frac
        return 3.0 * lam + self.k_d * (dlam - dlam_ref)
