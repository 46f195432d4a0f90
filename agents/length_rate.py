"""A classical reference: reel at a constant logarithmic rate, taper near the mission length, and
modulate the rate to damp the out-of-plane libration while reeling in."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agents.mission_function import TensionLawPolicy, find_task_params

__all__ = ["LengthRatePolicy"]


class LengthRatePolicy(TensionLawPolicy):
    """Exponential length-rate law with out-of-plane damping, a classical (Rupp-type) reference.

    ``T_hat = 3 Lambda + k_d (Lambda' - Lambda'_ref)``, with the reference rate::

        Lambda'_ref / Lambda = c f + g [l0 > lm] (phi'^2 - 4 phi^2) / (phi'^2 + 4 phi^2 + eps)
        f = clip(ln(Lambda_m / Lambda) / ln(taper), -1, 1)

    * ``c f``: far from the mission length the tether is reeled at the constant logarithmic rate
      ``c`` (per radian of orbit); within a factor ``taper`` of it the rate tapers to zero
      linearly in ln l. Reeling at ``Lambda'/Lambda = -c`` holds the in-plane angle near the
      steady Coriolis lead ``1/2 asin(4c/3)`` instead of pumping it.
    * The ``g`` term, in a retrieval (``l0 > lm``): with E = phi'^2/2 + 2 phi^2, Eq. (1c) gives
      ``dE/dtau = -2 (Lambda'/Lambda) phi'^2`` for small phi, so reeling in pumps the out-of-plane
      libration (its amplitude grows about as 1/l). Reeling in hardest when phi' = 0 and
      paying out when phi' is largest averages to ``dE/dtau = (2c - g) E``: damping for g > 2c,
      and it goes on damping at the mission length (c f = 0). Paying out damps the libration by
      itself, so a deployment leaves the term off.
    * ``3 Lambda`` holds a tether at rest on the local vertical; ``k_d`` damps the rate error.

    The defaults (c = 0.3 paying out, 0.25 reeling in; g = 0.6; taper 3; k_d 5) were picked by a
    small sweep on starts drawn with seeds 777.., disjoint from train.py's evaluation set.

    Args:
        env: a tether env (possibly wrapped or vectorized) or its TaskParams.
        rate_per_rad: ``c``; None picks, per observation row, 0.3 when paying out (l0 < lm), 0.25 when
            reeling in.
        phi_damping: ``g``, used in retrievals only (0 turns the out-of-plane modulation off).
        taper: ratio of lengths over which the rate tapers (3: from 3 km to 1 km in retrieval).
        k_d: rate-error gain (nondimensional tension per unit Lambda').
        eps: rad^2 floor of the modulation's denominator, so that it fades once phi is tiny.
    """

    def __init__(self, env: Any, rate_per_rad: float | None = None, phi_damping: float = 0.6,
                 taper: float = 3.0, k_d: float = 5.0, eps: float = 3e-4):
        self.params = find_task_params(env)
        self._auto_rate = rate_per_rad is None  # then per row: 0.3 paying out, 0.25 reeling in
        if rate_per_rad is None:
            rate_per_rad = 0.3 if self.params.l0_km < self.params.lm_km else 0.25
        for name, v, lo in (("rate_per_rad", rate_per_rad, 0.0), ("taper", taper, 1.0), ("k_d", k_d, 0.0),
                            ("eps", eps, 0.0)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > lo):
                raise ValueError(f"{name} must be a finite number > {lo}, got {v!r}")
        if not (isinstance(phi_damping, (int, float)) and math.isfinite(phi_damping) and phi_damping >= 0):
            raise ValueError(f"phi_damping must be a finite number >= 0, got {phi_damping!r}")
        self.rate_per_rad = float(rate_per_rad)
        self.phi_damping = float(phi_damping)
        self.log_taper = math.log(taper)
        self.k_d = float(k_d)
        self.eps = float(eps)

    def law(self, state: np.ndarray, mission) -> np.ndarray:
        """T_hat per row; each row's mission (Lambda_m, direction) comes from its observation."""
        lam, dlam, _, _, ph, dph = state
        reeling_in = mission.l0_km > mission.lm_km
        rate = np.where(reeling_in, 0.25, 0.3) if self._auto_rate else self.rate_per_rad
        f = np.clip(np.log(mission.lam_m / lam) / self.log_taper, -1.0, 1.0)
        a, b = dph * dph, 4.0 * ph * ph
        damp = np.where(reeling_in, self.phi_damping * (a - b) / (a + b + self.eps), 0.0)
        dlam_ref = lam * (rate * f + damp)
        return 3.0 * lam + self.k_d * (dlam - dlam_ref)
