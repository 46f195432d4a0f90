"""The score of a set of episodes: the success-weighted mission time, with a named cost for a failure."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np



FAIL_EXTRA_MIN = 100.0


def box_distance(state: np.ndarray, p) -> np.ndarray:
    """How far a ``(6, N)`` batch is from the success box: the largest ratio of an error to its
    tolerance, less 1 (0 inside the box). A shaping term for the tuner only."""
    lam, dlam, th, _, ph, _ = state
    th_w = np.remainder(th + np.pi, 2.0 * np.pi) - np.pi
    r = np.maximum.reduce([np.abs(lam - p.lam_m) / p.tol_lam, np.abs(dlam) / p.tol_dlam,
                           np.abs(th_w) / p.tol_angle_rad, np.abs(ph) / p.tol_angle_rad])
    return np.where(np.isfinite(r), np.maximum(r - 1.0, 0.0), np.inf)


def score(results: Sequence[tuple[bool, float, int, float]], max_time_min: float) -> float:
    """Success-weighted mission time, min: t_end on success; otherwise max_time_min + FAIL_EXTRA_MIN
    plus a shaping term that grows with how far from the box the episode stayed (so the
    optimizer sees progress before the first success)."""
    return float(np.mean([t if ok else max_time_min + FAIL_EXTRA_MIN * (0.5 + 0.5 * min(1.0, math.log1p(d) / 3.0))
                          for ok, t, _, d in results]))


#: Added to max_time_min for an episode that does not succeed (failure or time limit) [min].
FAILURE_PENALTY_MIN = 100.0


def tuning_score(episodes: list[dict], max_time_min: float, penalty_min: float = FAILURE_PENALTY_MIN) -> float:
    """Success-weighted mission time [min], to minimize: the mean over episodes of the mission
    time if the episode succeeds, else ``max_time_min + penalty_min``."""
    if not episodes:
        raise ValueError("tuning_score needs at least one episode")
    return float(np.mean([e["mission_time_min"] if e["success"] else max_time_min + penalty_min for e in episodes]))
