"""Stable-Baselines3 ``VecEnv`` over the batched tether core (no per-env Python env objects).

``tether_env.sb3.make_vec_env("TetherDeploy-v0", n_envs=8, seed=0)`` gives a
:class:`TetherSB3VecEnv` that behaves like
``DummyVecEnv([lambda: Monitor(gym.make("TetherDeploy-v0")) for _ in range(8)])`` seeded the same
way (SB3's ``make_vec_env(..., seed=0)``): same observations, rewards, dones and infos, to rounding,
but one numpy step advances all envs.

SB3 semantics: ``step`` resets an env in the same call its episode ends, returning the new
episode's first observation; the info of that step carries ``"terminal_observation"`` (the last
observation of the finished episode), ``"TimeLimit.truncated"`` (truncated and not terminated),
``"is_success"`` and ``"episode" = {"r", "l", "t"}`` as SB3's ``Monitor`` writes them (return rounded
to 6 decimals, length, and seconds since the VecEnv was made), so ``ep_info_buffer`` and
``EvalCallback`` work. Every TetherEnv info key is in each env's info dict.

This module imports Stable-Baselines3; the rest of ``tether_env`` does not need it.
"""

from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError as e:  # pragma: no cover - exercised only without SB3
    raise ImportError(
        "tether_env.sb3 needs stable-baselines3; from a clone, install the training extra: pip install -e '.[train]'"
    ) from e

from gymnasium import spaces

from tether_env.envs import core
from tether_env.envs.core import TaskParams, make_params
from tether_env.envs.tether_vector import TetherBatch, check_actions, check_num_envs

__all__ = ["TetherSB3VecEnv", "make_vec_env"]

_OUR_ENTRY_POINTS = ("tether_env.envs.tether:TetherEnv",)


