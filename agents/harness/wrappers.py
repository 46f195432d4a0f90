"""VecEnv wrappers of the training env."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from agents.action_map import ResidualMixer

__all__ = ["ResidualVecEnv"]


class ResidualVecEnv(VecEnvWrapper):
    """Applies a policy's action map (:class:`agents.action_map.ResidualMixer`) inside training.

    The agent sees the env observation plus the mixer's features (if any) and acts in [-1, 1];
    the wrapped env receives ``mixer.combine(obs, action)``. ``terminal_observation`` infos are
    augmented too, so bootstrapping sees what the policy sees. The observation's length is the
    wrapped env's (any number of entries) plus ``mixer.N_FEATURES`` when ``mixer.features``.
    """

    def __init__(self, venv: VecEnv, mixer: ResidualMixer):
        self.mixer = mixer
        obs_space = venv.observation_space
        if mixer.features:
            k = mixer.N_FEATURES
            obs_space = spaces.Box(
                np.concatenate([obs_space.low, np.full(k, -np.inf, np.float32)]),
                np.concatenate([obs_space.high, np.full(k, np.inf, np.float32)]),
                dtype=np.float32,
            )
        super().__init__(venv, observation_space=obs_space)
        self._obs: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        self._obs = self.venv.reset()
        return self.mixer.augment(self._obs)

    def step_async(self, actions: np.ndarray) -> None:
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        self.venv.step_async(self.mixer.combine(self._obs, actions))

    def step_wait(self) -> Any:
        obs, rew, done, infos = self.venv.step_wait()
        self._obs = obs
        for info in infos:
            if "terminal_observation" in info:
                info["terminal_observation"] = self.mixer.augment(info["terminal_observation"])
        return self.mixer.augment(obs), rew, done, infos
