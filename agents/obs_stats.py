"""Observation statistics (VecNormalize's) as data: stored as ``.npz``, never as a pickle."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from tether_env.envs.core import clip_array

#: The file name of the observation statistics in a run dir (see :class:`ObsNormalizer`).
NORMALIZER_FILE = "vecnormalize.npz"


#: The pickle the project wrote before; refused on load (convert it once, see :func:`find_run_files`).
LEGACY_NORMALIZER_FILE = "vecnormalize.pkl"


@dataclass
class ObsNormalizer:
    """VecNormalize's statistics, for ``normalize_obs`` without a venv and for resuming training.

    Stored as ``.npz`` (:meth:`save` / :meth:`load`, ``allow_pickle=False``). ``normalize_obs``
    is SB3's formula: ``clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)`` as float32.
    """

    obs_mean: np.ndarray
    obs_var: np.ndarray
    obs_count: float
    ret_mean: float = 0.0
    ret_var: float = 1.0
    ret_count: float = 1e-4
    clip_obs: float = 10.0
    clip_reward: float = 10.0
    gamma: float = 0.99
    epsilon: float = 1e-8
    norm_obs: bool = True
    norm_reward: bool = True

    FORMAT = "tether-env-vecnormalize-1"

    @classmethod
    def from_vecnormalize(cls, vn: Any) -> "ObsNormalizer":
        """The statistics of a ``stable_baselines3`` VecNormalize (Box observations)."""
        return cls(
            obs_mean=np.array(vn.obs_rms.mean, dtype=np.float64), obs_var=np.array(vn.obs_rms.var, dtype=np.float64),
            obs_count=float(vn.obs_rms.count), ret_mean=float(np.asarray(vn.ret_rms.mean)),
            ret_var=float(np.asarray(vn.ret_rms.var)), ret_count=float(vn.ret_rms.count),
            clip_obs=float(vn.clip_obs), clip_reward=float(vn.clip_reward), gamma=float(vn.gamma),
            epsilon=float(vn.epsilon), norm_obs=bool(vn.norm_obs), norm_reward=bool(vn.norm_reward),
        )

    def apply_to(self, vn: Any) -> None:
        """Copy the statistics into a freshly made VecNormalize (to resume training)."""
        if tuple(vn.obs_rms.mean.shape) != self.obs_mean.shape:
            raise ValueError(
                f"saved observation statistics have shape {self.obs_mean.shape}, the env's observation "
                f"{tuple(vn.obs_rms.mean.shape)}"
            )
        vn.obs_rms.mean = self.obs_mean.copy()
        vn.obs_rms.var = self.obs_var.copy()
        vn.obs_rms.count = self.obs_count
        vn.ret_rms.mean = np.float64(self.ret_mean)
        vn.ret_rms.var = np.float64(self.ret_var)
        vn.ret_rms.count = self.ret_count
        vn.clip_obs, vn.clip_reward, vn.gamma, vn.epsilon = self.clip_obs, self.clip_reward, self.gamma, self.epsilon
        vn.norm_obs, vn.norm_reward = self.norm_obs, self.norm_reward

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        if not self.norm_obs:
            return np.asarray(obs)
        return clip_array((obs - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon), -self.clip_obs, self.clip_obs).astype(np.float32)

    def save(self, path: str | os.PathLike) -> None:
        """Write ``path`` (``.npz``; numpy adds the suffix if it is missing, so pass it)."""
        with open(path, "wb") as f:
            np.savez(
                f, format=np.array(self.FORMAT), obs_mean=self.obs_mean, obs_var=self.obs_var,
                **{k: np.array(getattr(self, k)) for k in (
                    "obs_count", "ret_mean", "ret_var", "ret_count", "clip_obs", "clip_reward", "gamma", "epsilon",
                    "norm_obs", "norm_reward")},
            )

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ObsNormalizer":
        """Read a file written by :meth:`save`; ValueError naming the file if it is not one (or if it
        is not a regular file, or its entries inflate to more than ``agents.safe_io.MAX_NORMALIZER_BYTES``)."""
        from agents.safe_io import MAX_NORMALIZER_BYTES, check_zip_size

        if not os.path.isfile(path):
            raise ValueError(f"{path} is not a regular file")
        check_zip_size(path, MAX_NORMALIZER_BYTES, f"an observation-statistics file ({NORMALIZER_FILE})")
        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["format"]) != cls.FORMAT:
                    raise ValueError(f"format {str(z['format'])!r}, expected {cls.FORMAT!r}")
                d = {k: z[k] for k in z.files if k != "format"}
            mean, var = np.asarray(d.pop("obs_mean"), np.float64), np.asarray(d.pop("obs_var"), np.float64)
            scalars = {k: float(v) for k, v in d.items() if k not in ("norm_obs", "norm_reward")}
            out = cls(obs_mean=mean, obs_var=var, norm_obs=bool(d["norm_obs"]), norm_reward=bool(d["norm_reward"]), **scalars)
        except Exception as e:  # noqa: BLE001 - any malformed file becomes one clear error
            raise ValueError(f"{path} is not a valid observation-statistics file ({NORMALIZER_FILE}): {e}") from None
        if mean.ndim != 1 or var.shape != mean.shape or not (np.isfinite(mean).all() and np.isfinite(var).all()) or (var < 0).any():
            raise ValueError(f"{path}: obs_mean/obs_var must be finite 1-D arrays of one shape with var >= 0")
        return out

    @classmethod
    def from_trusted_pickle(cls, path: str | os.PathLike) -> "ObsNormalizer":
        """Convert a ``vecnormalize.pkl`` written by ``VecNormalize.save``. This unpickles the
        file, which can run code: use it only on files you made yourself."""
        import pickle

        with open(path, "rb") as f:
            return cls.from_vecnormalize(pickle.load(f))  # noqa: S301 - explicit, trusted-only conversion
