"""The mission-function controller of Fujii, Uchiyama & Kokubun as a policy: the baseline."""

from __future__ import annotations

from typing import Any

import numpy as np

from tether_env.envs.core import (
    MISSION_FIELDS,
    OBS_DIM,
    MissionBatch,
    TaskParams,
    state_and_mission_from_obs,
    tension_hat_to_action,
)
from tether_env.mission import tension_law_batch

__all__ = ["MissionFunctionPolicy", "RowMissions", "TensionLawPolicy", "find_task_params", "frozen_mission",
           "state_from_obs_rows"]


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


def frozen_mission(mission: Any) -> bool:
    """Whether ``mission`` cannot change in place, so that a cache may key on its identity: a
    TaskParams (a frozen dataclass) or a MissionBatch whose field arrays are read-only
    (``MissionBatch.freeze``, as decoded batches are). A cache must hold the mission itself, so that
    its identity cannot pass to another object."""
    if isinstance(mission, TaskParams):
        return True
    if isinstance(mission, MissionBatch):
        return not any(getattr(mission, k).flags.writeable for k in MISSION_FIELDS)
    return False


def _row_keys(obs: np.ndarray) -> np.ndarray:
    """One uint64 a row: the bits of its float32 ``ln l0, ln lm`` entries, which the decoder reads."""
    return obs[:, OBS_DIM - 2:].astype(np.float32).view(np.uint64)[:, 0]


class RowMissions:
    """A batch of decoded missions by row, so that a batch of some of its rows takes them.

    A rollout's batch loses the rows of the episodes that end; each such step decodes its missions
    again (``mission_params_from_obs`` keeps only its last batch, by the whole batch's entries),
    about half a millisecond of array arithmetic for a few hundred rows. A row's decoded mission is
    a function of its two float32 entries alone (``MissionBatch.from_lengths`` is elementwise), so
    the rows of an earlier decode serve it: ``lookup`` gives this batch itself for the same entries
    (the same object, which the laws' caches key on), a frozen ``take`` of its rows when every row's
    entries are among its rows', and None (decode) otherwise, or when all rows fly one mission (the
    decoder then gives a TaskParams).
    """

    def __init__(self, obs: np.ndarray, mission: MissionBatch):
        self._set(_row_keys(obs), mission)

    def _set(self, keys: np.ndarray, mission: MissionBatch) -> None:
        self.keys, self.mission = keys, mission
        self.order = np.argsort(keys, kind="stable")
        self.sorted_keys = keys[self.order]

    def lookup(self, obs: np.ndarray) -> MissionBatch | None:
        """The missions of ``(N, OBS_DIM)`` (finite) observations from the kept rows, or None."""
        keys = _row_keys(obs)
        if keys.shape == self.keys.shape and np.array_equal(keys, self.keys):
            return self.mission
        if keys.size == 0 or (keys == keys[0]).all():
            return None
        pos = np.minimum(np.searchsorted(self.sorted_keys, keys), self.sorted_keys.size - 1)
        if not np.array_equal(self.sorted_keys[pos], keys):
            return None
        sub = self.mission.take(self.order[pos]).freeze()
        self._set(keys, sub)
        return sub


def state_from_obs_rows(obs: np.ndarray, mission: MissionBatch) -> np.ndarray:
    """``tether_env.envs.core.state_and_mission_from_obs``'s state of finite ``(N, OBS_DIM)`` float64
    observations whose missions are ``mission`` (decoded already): the same operations on the same
    strided rows (``obs.T`` is its ``moveaxis``), so the same bits (tests/test_learned_speed.py)."""
    o = obs.T
    if (o[0] < 0).any():
        raise ValueError(f"observation[0] = l / max(l0, lm) must be >= 0 (a tether length), got {o[0].min()}")
    return np.stack([o[0] * mission.lam_ref, o[2], np.arctan2(o[3], o[4]), np.sinh(o[5]), o[6], np.sinh(o[7])])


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
        memo: RowMissions | None = getattr(self, "_row_missions", None)
        if memo is not None and obs.ndim == 2:
            if not np.isfinite(obs).all():
                raise ValueError("observation must be finite")  # state_and_mission_from_obs's check
            mp = memo.lookup(obs)
            if mp is not None:
                state = state_from_obs_rows(obs, mp)
                state[0] = np.maximum(state[0], LAMBDA_FLOOR)
                return state, mp
        state, mp = state_and_mission_from_obs(obs, self.params)
        if obs.ndim == 2 and isinstance(mp, MissionBatch):
            self._row_missions = RowMissions(obs, mp)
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
