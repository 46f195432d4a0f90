"""The mission-function controller of Fujii, Uchiyama & Kokubun as a policy: the baseline."""

from __future__ import annotations

from typing import Any

import numpy as np

from tether_env.envs.core import OBS_DIM, TaskParams, state_and_mission_from_obs, tension_hat_to_action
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


#: Floor of Lambda for the laws: the clipped observation of a collapse has Lambda = 0, where the
#: laws divide by Lambda; any positive floor keeps the action finite (it is then full or zero tension).
LAMBDA_FLOOR = 1e-12


class TensionLawPolicy:
    """A policy from a tension law: subclasses give ``law(state, mission)``; this maps it to actions.

    Each observation row is read with its own mission (``tether_env.envs.core.state_and_mission_from_obs``
    on the env's family of missions), so one policy serves a batch of envs flying different missions.
    The nondimensional tension is mapped affinely onto the row's action range and clipped to
    [-1, 1], i.e. to ``[tension_min_N, tension_max_N]`` of that mission.
    """

    params: TaskParams

    def law(self, state: np.ndarray, mission: Any) -> np.ndarray:  # pragma: no cover - abstract
        """T_hat for nondimensional states ``(6, ...)`` of missions ``mission`` (TaskParams or MissionBatch)."""
        raise NotImplementedError

    def state_and_mission(self, obs: np.ndarray) -> "tuple[np.ndarray, Any]":
        """The law's input from ``(OBS_DIM,)`` or ``(N, OBS_DIM)`` observations: the nondimensional
        state ``(6, ...)`` (Lambda floored at :data:`LAMBDA_FLOOR`) and each row's mission (TaskParams
        or MissionBatch), decoded once; ``law(*state_and_mission(obs))`` is :meth:`tension_hat`."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape[-1] != OBS_DIM or obs.ndim not in (1, 2):
            raise ValueError(f"observation must have shape ({OBS_DIM},) or (N, {OBS_DIM}), got {obs.shape}")
        state, mp = state_and_mission_from_obs(obs, self.params)
        state[0] = np.maximum(state[0], LAMBDA_FLOOR)
        return state, mp

    def tension_hat(self, obs: np.ndarray) -> np.ndarray:
        """Nondimensional law tension, unclipped, for ``(OBS_DIM,)`` or ``(N, OBS_DIM)`` observations."""
        state, mp = self.state_and_mission(obs)
        return self.law(state, mp)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """SB3-style ``predict``: ``(action, state)``; actions are float32, shape ``(1,)`` or ``(N, 1)``."""
        s, mp = self.state_and_mission(observation)
        with np.errstate(over="ignore"):  # a huge law tension clips to full tension
            a = tension_hat_to_action(self.law(s, mp), mp)
        return a.astype(np.float32)[..., None], state


class MissionFunctionPolicy(TensionLawPolicy):
    """Eqs. (5)-(6) applied to the state recovered from the observation, as an action.

    The tension ``T_hat`` of the law is mapped affinely onto the env's action range and clipped to
    [-1, 1], i.e. to ``[tension_min_N, tension_max_N]`` (by default the law's negative tensions
    become 0: a tether cannot push). Each row uses its own mission's Lambda_m and tension range,
    read from the observation.

    Args:
        env: a tether env (possibly wrapped), a vector env over it, an SB3 VecEnv, or its
            :class:`TaskParams`. The gains and the family of missions are read from it.
    """

    def __init__(self, env: Any):
        self.params = find_task_params(env)

    def law(self, state: np.ndarray, mission: Any) -> np.ndarray:
        return tension_law_batch(state, mission.lam_m, self.params.gains)
