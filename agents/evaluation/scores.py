"""The score of a set of episodes: the success-weighted mission time (min, lower is better).

An episode that succeeds counts its mission time; one that does not (a failure or the time limit)
counts ``max_time_min`` plus a failure cost. The cost has a name for each use, and one function,
:func:`episode_cost_min`, applies it:

* :data:`REPORT_FAILURE_MIN` (0): the comparison's mission time (``comparison.json``), where a
  failure counts as the time limit, so that a policy cannot look fast by failing;
* :data:`FAIL_EXTRA_MIN` (100): the searches' failure cost (hyperparameters, the law's gains,
  the ES, the gain selector's training costs), so that any success beats any failure;
* with ``closest``, the classical tuner and the ES shape the cost between 50 and 100 min by the
  closest the episode came to the success box (:func:`box_distance`), so that a search sees
  progress before its first success (:func:`score`).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

#: Failure cost of the comparison's mission time: a failure counts as the time limit [min].
REPORT_FAILURE_MIN = 0.0
#: Failure cost of the searches, added to max_time_min for an episode that does not succeed [min].
FAIL_EXTRA_MIN = 100.0


def episode_cost_min(success: bool, t_min: float, max_time_min: float, extra_min: float = FAIL_EXTRA_MIN,
                     closest: float | None = None) -> float:
    """One episode's cost [min]: ``t_min`` if it succeeds, else ``max_time_min + extra_min``, or with
    ``closest`` (its least :func:`box_distance`) ``max_time_min + extra_min (1/2 + 1/2 min(1, ln(1 + d)/3))``."""
    if success:
        return t_min
    if closest is None:
        return max_time_min + extra_min
    return max_time_min + extra_min * (0.5 + 0.5 * min(1.0, math.log1p(closest) / 3.0))


def box_distance(state: np.ndarray, p) -> np.ndarray:
    """How far a ``(6, N)`` batch is from the success box: the largest ratio of an error to its
    tolerance, less 1 (0 inside the box). A shaping term for the searches only."""
    lam, dlam, th, _, ph, _ = state
    th_w = np.remainder(th + np.pi, 2.0 * np.pi) - np.pi
    r = np.maximum.reduce([np.abs(lam - p.lam_m) / p.tol_lam, np.abs(dlam) / p.tol_dlam,
                           np.abs(th_w) / p.tol_angle_rad, np.abs(ph) / p.tol_angle_rad])
    return np.where(np.isfinite(r), np.maximum(r - 1.0, 0.0), np.inf)


def score(results: Sequence[tuple[bool, float, int, float]], max_time_min: float) -> float:
    """The shaped score of :func:`agents.evaluation.rollout.run_policy`'s results ``(success, t_end_min,
    termination code, closest box distance)``: the mean :func:`episode_cost_min` with the shaping."""
    return float(np.mean([episode_cost_min(ok, t, max_time_min, FAIL_EXTRA_MIN, d) for ok, t, _, d in results]))


def tuning_score(episodes: list[dict], max_time_min: float, extra_min: float = FAIL_EXTRA_MIN) -> float:
    """The score of the comparison's episode dicts (``success``, ``mission_time_min``): the mean
    :func:`episode_cost_min` without shaping (``train.py --optimize``'s objective)."""
    if not episodes:
        raise ValueError("tuning_score needs at least one episode")
    return float(np.mean([episode_cost_min(e["success"], e["mission_time_min"], max_time_min, extra_min) for e in episodes]))
