"""Learned (Stable-Baselines3) policies for tether-env: the policy wrapper, its action map and loading.

* :class:`LearnedPolicy` wraps an SB3 model (plus its observation statistics and action map)
  with the same ``predict`` as :class:`agents.MissionFunctionPolicy` (single observations or
  batches).
* :class:`ResidualMixer` is the action map of a policy trained as a residual on a law, or in units
  of the local equilibrium tension; it is part of the policy, not of the env.
* :class:`ObsNormalizer` holds VecNormalize's observation statistics, stored as ``.npz`` (a data
  format, never a pickle).
* :func:`load_learned_policy` loads a saved run (run dir, checkpoint dir or ``.zip``).

Training, evaluation and reports are in :mod:`agents.harness`; this module only reads a run.
SB3's ``model.zip`` itself contains pickled objects (cloudpickle): load models only from trusted
sources.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

import tether_env  # noqa: F401  (registers the env ids)
from tether_env.envs.core import make_params

if TYPE_CHECKING:
    from agents.gain_selector import GainSelectorPolicy

__all__ = [
    "ALGOS",
    "LearnedPolicy",
    "ObsNormalizer",
    "ResidualMixer",
    "RunFiles",
    "algo_class",
    "base_law",
    "detect_algo",
    "env_scenario",
    "find_run_files",
    "load_learned_policy",
    "load_model",
    "policy_label",
]

#: Algorithms the harness knows, by name, as ``(module, class)``.
ALGOS = {
    "ppo": ("stable_baselines3", "PPO"),
    "sac": ("stable_baselines3", "SAC"),
    "td3": ("stable_baselines3", "TD3"),
    "a2c": ("stable_baselines3", "A2C"),
    "ddpg": ("stable_baselines3", "DDPG"),
}

#: The file name of the observation statistics in a run dir (see :class:`ObsNormalizer`).
NORMALIZER_FILE = "vecnormalize.npz"
#: The pickle the project wrote before; refused on load (convert it once, see :func:`find_run_files`).
LEGACY_NORMALIZER_FILE = "vecnormalize.pkl"


def env_scenario(env_id: str) -> str:
    """``"deploy"`` or ``"retrieve"`` for a registered tether env id."""
    spec = gym.spec(env_id)
    return spec.kwargs.get("scenario", "deploy")


# ---------------------------------------------------------------------------------------------
# The action map
# ---------------------------------------------------------------------------------------------
class ResidualMixer:
    """Maps a learned action in [-1, 1] to the env's tension action, for policies trained that way.

    ``mode="residual"`` (config key ``residual_scale``): residual control on a base law (config key
    ``residual_base``, one of :data:`BASES`: the mission-function law (default),
    :class:`agents.length_rate.LengthRatePolicy` or ``agents.rate_tracking.RateTrackingPolicy``),
    ``T_hat = T_base(obs) + scale * U * a``, with the unit ``U`` (config key ``residual_units``)
    ``3 Lambda`` (``"equilibrium"``, default) or, with ``"law"``, ``max(T_base, 3 Lambda)`` where
    T_base is first clipped to the env's tension range: a residual as large as the law's applied
    tension, so that it can also cut the law's full braking (e.g. at the start of a deployment).
    ``mode="equilibrium"`` (config key ``equilibrium_scale``): tension in units of the local
    radial-equilibrium tension, ``T_hat = 3 Lambda (1 + scale * a)``, so the policy's
    resolution shrinks with the tether (at 1 km that tension is 2 N of a 1040 N range).
    ``mode="plain"``: the learned action is the env action (used with ``features`` only).

    ``finish`` (config key ``residual_finish``, a length ratio g >= 1, residual mode only): the
    residual is off, and the base law flies alone, once the tether is within a factor g of the target
    length or past it (retrieving ``l < g lm``, deploying ``l > lm / g``). The law's own finish is
    robust where a residual trained mostly on the approach can overshoot the box and hunt outside it.

    ``3 Lambda`` is the nondimensional tension that holds the tether at rest on the local vertical
    at its current length. The result is mapped to the env's action and clipped, like the
    baseline's. Every method takes the env's full observation (``OBS_DIM`` entries) and reads each
    row's own mission from it (``tether_env.envs.core.mission_params_from_obs`` on ``params``, the
    env's family of missions): Lambda, the feature scales, the base law and the tension range are
    the row's, so one mixer serves a batch of envs flying different missions.
    """

    #: Base laws a residual policy can be trained on (config key ``residual_base``), as
    #: ``(module, class)``; each is built as ``cls(params)`` and must have ``tension_hat(obs)``.
    #: ``agents.rate_tracking`` is imported only when asked for (it may be absent).
    BASE_LAWS = {
        "mission_function": ("agents.mission_function", "MissionFunctionPolicy"),
        "length_rate": ("agents.length_rate", "LengthRatePolicy"),
        "rate_tracking": ("agents.rate_tracking", "RateTrackingPolicy"),
    }
    BASES = tuple(BASE_LAWS)
    MODES = ("residual", "equilibrium", "plain")
    UNITS = ("equilibrium", "law")
    #: Extra observation features appended when ``features`` (config key ``obs_features``).
    N_FEATURES = 2

    def __init__(self, params: Any, scale: float, mode: str = "residual", features: bool = False,
                 base: str = "mission_function", units: str = "equilibrium", finish: float | None = None):
        if mode not in self.MODES:
            raise ValueError(f"mode must be one of {self.MODES}, got {mode!r}")
        self.finish = self.check_finish(finish)
        if self.finish is not None and mode != "residual":
            raise ValueError(f"residual_finish needs a residual policy (residual_scale), not mode {mode!r}")
        if units not in self.UNITS:
            raise ValueError(f"residual_units must be one of {self.UNITS}, got {units!r}")
        self.units = units
        self.base = base_law(base, params)
        self.base_name = base
        self.params = self.base.params
        self.scale = float(scale)
        self.mode = mode
        self.features = bool(features)

    @staticmethod
    def check_finish(value: Any) -> float | None:
        """``residual_finish`` as a float, or None (off); ValueError unless a finite length ratio >= 1."""
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 1:
            raise ValueError(f"residual_finish must be a finite length ratio >= 1 (or absent: off), got {value!r}")
        return float(value)

    def _mission(self, obs: np.ndarray):
        from tether_env.envs.core import mission_params_from_obs

        return mission_params_from_obs(obs, self.params)

    def feature_columns(self, raw_obs: np.ndarray) -> np.ndarray:
        """``(..., N_FEATURES)`` float32: ``ln(l/lm)/ln(max/min length)`` and ``asinh(Lambda'/Lambda)``,
        each row with its own mission."""
        obs = np.asarray(raw_obs, dtype=np.float32)
        mp = self._mission(obs)
        lam = np.maximum(obs[..., 0].astype(np.float64) * mp.lam_ref, 1e-9)
        f1 = np.log(lam / mp.lam_m) / np.log(np.maximum(mp.l0_km, mp.lm_km) / np.minimum(mp.l0_km, mp.lm_km))
        f2 = np.arcsinh(np.clip(obs[..., 2].astype(np.float64) / lam, -1e6, 1e6))
        return np.stack(np.broadcast_arrays(f1, f2), axis=-1).astype(np.float32)

    def augment(self, raw_obs: np.ndarray, net_obs: np.ndarray | None = None) -> np.ndarray:
        """The network's input: ``net_obs`` (default ``raw_obs``) plus :meth:`feature_columns` of
        ``raw_obs`` when ``features``. ``net_obs`` is the observation cut to what a model was trained
        on (:class:`LearnedPolicy`); the features always come from the full ``raw_obs``."""
        obs = np.asarray(raw_obs, dtype=np.float32)
        net = obs if net_obs is None else np.asarray(net_obs, dtype=np.float32)
        if not self.features:
            return net
        return np.concatenate([net, self.feature_columns(obs)], axis=-1)

    def combine(self, raw_obs: np.ndarray, learned_action: np.ndarray) -> np.ndarray:
        """The env action ``(..., 1)`` for the learned action at the full env observation ``raw_obs``."""
        from tether_env.envs.core import tension_hat_to_action

        obs = np.asarray(raw_obs, dtype=np.float64)
        a = np.clip(np.asarray(learned_action, dtype=np.float64).reshape(obs.shape[:-1]), -1.0, 1.0)
        if self.mode == "plain":
            return a.astype(np.float32)[..., None]
        mp = self._mission(raw_obs)
        t_eq = 3.0 * obs[..., 0] * mp.lam_ref  # 3 Lambda of each row's mission
        if self.finish is not None:
            lam = obs[..., 0] * mp.lam_ref
            finishing = np.where(mp.l0_km > mp.lm_km, lam < self.finish * mp.lam_m, lam > mp.lam_m / self.finish)
            a = np.where(finishing, 0.0, a)
        if self.mode == "residual":
            t_base = self.base.tension_hat(obs)
            if self.units == "equilibrium":
                unit = t_eq
            else:  # the law's tension as the env would apply it, so that the residual can cut it
                t_base = np.clip(t_base, mp.tension_min_hat, mp.tension_max_hat)
                unit = np.maximum(t_base, t_eq)
            t_hat = t_base + self.scale * unit * a
        else:
            t_hat = t_eq * (1.0 + self.scale * a)
        with np.errstate(over="ignore"):  # a huge law tension clips to full tension
            return tension_hat_to_action(t_hat, mp).astype(np.float32)[..., None]

    @classmethod
    def from_config(cls, params: Any, cfg: dict) -> "ResidualMixer | None":
        """The mixer a config's action-map keys ask for, or None for a plain policy."""
        feats = bool(cfg.get("obs_features"))
        if cfg.get("residual_scale"):
            return cls(params, cfg["residual_scale"], "residual", feats, cfg.get("residual_base") or "mission_function",
                       cfg.get("residual_units") or "equilibrium", cfg.get("residual_finish"))
        if cfg.get("equilibrium_scale"):
            return cls(params, cfg["equilibrium_scale"], "equilibrium", feats)
        if feats:
            return cls(params, 0.0, "plain", feats)
        return None


def base_law(name: str, env: Any):
    """The classical law ``name`` (one of :data:`ResidualMixer.BASES`) built on ``env`` (an env or
    its TaskParams); ValueError naming the law if it is unknown or its module is missing."""
    import importlib

    if name not in ResidualMixer.BASE_LAWS:
        raise ValueError(f"residual_base must be one of {ResidualMixer.BASES}, got {name!r}")
    mod, cls = ResidualMixer.BASE_LAWS[name]
    try:
        module = importlib.import_module(mod)
    except ModuleNotFoundError as e:
        if e.name != mod:
            raise
        raise ValueError(f"residual_base {name!r} needs the module {mod}, which is not available in this "
                         f"checkout; choose one of {ResidualMixer.BASES} that is") from None
    return getattr(module, cls)(env)


# ---------------------------------------------------------------------------------------------
# Observation statistics (VecNormalize) as data
# ---------------------------------------------------------------------------------------------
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
        return np.clip((obs - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon), -self.clip_obs, self.clip_obs).astype(np.float32)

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
        """Read a file written by :meth:`save`; ValueError naming the file if it is not one."""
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


# ---------------------------------------------------------------------------------------------
# The learned-policy wrapper
# ---------------------------------------------------------------------------------------------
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
def algo_class(name: str):
    """The SB3 class of an algorithm name in :data:`ALGOS`."""
    import importlib

    if name not in ALGOS:
        raise ValueError(f"unknown algorithm {name!r}; choose from {sorted(ALGOS)}")
    mod, cls = ALGOS[name]
    return getattr(importlib.import_module(mod), cls)


def _model_data(model_zip: str | os.PathLike) -> dict:
    """The JSON ``data`` entry of an SB3 zip; ValueError naming the file for anything else."""
    try:
        with zipfile.ZipFile(model_zip) as zf:
            raw = zf.read("data")
        data = json.loads(raw.decode())
    except (zipfile.BadZipFile, KeyError, UnicodeDecodeError, json.JSONDecodeError, OSError, EOFError) as e:
        raise ValueError(f"{model_zip} is not a Stable-Baselines3 model zip: {type(e).__name__}: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{model_zip} is not a Stable-Baselines3 model zip: its 'data' entry is not a JSON object")
    return data


def detect_algo(model_zip: str | os.PathLike) -> str:
    """The algorithm of a saved SB3 ``.zip`` (from its stored policy class module); ``"selector"``
    for a gain selector's ``selector.json``."""
    if Path(model_zip).name == SELECTOR_MODEL_FILE:
        return SELECTOR_ALGO
    data = _model_data(model_zip)
    pc = data.get("policy_class")
    module = str(pc.get("__module__", "")) if isinstance(pc, dict) else ""
    for name in ("sac", "td3", "ddpg"):
        if f".{name}." in module:
            return "ddpg" if name == "td3" and data.get("policy_delay") == 1 and data.get("target_policy_noise") == 0.0 else name
    if "clip_range" in data or "n_epochs" in data:
        return "ppo"
    if "normalize_advantage" in data or "rms_prop_eps" in str(data.get("policy_kwargs", "")):
        return "a2c"
    raise ValueError(f"cannot tell the algorithm of {model_zip} (policy module {module!r}); pass --algo")


def load_model(model_zip: str | os.PathLike, algo: str, **kwargs: Any):
    """``algo_class(algo).load(model_zip, **kwargs)``; a corrupt file raises ValueError naming it."""
    cls = algo_class(algo)
    _model_data(model_zip)  # a clear error for a zip that is not a model at all
    try:
        return cls.load(str(model_zip), **kwargs)
    except Exception as e:  # noqa: BLE001 - SB3/torch raise many types for a damaged zip
        raise ValueError(f"cannot load {algo} model {model_zip}: {type(e).__name__}: {e}") from None


@dataclass
class RunFiles:
    """Where a saved run's pieces are; any but ``model`` may be None."""

    model: Path
    vecnormalize: Path | None = None
    replay_buffer: Path | None = None
    config: Path | None = None
    #: A ``vecnormalize.pkl`` found where no ``.npz`` is (refused on load; convert it).
    legacy_vecnormalize: Path | None = None


def _visible(p: Path) -> bool:
    # Atomic-write temp files and temp checkpoint dirs start with "." and are never a run's pieces.
    return not p.name.startswith(".")


def find_run_files(path: str | os.PathLike) -> RunFiles:
    """Locate a model zip and its companions from a run directory, a checkpoint directory or a ``.zip``.

    In a directory: ``model.zip``, else ``checkpoint/model.zip`` (or ``.checkpoint.old/``), else a learned
    gain selector's ``selector.json``, else the single visible ``*.zip`` (hidden files, such as
    atomic-write temp files, are ignored). Companions are looked
    for next to the zip as ``vecnormalize.npz`` / ``replay_buffer.pkl`` / ``config.yaml`` or as
    ``<stem>_vecnormalize.npz`` etc.; a checkpoint directory's ``../config.yaml`` is used too.
    """
    p = Path(path)
    if p.is_dir():
        # ".checkpoint.old" is complete when a kill hit the checkpoint swap (agents.harness.rundir).
        for cand in (p / "model.zip", p / "checkpoint" / "model.zip", p / ".checkpoint.old" / "model.zip",
                     p / SELECTOR_MODEL_FILE):
            if cand.is_file():
                p = cand
                break
        else:
            zips = sorted(z for z in p.glob("*.zip") if _visible(z) and z.is_file())
            if len(zips) != 1:
                found = ", ".join(z.name for z in zips) or "none"
                raise FileNotFoundError(f"no model.zip (or single .zip) in {path}; .zip files found: {found}")
            p = zips[0]
    elif not p.is_file():
        if p.with_suffix(".zip").is_file():
            p = p.with_suffix(".zip")
        else:
            raise FileNotFoundError(f"model not found: {path}")
    d, stem = p.parent, p.stem

    def first(*names):
        for n in names:
            c = d / n
            if c.is_file():
                return c
        return None

    npz = first(f"{stem}_{NORMALIZER_FILE}", NORMALIZER_FILE)
    return RunFiles(
        model=p,
        vecnormalize=npz,
        replay_buffer=first(f"{stem}_replay_buffer.pkl", "replay_buffer.pkl"),
        config=first(f"{stem}_config.yaml", "config.yaml", "../config.yaml"),
        legacy_vecnormalize=None if npz else first(f"{stem}_{LEGACY_NORMALIZER_FILE}", LEGACY_NORMALIZER_FILE),
    )


def refuse_legacy_pickle(files: RunFiles) -> None:
    """ValueError with the conversion command when a run has only the old pickled statistics."""
    if files.vecnormalize is None and files.legacy_vecnormalize is not None:
        raise ValueError(
            f"{files.legacy_vecnormalize} is a pickle, which is not loaded (unpickling can run code). If you "
            f"made it yourself, convert it once with: python -m agents.harness.rundir --convert-pickle "
            f"{files.legacy_vecnormalize}"
        )


def read_config(path: Path | None) -> dict[str, Any]:
    """A saved ``config.yaml`` as a dict ({} for None); ValueError naming the file if it is not a mapping."""
    if path is None:
        return {}
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text())
    except (yaml.YAMLError, OSError, UnicodeDecodeError) as e:
        raise ValueError(f"cannot read {path}: {e}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{path} must be a mapping of config keys, got {type(data).__name__}")
    return data


