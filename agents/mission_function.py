"""The mission-function controller of Fujii, Uchiyama & Kokubun as a policy: the baseline."""

from __future__ import annotations

from typing import Any

import numpy as np

from tether_env.envs.core import OBS_DIM, TaskParams, state_from_obs, tension_hat_to_action
from tether_env.mission import tension_law_batch

__all__ = ["MissionFunctionPolicy", "TensionLawPolicy", "find_task_params"]


def find_task_params(env: Any) -> TaskParams:
    """The :class:`TaskParams` of a tether env, through Gymnasium wrappers, vector envs or SB3 VecEnvs."""
    if isinstance(env, TaskParams):
        return env
    for getter in (
        lambda e: e.get_wrapper_attr("tether_params"),  # gymnasium.Wrapper / Env
        lambda e: e.tether_params,  # our vector env
        lambda e: e.get_attr("tether_params")[0],  # SB3 VecEnv
        lambda e: e.unwrapped.tether_params,
    ):
        try:
            p = getter(env)
        except Exception:  # noqa: BLE001 - try the next way in
            continue
        if isinstance(p, TaskParams):
            return p
    raise ValueError(f"cannot find tether task parameters on {env!r}; pass a tether_env environment")


class TensionLawPolicy:
    """A policy from a tension law: subclasses give ``tension_hat(obs)``; this maps it to actions.

    The nondimensional tension is mapped affinely onto the env's action range and clipped to
    [-1, 1], i.e. to ``[tension_min_N, tension_max_N]``.
    """

    params: TaskParams

    def tension_hat(self, obs: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """SB3-style ``predict``: ``(action, state)``; actions are float32, shape ``(1,)`` or ``(N, 1)``."""
        obs = np.asarray(observation, dtype=np.float64)
        if obs.shape[-1] != OBS_DIM or obs.ndim not in (1, 2):
            raise ValueError(f"observation must have shape ({OBS_DIM},) or (N, {OBS_DIM}), got {obs.shape}")
        a = tension_hat_to_action(self.tension_hat(obs), self.params)
        return a.astype(np.float32)[..., None], state


class MissionFunctionPolicy(TensionLawPolicy):
    """Eqs. (5)-(6) applied to the state recovered from the observation, as an action.

    The tension ``T_hat`` of the law is mapped affinely onto the env's action range and clipped to
    [-1, 1], i.e. to ``[tension_min_N, tension_max_N]`` (by default the law's negative tensions
    become 0: a tether cannot push).

    Args:
        env: a tether env (possibly wrapped), a vector env over it, an SB3 VecEnv, or its
            :class:`TaskParams`. The gains, mission length and tension bounds are read from it.
    """

    def __init__(self, env: Any):
        self.params = find_task_params(env)

    def tension_hat(self, obs: np.ndarray) -> np.ndarray:
        """Nondimensional law tension, unclipped, for ``(OBS_DIM,)`` or ``(N, OBS_DIM)`` observations."""
        p = self.params
        state = state_from_obs(obs, p)
        return tension_law_batch(state.reshape(6, -1), p.lam_m, p.gains).reshape(state.shape[1:])
