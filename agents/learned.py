"""The learned-policy wrapper: an SB3 model (or its network), its observation statistics and its
action map, behind the baseline's ``predict``.

The action map is :class:`agents.action_map.ResidualMixer`, the statistics
:class:`agents.obs_stats.ObsNormalizer`; a saved run is loaded by :func:`agents.loading.load_policy`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.action_map import ResidualMixer

__all__ = ["LearnedPolicy"]


class LearnedPolicy:
    """An SB3 model plus (optional) observation statistics and action map, with the baseline's predict().

    Args:
        model: a loaded SB3 algorithm (anything with ``predict``).
        obs_norm: an :class:`ObsNormalizer` (or anything with ``normalize_obs``, e.g. a
            VecNormalize) or None when the model was trained on raw observations.
        name: label for tables and plots.
        residual: the policy's :class:`ResidualMixer`, or None.
        obs_dim: the number of env observation entries the model was trained on; the network
            gets a longer observation (an env that appends entries) cut to its first ``obs_dim``,
            while the action map (its base law, features and tension range) gets the full one.
            None: use the observation as given.
    """

    def __init__(self, model: Any, obs_norm: Any = None, name: str = "learned",
                 residual: "ResidualMixer | None" = None, obs_dim: int | None = None):
        self.model = model
        self.obs_norm = obs_norm
        self.name = name
        self.residual = residual
        self.obs_dim = obs_dim

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        full = batch  # the env's observation: the action map and base law read it whole
        if self.obs_dim is not None:
            if batch.shape[-1] < self.obs_dim:
                raise ValueError(f"observation has {batch.shape[-1]} entries; this policy needs at least {self.obs_dim}")
            batch = batch[..., : self.obs_dim]
        if self.residual is not None:
            batch = self.residual.augment(full, batch)
        if self.obs_norm is not None and getattr(self.obs_norm, "norm_obs", True):
            batch = self.obs_norm.normalize_obs(batch).astype(np.float32)
        action, state = self.model.predict(batch, state=state, episode_start=episode_start, deterministic=deterministic)
        action = np.asarray(action, dtype=np.float32).reshape(batch.shape[0], -1)
        if self.residual is not None:
            action = self.residual.combine(full, action)
        return (action[0] if single else action), state


# ---------------------------------------------------------------------------------------------
# Algorithms and saved runs
# ---------------------------------------------------------------------------------------------