class TetherSB3VecEnv(VecEnv):
    """``num_envs`` tethers as an SB3 ``VecEnv`` (see the module docstring).

    Args:
        num_envs: number of envs.
        scenario: ``"deploy"`` or ``"retrieve"``.
        max_episode_steps: Gymnasium ``TimeLimit``'s limit, as ``gymnasium.make`` would apply it
            (``make_vec_env`` passes the registration's value); None for the task's own limit.
        render_mode: None or ``"rgb_array"`` (``get_images`` / ``render``).
        **kwargs: TetherEnv's keyword arguments (``tether_env.envs.core.make_params``).
    """

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str = "deploy",
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.params: TaskParams = make_params(scenario, **kwargs)
        n = check_num_envs(num_envs)
        self.batch = TetherBatch(self.params, n, max_episode_steps)
        self.max_episode_steps = self.batch.max_episode_steps
        self._env_render_mode = render_mode
        self._renderer = None
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        super().__init__(n, core.observation_space(), self.single_action_space)
        self._actions: np.ndarray | None = None
        self._ep_return = np.zeros(n)
        self._ep_len = np.zeros(n, dtype=np.int64)
        self._t_start = time.time()
        self._needs_reset = True

    @property
    def tether_params(self) -> TaskParams:
        return self.params

    # -- VecEnv API ----------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        n = self.num_envs
        b = self.batch
        idx = list(range(n))
        b.seed_envs(idx, self._seeds)
        b.reset_envs(np.arange(n), [self._ranges(opt) for opt in self._options],
                     [(opt or {}).get("mission") for opt in self._options])
        self._reset_seeds()
        self._reset_options()
        self._ep_return[:] = 0.0
        self._ep_len[:] = 0
        self._needs_reset = False
        self.reset_infos = self._info_dicts(b.info_arrays())
        return b.obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        if self._actions is None:
            raise RuntimeError("call step_async(actions) before step_wait()")
        a = check_actions(self._actions, self.num_envs)
        self._actions = None
        b = self.batch
        reward, terminated, truncated = b.step(a)
        done = terminated | truncated
        self._ep_return += reward
        self._ep_len += 1
        arrays = b.info_arrays()
        arrays["TimeLimit.truncated"] = truncated & ~terminated
        infos = self._info_dicts(arrays)
        obs = b.obs.copy()
        if done.any():
            idx = np.flatnonzero(done)
            t = round(time.time() - self._t_start, 6)
            for i in idx.tolist():
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["episode"] = {"r": round(float(self._ep_return[i]), 6), "l": int(self._ep_len[i]), "t": t}
            b.reset_envs(idx)
            obs[idx] = b.obs[idx]
            self._ep_return[idx] = 0.0
            self._ep_len[idx] = 0
            for i, info in zip(idx.tolist(), self._info_dicts(b.info_arrays(idx))):
                self.reset_infos[i] = info
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """As SB3: env ``i`` gets ``seed + i`` at the next ``reset()`` (a random base if None)."""
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise ValueError(f"seed must be an int or None, got {seed!r}")
        return super().seed(None if seed is None else int(seed))

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        idx = list(self._get_indices(indices))
        if attr_name in ("tether_params", "params"):
            return [self.params] * len(idx)
        if attr_name == "mission_params":
            return [self.batch.mission_list[i] for i in idx]
        if attr_name == "render_mode":
            return [self._env_render_mode] * len(idx)
        if attr_name == "np_random":
            return [self._rng(i) for i in idx]
        if attr_name == "np_random_seed":
            return [self.batch.seeds[i] for i in idx]
        if attr_name == "action_space":
            return [self.single_action_space] * len(idx)
        if attr_name == "observation_space":
            return [self.observation_space] * len(idx)
        if attr_name in ("max_episode_steps", "num_envs"):
            return [getattr(self, attr_name)] * len(idx)
        raise AttributeError(f"tether envs have no attribute {attr_name!r} exposed through get_attr")

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        if attr_name != "np_random":
            raise ValueError(
                f"cannot set {attr_name!r}: the envs of a TetherSB3VecEnv share one frozen task; only "
                "'np_random' (a numpy Generator) can be set per env. Build a new VecEnv for other parameters."
            )
        if not isinstance(value, np.random.Generator):
            raise ValueError(f"np_random must be a numpy Generator, got {value!r}")
        for i in self._get_indices(indices):
            self.batch.rngs[i] = value
            self.batch.seeds[i] = None

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        idx = list(self._get_indices(indices))
        if method_name == "get_wrapper_attr":
            return self.get_attr(*method_args, indices=idx, **method_kwargs)
        if method_name == "has_wrapper_attr":
            return [self.has_attr(*method_args)] * len(idx)
        if method_name == "render":
            return list(self._frames(idx))
        if method_name == "reset":
            return self._reset_some(idx, **method_kwargs)
        raise ValueError(
            f"env_method({method_name!r}) is not supported; TetherSB3VecEnv supports 'reset', 'render', "
            "'get_wrapper_attr' and 'has_wrapper_attr'"
        )

    def env_is_wrapped(self, wrapper_class: type, indices=None) -> list[bool]:
        """True for SB3's ``Monitor`` (the episode statistics are built in) and for Gymnasium's
        ``TimeLimit`` when ``max_episode_steps`` is set; False otherwise."""
        from gymnasium.wrappers import TimeLimit
        from stable_baselines3.common.monitor import Monitor

        wrapped = wrapper_class is Monitor or (wrapper_class is TimeLimit and self.max_episode_steps is not None)
        return [bool(wrapped)] * len(list(self._get_indices(indices)))

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self._env_render_mode != "rgb_array":
            return [None] * self.num_envs
        return self._frames(range(self.num_envs))

    # -- helpers -------------------------------------------------------------------------------
    def _rng(self, i: int) -> np.random.Generator:
        if self.batch.rngs[i] is None:
            self.batch.seed_envs([i], [None])
        return self.batch.rngs[i]

    def _ranges(self, options: dict | None):
        if options and "randomize" in options:
            return core.validate_randomize({**self.params.randomize, **options["randomize"]})
        return self.params.randomize

    def _reset_some(self, idx: list[int], seed: int | None = None, options: dict | None = None):
        b = self.batch
        if seed is not None:
            b.seed_envs(idx, [int(seed)] * len(idx))
        b.reset_envs(idx, self._ranges(options), (options or {}).get("mission"))
        self._ep_return[idx] = 0.0
        self._ep_len[idx] = 0
        infos = self._info_dicts(b.info_arrays(np.asarray(idx, dtype=np.int64)))
        return [(b.obs[i].copy(), info) for i, info in zip(idx, infos)]

    def _frames(self, idx) -> list[np.ndarray]:
        from tether_env.render import TetherRenderer

        b, dt = self.batch, self.params.control_interval_min
        frames = []
        for i in idx:
            if self._renderer is None or self._renderer.params is not b.mission_list[i]:
                if self._renderer is not None:
                    self._renderer.close()
                self._renderer = TetherRenderer(b.mission_list[i], human=False)
            frames.append(np.array(self._renderer.draw(tuple(b.state[:, i]), b.steps[i] * dt, b.tension_N[i])))
        return frames

    @staticmethod
    def _info_dicts(arrays: dict[str, np.ndarray]) -> list[dict[str, Any]]:
        # Columns to Python scalars once, then one dict per env (plain floats/bools/str, as TetherEnv).
        keys = list(arrays)
        cols = [arrays[k].tolist() for k in keys]
        return [dict(zip(keys, row)) for row in zip(*cols)]