def model_obs_dim(model: Any, residual: "ResidualMixer | None") -> int | None:
    """The env observation entries a model was trained on (its input less the mixer's features)."""
    shape = getattr(getattr(model, "observation_space", None), "shape", None)
    if not shape:
        return None
    return int(shape[0]) - (ResidualMixer.N_FEATURES if residual is not None and residual.features else 0)


def load_learned_policy(
    path: str | os.PathLike,
    algo: str | None = None,
    name: str | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    device: str = "cpu",
) -> "LearnedPolicy | GainSelectorPolicy":
    """Load a saved model (+ observation statistics and config found beside it) as a :class:`LearnedPolicy`.

    A model with an action map (``residual_scale``, ``equilibrium_scale`` or ``obs_features`` in
    its ``config.yaml``) needs the env it will run in (``env_id``, ``env_kwargs``; default: the
    saved config's ``env_id`` and ``eval_env_kwargs``) for the law's gains and tension range.
    A gain selector's run (``selector.json``) loads as an
    :class:`agents.gain_selector.GainSelectorPolicy` (the same ``predict``).
    Bad or corrupt files raise ValueError naming the file.
    """
    files = find_run_files(path)
    refuse_legacy_pickle(files)
    cfg = read_config(files.config)
    algo = algo or cfg.get("algo") or detect_algo(files.model)
    if algo == SELECTOR_ALGO or files.model.name == SELECTOR_MODEL_FILE:
        from agents.gain_selector import GainSelector, GainSelectorPolicy

        sel = GainSelector.load(files.model)
        kw = env_kwargs if env_kwargs is not None else (cfg.get("eval_env_kwargs") or {})
        params = make_params(sel.scenario, **{k: v for k, v in kw.items() if k != "render_mode"})
        if env_id is not None and env_scenario(env_id) != sel.scenario:
            raise ValueError(f"{files.model} is a gain selector for {sel.scenario!r} missions, not for {env_id}")
        return GainSelectorPolicy(params, sel, name=name or SELECTOR_ALGO)
    model = load_model(files.model, algo, device=device)
    norm = ObsNormalizer.load(files.vecnormalize) if files.vecnormalize else None
    residual = None
    if cfg.get("residual_scale") or cfg.get("equilibrium_scale") or cfg.get("obs_features"):
        eid = env_id or cfg.get("env_id")
        if eid is None:
            raise ValueError(f"{files.config} has an action map but no env_id; pass env_id")
        kw = env_kwargs if env_kwargs is not None else (cfg.get("eval_env_kwargs") or {})
        params = make_params(env_scenario(eid), **{k: v for k, v in kw.items() if k != "render_mode"})
        residual = ResidualMixer.from_config(params, cfg)
    obs_dim = cfg.get("obs_dim") or model_obs_dim(model, residual)
    return LearnedPolicy(model, norm, name=name or policy_label(cfg, algo), residual=residual, obs_dim=obs_dim)


#: The config record of a run whose output layer was fine-tuned by :mod:`agents.harness.es`.
ES_RECORD_KEY = "es_finetuned"
#: The config record of a learned gain selector (:mod:`agents.harness.selector`).
SELECTOR_RECORD_KEY = "selector_fit"
#: The algorithm name of a learned gain selector (not an SB3 algorithm; :mod:`agents.gain_selector`).
SELECTOR_ALGO = "selector"
#: Its model file in a run dir (what :meth:`agents.gain_selector.GainSelector.save` writes there).
SELECTOR_MODEL_FILE = "selector.json"


def policy_label(cfg: dict[str, Any], algo: str) -> str:
    """A saved policy's name in tables: its algorithm, ``<algo>_es`` after ES fine-tuning."""
    return f"{algo}_es" if isinstance(cfg.get(ES_RECORD_KEY), dict) else algo
