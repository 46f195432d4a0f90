"""A learned gain scheduler: which of the tuned law's gain sets a mission flies.

The tuned rate-tracking law (:mod:`agents.rate_tracking`) flies one of a few gain sets on each
mission, picked by hand-drawn boxes in (l0, lm): its gain schedule by start length and its gain
regions. A :class:`GainSelector` replaces the boxes with a small network fitted to data, and
:class:`GainSelectorPolicy` flies the law with it.

Training (:func:`episode_costs`, :func:`fit_selector`; the CLI is :mod:`agents.harness.selector`):
every candidate gain set flies the same training episodes, each episode from the same start under
every set (missions drawn from the mission ranges, plus randomized starts of the paper's mission,
on reset seeds disjoint from validation and evaluation). An episode's cost under a set is its
mission time, or ``max_time_min + FAIL_EXTRA_MIN`` for a failure (min). The network regresses
every set's cost on the mission's normalized ``(ln l0, ln lm)`` (mean squared error), so it learns
each set's expected cost over the start distribution; a mission then flies the set of least
predicted cost. This is a contextual bandit with one decision per episode and full-information
feedback (every arm's outcome is measured), solved by regression.

The inputs are the mission alone, so the choice is a function of the observation's entries 9-10
(``ln l0``, ``ln lm``) and stays fixed for the whole episode: the policy is stateless, like the
law (it only keeps its last answers, to skip the network while a batch flies missions it has answered for). Where a mission lies outside the training ranges the network extrapolates; the comparison's
missions lie inside them.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.mission_function import find_task_params
from agents.rate_tracking import RateTrackingGains, RateTrackingPolicy
from tether_env.envs.core import MISSION_RANGES_KM

__all__ = ["GainSelector", "GainSelectorPolicy", "mission_features"]


def mission_features(scenario: str, l0_km: Any, lm_km: Any) -> np.ndarray:
    """``(N, 2)`` network inputs: ``ln l0`` and ``ln lm`` (broadcast together, flattened) mapped
    affinely from the scenario's mission ranges (:data:`tether_env.envs.core.MISSION_RANGES_KM`) onto [-1, 1]."""
    r = MISSION_RANGES_KM[scenario]
    out = []
    l0_km, lm_km = np.broadcast_arrays(np.asarray(l0_km, dtype=np.float64), np.asarray(lm_km, dtype=np.float64))
    for key, v in (("l0_km", l0_km), ("lm_km", lm_km)):
        lo, hi = math.log(r[key][0]), math.log(r[key][1])
        x = np.log(v.reshape(-1))
        out.append(2.0 * (x - lo) / (hi - lo) - 1.0)
    return np.stack(out, axis=1)