#: Arguments of SB3's make_vec_env that build per-env wrappers or processes; this VecEnv has none.
_SB3_ONLY_ARGS = ("start_index", "monitor_dir", "wrapper_class", "vec_env_cls", "vec_env_kwargs",
                  "monitor_kwargs", "wrapper_kwargs")


def make_vec_env(
    env_id: str,
    n_envs: int = 1,
    seed: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    **kwargs: Any,
) -> TetherSB3VecEnv:
    """An SB3 VecEnv of ``n_envs`` tether envs, like SB3's
    ``make_vec_env(env_id, n_envs, seed, env_kwargs=...)``.

    ``env_id`` is a registered tether env (``"TetherDeploy-v0"``, ``"TetherRetrieve-v0"``, or with
    the ``"tether_env:"`` module prefix); the registration's scenario and ``max_episode_steps`` apply
    unless the env kwargs override them. The env kwargs come as ``env_kwargs={...}`` (SB3's form)
    or as keyword arguments (``make_vec_env(id, 4, l0_km=2.0)``), not both at once. ``seed``: env
    ``i`` is seeded with ``seed + i`` at the first reset (None: fresh entropy).
    """
    import gymnasium as gym

    import tether_env  # noqa: F401  (registers the envs)

    if env_kwargs is not None and not isinstance(env_kwargs, dict):
        raise ValueError(f"env_kwargs must be a dict of env keyword arguments or None, got {env_kwargs!r}")
    if env_kwargs is not None and kwargs:
        raise ValueError(
            f"give the env kwargs either as env_kwargs={{...}} or as keyword arguments, not both; got "
            f"env_kwargs={env_kwargs!r} and {kwargs!r}"
        )
    sb3_only = sorted(set(kwargs) & set(_SB3_ONLY_ARGS))
    if sb3_only:
        raise ValueError(
            f"{sb3_only} of SB3's make_vec_env are not supported: the tether VecEnv has built-in Monitor "
            "statistics and no per-env wrappers; use stable_baselines3.common.env_util.make_vec_env for those"
        )
    env_kwargs = kwargs if env_kwargs is None else env_kwargs
    if not isinstance(env_id, str):
        raise ValueError(f"env_id must be a registered tether env id (str), got {env_id!r}")
    name = env_id.split(":", 1)[-1]
    try:
        spec = gym.spec(name)
    except gym.error.Error:
        raise ValueError(f"unknown env id {env_id!r}; tether envs are TetherDeploy-v0 and TetherRetrieve-v0") from None
    if spec.entry_point not in _OUR_ENTRY_POINTS:
        raise ValueError(
            f"{env_id!r} is not a tether env (entry point {spec.entry_point!r}); use "
            "stable_baselines3.common.env_util.make_vec_env for other envs"
        )
    kwargs = {**spec.kwargs, **env_kwargs}
    # The registration sets no step limit (the env truncates at max_time_min); an explicit one applies.
    kwargs.setdefault("max_episode_steps", spec.max_episode_steps)
    venv = TetherSB3VecEnv(num_envs=n_envs, **kwargs)
    if seed is not None:
        venv.seed(seed)
    return venv
