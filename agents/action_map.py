"""The action map of a learned policy: a residual on a classical law, or actions in units of the local
equilibrium tension. It is part of the policy, not of the env."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tether_env.envs.core import clip_array


@dataclass(frozen=True)
class DecodedObs:
    """One observation batch decoded once for a mixer (:meth:`ResidualMixer.decode`), so that
    :meth:`~ResidualMixer.augment` and :meth:`~ResidualMixer.combine` of one ``predict`` share it.

    Attributes:
        obs: the full env observation as float64, ``(..., OBS_DIM)``.
        mission: each row's mission (``tether_env.envs.core.mission_params_from_obs``); None for a
            plain mixer without features, which reads none.
        base_state: the base law's nondimensional state ``(6, ...)`` (its
            ``state_and_mission``), for a residual on a law that has one; else None.
    """

    obs: np.ndarray
    mission: Any
    base_state: np.ndarray | None = None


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
                 base: str = "mission_function", units: str = "equilibrium", finish: float | None = None,
                 base_gains: dict | None = None):
        if mode not in self.MODES:
            raise ValueError(f"mode must be one of {self.MODES}, got {mode!r}")
        self.finish = self.check_finish(finish)
        if self.finish is not None and mode != "residual":
            raise ValueError(f"residual_finish needs a residual policy (residual_scale), not mode {mode!r}")
        if units not in self.UNITS:
            raise ValueError(f"residual_units must be one of {self.UNITS}, got {units!r}")
        self.units = units
        self.base = base_law(base, params, base_gains)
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

    def decode(self, raw_obs: np.ndarray) -> DecodedObs:
        """``raw_obs`` decoded once (the missions, and the base law's state for a residual), for
        ``decoded=`` of :meth:`augment` and :meth:`combine` on the same observation: a policy step
        then decodes its missions once instead of three times."""
        from tether_env.envs.core import OBS_DIM

        obs = np.asarray(raw_obs, dtype=np.float64)
        if self.mode == "plain" and not self.features:  # neither reads a mission
            return DecodedObs(obs, None)
        if obs.shape[-1] != OBS_DIM:
            self._mission(obs)  # raises: the mission decoder names a short observation, as before the law's state
        if self.mode == "residual" and hasattr(self.base, "state_and_mission"):
            state, mp = self.base.state_and_mission(obs)
            return DecodedObs(obs, mp, state)
        return DecodedObs(obs, self._mission(obs))

    def feature_columns(self, raw_obs: np.ndarray, decoded: DecodedObs | None = None) -> np.ndarray:
        """``(..., N_FEATURES)`` float32: ``ln(l/lm)/ln(max/min length)`` and ``asinh(Lambda'/Lambda)``,
        each row with its own mission (``decoded``'s, :meth:`decode` of ``raw_obs``, if given)."""
        obs = np.asarray(raw_obs, dtype=np.float32)
        if decoded is None:
            mp, o64 = self._mission(obs), obs.astype(np.float64)
        else:  # its float64 observation holds the same numbers: no other copy
            mp, o64 = decoded.mission, decoded.obs
        lam = np.maximum(o64[..., 0] * mp.lam_ref, 1e-9)
        f1 = np.log(lam / mp.lam_m) / self._log_length_ratio(mp)
        f2 = np.arcsinh(clip_array(o64[..., 2] / lam, -1e6, 1e6))
        if f1.shape != f2.shape:
            return np.stack(np.broadcast_arrays(f1, f2), axis=-1).astype(np.float32)
        out = np.empty(f1.shape + (2,), dtype=np.float32)
        out[..., 0], out[..., 1] = f1, f2  # float64 -> float32 as astype rounds
        return out

    def _log_length_ratio(self, mp: Any) -> Any:
        """``ln(max(l0, lm) / min(l0, lm))`` of each row's mission, kept for the last mission object
        while it cannot change (``agents.mission_function.frozen_mission``): a rollout's decoded
        missions stay the same object between resets."""
        from agents.mission_function import frozen_mission

        last = getattr(self, "_ratio_cache", None)
        if last is not None and last[0] is mp:
            return last[1]
        ratio = np.log(np.maximum(mp.l0_km, mp.lm_km) / np.minimum(mp.l0_km, mp.lm_km))
        if frozen_mission(mp):
            self._ratio_cache = (mp, ratio)
        return ratio

    def augment(self, raw_obs: np.ndarray, net_obs: np.ndarray | None = None,
                decoded: DecodedObs | None = None) -> np.ndarray:
        """The network's input: ``net_obs`` (default ``raw_obs``) plus :meth:`feature_columns` of
        ``raw_obs`` when ``features``. ``net_obs`` is the observation cut to what a model was trained
        on (:class:`LearnedPolicy`); the features always come from the full ``raw_obs``.
        ``decoded``: :meth:`decode` of ``raw_obs``, if the caller has it."""
        obs = np.asarray(raw_obs, dtype=np.float32)
        net = obs if net_obs is None else np.asarray(net_obs, dtype=np.float32)
        if not self.features:
            return net
        return np.concatenate([net, self.feature_columns(obs, decoded)], axis=-1)

    def combine(self, raw_obs: np.ndarray, learned_action: np.ndarray, decoded: DecodedObs | None = None) -> np.ndarray:
        """The env action ``(..., 1)`` for the learned action at the full env observation ``raw_obs``
        (``decoded``: its :meth:`decode`, if the caller has it)."""
        from tether_env.envs.core import tension_hat_to_action

        # The decoded float64 observation, if given: the same numbers without another copy.
        obs = np.asarray(raw_obs, dtype=np.float64) if decoded is None else decoded.obs
        a = clip_array(np.asarray(learned_action, dtype=np.float64).reshape(obs.shape[:-1]), -1.0, 1.0)
        if self.mode == "plain":
            return a.astype(np.float32)[..., None]
        if decoded is None:
            decoded = self.decode(obs)
        mp = decoded.mission
        t_eq = 3.0 * obs[..., 0] * mp.lam_ref  # 3 Lambda of each row's mission
        if self.finish is not None:
            lam = obs[..., 0] * mp.lam_ref
            finishing = np.where(mp.l0_km > mp.lm_km, lam < self.finish * mp.lam_m, lam > mp.lam_m / self.finish)
            a = np.where(finishing, 0.0, a)
        if self.mode == "residual":
            if decoded.base_state is not None:  # tension_hat(obs) on the state decoded once
                t_base = self.base.law(decoded.base_state, mp)
            else:
                t_base = self.base.tension_hat(obs)
            if self.units == "equilibrium":
                unit = t_eq
            else:  # the law's tension as the env would apply it, so that the residual can cut it
                t_base = clip_array(t_base, mp.tension_min_hat, mp.tension_max_hat)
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
                       cfg.get("residual_units") or "equilibrium", cfg.get("residual_finish"), cfg.get("residual_base_gains"))
        if cfg.get("equilibrium_scale"):
            return cls(params, cfg["equilibrium_scale"], "equilibrium", feats)
        if feats:
            return cls(params, 0.0, "plain", feats)
        return None


def base_law(name: str, env: Any, gains: dict | None = None):
    """The classical law ``name`` (one of :data:`ResidualMixer.BASES`) built on ``env`` (an env or
    its TaskParams); ValueError naming the law if it is unknown or its module is missing.
    ``gains``: the rate-tracking law's gains as a law record
    (:func:`agents.rate_tracking.law_from_record`; config key ``residual_base_gains``), which a
    residual trained on it stores; None: the shipped tuned gains."""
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
    if gains is None:
        return getattr(module, cls)(env)
    if name != "rate_tracking":
        raise ValueError(f"residual_base_gains are the rate_tracking law's; residual_base is {name!r}")
    return module.RateTrackingPolicy.from_record(env, gains)