@dataclass
class GainSelector:
    """A tanh MLP from the mission to each candidate gain set's predicted cost (min).

    Attributes:
        scenario: ``"deploy"`` or ``"retrieve"``.
        entries: the candidate gain sets (the network's outputs, in order).
        weights, biases: the layers, ``weights[i]`` of shape ``(n_in, n_out)``; tanh between layers,
            the last layer linear.
        cost_scale_min: the network's outputs times this are minutes.
        record: how it was trained (free-form, saved with it).
    """

    scenario: str
    entries: list[RateTrackingGains]
    weights: list[np.ndarray]
    biases: list[np.ndarray]
    cost_scale_min: float = 100.0
    record: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.scenario not in MISSION_RANGES_KM:
            raise ValueError(f"scenario must be 'deploy' or 'retrieve', got {self.scenario!r}")
        if not self.entries or not all(isinstance(g, RateTrackingGains) for g in self.entries):
            raise ValueError("entries must be a non-empty list of RateTrackingGains")
        if len(self.weights) != len(self.biases) or not self.weights:
            raise ValueError(f"need as many weight matrices as bias vectors (>= 1), got {len(self.weights)} and "
                             f"{len(self.biases)}")
        self.weights = [np.asarray(w, dtype=np.float64) for w in self.weights]
        self.biases = [np.asarray(b, dtype=np.float64) for b in self.biases]
        n_in = 2
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if w.ndim != 2 or w.shape[0] != n_in or b.shape != (w.shape[1],):
                raise ValueError(f"layer {i}: weights {w.shape} and bias {b.shape} do not take {n_in} inputs")
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise ValueError(f"layer {i}: weights and biases must be finite")
            n_in = w.shape[1]
        if n_in != len(self.entries):
            raise ValueError(f"the network gives {n_in} costs for {len(self.entries)} gain sets")
        if not (math.isfinite(self.cost_scale_min) and self.cost_scale_min > 0):
            raise ValueError(f"cost_scale_min must be a positive number, got {self.cost_scale_min!r}")

    def predict_cost_min(self, l0_km: Any, lm_km: Any) -> np.ndarray:
        """``(N, K)`` predicted cost (min) of each gain set on missions ``l0_km -> lm_km`` (arrays or
        scalars, broadcast together and flattened)."""
        h = mission_features(self.scenario, l0_km, lm_km)
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = h @ w + b
            if i < len(self.weights) - 1:
                h = np.tanh(h)
        return h * self.cost_scale_min

    def choose(self, l0_km: Any, lm_km: Any) -> np.ndarray:
        """Index in :attr:`entries` of the gain set each mission flies (least predicted cost), shaped
        like the broadcast of the inputs."""
        l0, lm = np.broadcast_arrays(np.asarray(l0_km, dtype=np.float64), np.asarray(lm_km, dtype=np.float64))
        return np.argmin(self.predict_cost_min(l0, lm), axis=1).reshape(l0.shape)

    # -- saving ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "entries": [asdict(g) for g in self.entries],
                "weights": [w.tolist() for w in self.weights], "biases": [b.tolist() for b in self.biases],
                "cost_scale_min": self.cost_scale_min, "record": self.record}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "GainSelector":
        try:
            return cls(scenario=d["scenario"], entries=[RateTrackingGains(**g) for g in d["entries"]],
                       weights=[np.array(w, dtype=np.float64) for w in d["weights"]],
                       biases=[np.array(b, dtype=np.float64) for b in d["biases"]],
                       cost_scale_min=float(d.get("cost_scale_min", 100.0)), record=dict(d.get("record") or {}))
        except (KeyError, TypeError) as e:
            raise ValueError(f"not a gain selector ({type(e).__name__}: {e})") from None

    def save(self, path: str | Path) -> None:
        """Write the selector as JSON, atomically (a crash leaves the old file or the new one)."""
        from tether_env.atomic import write_text_atomic

        write_text_atomic(Path(path), json.dumps(self.to_dict()) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> "GainSelector":
        """Read a saved selector; ValueError naming the file for anything that is not one (a file
        over :data:`agents.safe_io.MAX_SELECTOR_BYTES` or nested deeper than JSON's few levels included)."""
        from agents.safe_io import MAX_SELECTOR_BYTES, read_json_limited

        try:
            d = read_json_limited(path, MAX_SELECTOR_BYTES)
        except OSError as e:
            raise ValueError(f"cannot read {path}: {e}") from None
        if not isinstance(d, dict):
            raise ValueError(f"{path}: not a gain selector (a JSON object)")
        try:
            return cls.from_dict(d)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from None


class GainSelectorPolicy(RateTrackingPolicy):
    """The rate-tracking law flying, on each mission, the gain set a :class:`GainSelector` picks.

    Args:
        env: a tether env (possibly wrapped or vectorized), an SB3 VecEnv, or its TaskParams; its
            scenario must be the selector's.
        selector: the fitted selector (or the path of a saved one).
        name: label in tables.
    """

    def __init__(self, env: Any, selector: GainSelector | str | Path, name: str = "selector"):
        if not isinstance(selector, GainSelector):
            selector = GainSelector.load(selector)
        params = find_task_params(env)
        if params.scenario != selector.scenario:
            raise ValueError(f"the selector was fitted for {selector.scenario!r} missions; the env is {params.scenario!r}")
        super().__init__(params, gains=selector.entries[0], regions=[])
        self.selector = selector
        self.name = name
        self._last: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (l0, lm, choice) of the last call

    def entries(self) -> list[RateTrackingGains]:
        return list(self.selector.entries)

    def entry_index(self, l0_km: Any, lm_km: Any) -> np.ndarray:
        # The law asks when the batch's missions change: when rows join or leave it.
        l0, lm = np.asarray(l0_km, dtype=np.float64), np.asarray(lm_km, dtype=np.float64)
        last = self._last
        if last is not None and np.array_equal(last[0], l0) and np.array_equal(last[1], lm):
            return last[2]
        idx = self._kept_choices(l0, lm)
        if idx is None:
            idx = self.selector.choose(l0, lm)
        self._last = (l0.copy(), lm.copy(), idx)
        return idx

    def _kept_choices(self, l0: np.ndarray, lm: np.ndarray) -> np.ndarray | None:
        """The last answer's choices for a batch whose every mission it answered for (rows that
        left a rollout's batch), or None. A mission's choice then stays fixed for its episode: the
        network on another batch gives costs that can differ in the last bits (BLAS), never near a
        tie (the shipped selector's two best costs differ by at least 1e-5 relative), but the
        choice is the mission's and is not asked again."""
        last = self._last
        if last is None or l0.ndim != 1 or l0.shape != lm.shape or last[0].ndim != 1:
            return None
        answered = dict(zip(zip(last[0].tolist(), last[1].tolist()), last[2].tolist()))
        try:
            return np.array([answered[k] for k in zip(l0.tolist(), lm.tolist())], dtype=last[2].dtype)
        except KeyError:  # a mission it has not answered for: ask the network on the whole batch
            return None


# ---------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------


