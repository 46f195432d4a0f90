"""Learned policies for tether-env: loading, a predict() wrapper, and the comparison with the baseline.

* :func:`load_learned_policy` loads a Stable-Baselines3 model (``.zip``) together with the
  VecNormalize statistics saved next to it, as a :class:`LearnedPolicy` whose ``predict`` has
  the same signature as :class:`agents.MissionFunctionPolicy` (single observations or batches).
* :func:`scenario_set` is the fixed, seeded evaluation set: the paper's exact case first, then
  initial states perturbed uniformly within :data:`EVAL_RANDOMIZE` (documented ranges).
* :func:`evaluate_policy` runs a policy over that set (all episodes stepped together, so a torch
  policy sees one batch per step) and returns per-episode metrics and the paper-case history;
  :func:`summarize` turns those into the comparison metrics (mean, std, per-episode values).
"""

from __future__ import annotations

import io
import json
import math
import os
import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import tether_env  # noqa: F401  (registers the env ids)
from tether_env.envs.core import RANDOMIZE_KEYS, make_params

__all__ = [
    "ALGOS",
    "EVAL_RANDOMIZE",
    "METRICS",
    "LearnedPolicy",
    "evaluate_policy",
    "find_run_files",
    "load_learned_policy",
    "make_eval_env",
    "scenario_set",
    "summarize",
    "comparison_markdown",
]

#: Algorithms train.py knows, by name, as ``(module, class)``.
ALGOS = {
    "ppo": ("stable_baselines3", "PPO"),
    "sac": ("stable_baselines3", "SAC"),
    "td3": ("stable_baselines3", "TD3"),
    "a2c": ("stable_baselines3", "A2C"),
    "ddpg": ("stable_baselines3", "DDPG"),
}

#: Half-widths of the uniform perturbations of the randomized evaluation episodes (all but the
#: first, which is the paper's exact case). Deployment keeps ldot0 (15.6 km/min) and phidot0
#: (286 deg/min) near the paper's values; retrieval starts near rest at 100 km.
EVAL_RANDOMIZE: dict[str, dict[str, float]] = {
    "deploy": {
        "l_km": 0.1,  # +-10 % of l0 = 1 km
        "ldot_km_per_min": 0.3,  # +-2 % of 15.6 km/min
        "theta_deg": 5.0,
        "thetadot_deg_per_min": 0.5,
        "phi_deg": 5.0,
        "phidot_deg_per_min": 5.0,  # +-1.7 % of 286 deg/min
    },
    "retrieve": {
        "l_km": 10.0,  # +-10 % of l0 = 100 km
        "ldot_km_per_min": 0.05,
        "theta_deg": 5.0,
        "thetadot_deg_per_min": 0.5,
        "phi_deg": 5.0,
        "phidot_deg_per_min": 0.5,
    },
}

#: Metric name -> per-episode key. Each appears in comparison.json as ``mean_<name>`` and
#: ``std_<name>`` (population std over the episodes).
METRICS = (
    "success_rate",
    "mission_time_min",
    "final_mission_function",
    "final_abs_theta_deg",
    "final_abs_phi_deg",
    "final_length_error_km",
    "peak_tension_N",
    "return",
)


def env_scenario(env_id: str) -> str:
    """``"deploy"`` or ``"retrieve"`` for a registered tether env id."""
    spec = gym.spec(env_id)
    return spec.kwargs.get("scenario", "deploy")


def make_eval_env(env_id: str, env_kwargs: dict[str, Any] | None = None) -> gym.Env:
    """``gym.make`` with the TimeLimit matched to the env's own ``max_time_min / control_interval_min``."""
    kw = dict(env_kwargs or {})
    p = make_params(env_scenario(env_id), **{k: v for k, v in kw.items() if k != "render_mode"})
    return gym.make(env_id, max_episode_steps=p.max_steps, **kw)


# ---------------------------------------------------------------------------------------------
# The learned-policy wrapper
# ---------------------------------------------------------------------------------------------
class ResidualMixer:
    """Maps a learned action in [-1, 1] to the env's tension action, for policies trained that way.

    ``mode="residual"`` (config key ``residual_scale``): residual control on a base law (config key
    ``residual_base``: the mission-function law, default, or :class:`agents.length_rate.LengthRatePolicy`),
    ``T_hat = T_base(obs) + scale * 3 Lambda * a``.
    ``mode="equilibrium"`` (config key ``equilibrium_scale``): tension in units of the local
    radial-equilibrium tension, ``T_hat = 3 Lambda (1 + scale * a)``, so the policy's
    resolution shrinks with the tether (at 1 km that tension is 2 N of a 1040 N range).

    ``3 Lambda`` is the nondimensional tension that holds the tether at rest on the local vertical
    at its current length. The result is mapped to the env's action and clipped, like the
    baseline's. The env itself is unchanged: this is part of the policy.
    """

    #: Base laws a residual policy can be trained on (config key ``residual_base``).
    BASES = ("mission_function", "length_rate")

    def __init__(self, params: Any, scale: float, mode: str = "residual", features: bool = False,
                 base: str = "mission_function"):
        from agents.length_rate import LengthRatePolicy
        from agents.mission_function import MissionFunctionPolicy

        if mode not in ("residual", "equilibrium", "plain"):
            raise ValueError(f"mode must be 'residual', 'equilibrium' or 'plain', got {mode!r}")
        if base not in self.BASES:
            raise ValueError(f"residual_base must be one of {self.BASES}, got {base!r}")
        self.base = MissionFunctionPolicy(params) if base == "mission_function" else LengthRatePolicy(params)
        self.params = self.base.params
        self.scale = float(scale)
        self.mode = mode
        self.features = bool(features)

    #: Extra observation features appended when ``features`` (config key ``obs_features``).
    N_FEATURES = 2

    def augment(self, raw_obs: np.ndarray) -> np.ndarray:
        """``obs`` plus ``ln(l/lm)/ln(max/min length)`` and ``asinh(Lambda'/Lambda)`` (when ``features``)."""
        obs = np.asarray(raw_obs, dtype=np.float32)
        if not self.features:
            return obs
        p = self.params
        lam = np.maximum(obs[..., 0].astype(np.float64) * p.lam_ref, 1e-9)
        f1 = np.log(lam / p.lam_m) / math.log(max(p.l0_km, p.lm_km) / min(p.l0_km, p.lm_km))
        f2 = np.arcsinh(np.clip(obs[..., 2].astype(np.float64) / lam, -1e6, 1e6))
        return np.concatenate([obs, np.stack([f1, f2], axis=-1).astype(np.float32)], axis=-1)

    def combine(self, raw_obs: np.ndarray, learned_action: np.ndarray) -> np.ndarray:
        from tether_env.envs.core import tension_hat_to_action

        obs = np.asarray(raw_obs, dtype=np.float64)
        a = np.clip(np.asarray(learned_action, dtype=np.float64).reshape(obs.shape[:-1]), -1.0, 1.0)
        t_eq = 3.0 * obs[..., 0] * self.params.lam_ref
        if self.mode == "plain":
            return a.astype(np.float32)[..., None]
        if self.mode == "residual":
            t_hat = self.base.tension_hat(obs) + self.scale * t_eq * a
        else:
            t_hat = t_eq * (1.0 + self.scale * a)
        return tension_hat_to_action(t_hat, self.params).astype(np.float32)[..., None]

    @classmethod
    def from_config(cls, params: Any, cfg: dict) -> "ResidualMixer | None":
        feats = bool(cfg.get("obs_features"))
        if cfg.get("residual_scale"):
            return cls(params, cfg["residual_scale"], "residual", feats, cfg.get("residual_base", "mission_function"))
        if cfg.get("equilibrium_scale"):
            return cls(params, cfg["equilibrium_scale"], "equilibrium", feats)
        if feats:
            return cls(params, 0.0, "plain", feats)
        return None


class LearnedPolicy:
    """An SB3 model plus (optional) VecNormalize observation statistics, with the baseline's predict().

    Args:
        model: a loaded SB3 algorithm (anything with ``predict``).
        obs_norm: a VecNormalize object (its ``normalize_obs`` is used; the wrapped venv is not
            needed) or None when the model was trained on raw observations.
        name: label for tables and plots.
        residual: a :class:`ResidualMixer` when the model was trained as a residual on the
            mission-function law, else None.
    """

    def __init__(self, model: Any, obs_norm: Any = None, name: str = "learned", residual: "ResidualMixer | None" = None):
        self.model = model
        self.obs_norm = obs_norm
        self.name = name
        self.residual = residual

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
        if self.residual is not None:
            batch = self.residual.augment(batch)
        if self.obs_norm is not None and getattr(self.obs_norm, "norm_obs", True):
            batch = self.obs_norm.normalize_obs(batch).astype(np.float32)
        action, state = self.model.predict(batch, state=state, episode_start=episode_start, deterministic=deterministic)
        action = np.asarray(action, dtype=np.float32).reshape(batch.shape[0], -1)
        if self.residual is not None:
            action = self.residual.combine(obs if not single else obs[None], action)
        return (action[0] if single else action), state


def algo_class(name: str):
    import importlib

    if name not in ALGOS:
        raise ValueError(f"unknown algorithm {name!r}; choose from {sorted(ALGOS)}")
    mod, cls = ALGOS[name]
    return getattr(importlib.import_module(mod), cls)


def detect_algo(model_zip: str | os.PathLike) -> str:
    """The algorithm of a saved SB3 ``.zip`` (from its stored policy class module)."""
    with zipfile.ZipFile(model_zip) as zf:
        data = json.loads(zf.read("data").decode())
    module = str(data.get("policy_class", {}).get("__module__", ""))
    for name in ("sac", "td3", "ddpg"):
        if f".{name}." in module:
            return "ddpg" if name == "td3" and data.get("policy_delay") == 1 and data.get("target_policy_noise") == 0.0 else name
    if "clip_range" in data or "n_epochs" in data:
        return "ppo"
    if "normalize_advantage" in data or "rms_prop_eps" in str(data.get("policy_kwargs", "")):
        return "a2c"
    raise ValueError(f"cannot tell the algorithm of {model_zip} (policy module {module!r}); pass --algo")


@dataclass
class RunFiles:
    """Where a saved run's pieces are; any but ``model`` may be None."""

    model: Path
    vecnormalize: Path | None = None
    replay_buffer: Path | None = None
    config: Path | None = None


def find_run_files(path: str | os.PathLike) -> RunFiles:
    """Locate a model zip and its companions from a run directory, a checkpoint directory or a ``.zip``.

    Companions are looked for next to the zip as ``vecnormalize.pkl`` / ``replay_buffer.pkl`` /
    ``config.yaml`` or as ``<stem>_vecnormalize.pkl`` / ``<stem>_replay_buffer.pkl`` /
    ``<stem>_config.yaml``; a checkpoint directory's ``../config.yaml`` is used too.
    """
    p = Path(path)
    if p.is_dir():
        for cand in (p / "model.zip", p / "checkpoint" / "model.zip"):
            if cand.is_file():
                p = cand
                break
        else:
            zips = sorted(p.glob("*.zip"))
            if len(zips) != 1:
                raise FileNotFoundError(f"no model.zip (or single .zip) in {path}")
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

    return RunFiles(
        model=p,
        vecnormalize=first(f"{stem}_vecnormalize.pkl", "vecnormalize.pkl"),
        replay_buffer=first(f"{stem}_replay_buffer.pkl", "replay_buffer.pkl"),
        config=first(f"{stem}_config.yaml", "config.yaml", "../config.yaml"),
    )


def load_vecnormalize(path: str | os.PathLike):
    """A VecNormalize saved by ``VecNormalize.save`` (without its venv), for ``normalize_obs``."""
    with open(path, "rb") as f:
        obj = pickle.load(f)
    obj.training = False
    return obj


def load_learned_policy(
    path: str | os.PathLike,
    algo: str | None = None,
    name: str | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> LearnedPolicy:
    """Load a saved model (+ VecNormalize statistics and config found beside it) as a :class:`LearnedPolicy`.

    A model trained as a residual (``residual_scale`` in its ``config.yaml``) needs the env it
    will run in (``env_id``, ``env_kwargs``; default: the saved config's ``env_id`` and
    ``eval_env_kwargs``) for the law's gains and tension range.
    """
    import yaml

    files = find_run_files(path)
    cfg = yaml.safe_load(files.config.read_text()) if files.config else {}
    cfg = cfg or {}
    algo = algo or cfg.get("algo") or detect_algo(files.model)
    model = algo_class(algo).load(str(files.model), device="cpu")
    norm = load_vecnormalize(files.vecnormalize) if files.vecnormalize else None
    residual = None
    if cfg.get("residual_scale") or cfg.get("equilibrium_scale") or cfg.get("obs_features"):
        eid = env_id or cfg["env_id"]
        kw = env_kwargs if env_kwargs is not None else (cfg.get("eval_env_kwargs") or {})
        params = make_params(env_scenario(eid), **{k: v for k, v in kw.items() if k != "render_mode"})
        residual = ResidualMixer.from_config(params, cfg)
    return LearnedPolicy(model, norm, name=name or algo, residual=residual)


# ---------------------------------------------------------------------------------------------
# The evaluation set and the evaluation
# ---------------------------------------------------------------------------------------------
def scenario_set(env_id: str, n_episodes: int, seed: int = 12345, ranges: dict[str, float] | None = None) -> list[dict]:
    """The fixed evaluation scenarios: ``[{"seed": s, "options": {"randomize": widths}}, ...]``.

    Episode 0 is the paper's exact case (all widths 0); episodes 1.. are randomized within
    ``ranges`` (default :data:`EVAL_RANDOMIZE` of the env's scenario), reset with seed
    ``seed + i``. Every randomize key is given explicitly, so a training-time ``randomize`` in
    the env kwargs does not leak into the evaluation.
    """
    if n_episodes < 1:
        raise ValueError(f"need at least one evaluation episode, got {n_episodes}")
    widths = dict(ranges if ranges is not None else EVAL_RANDOMIZE[env_scenario(env_id)])
    zero = {k: 0.0 for k in RANDOMIZE_KEYS}
    out = [{"seed": seed, "options": {"randomize": dict(zero)}}]
    for i in range(1, n_episodes):
        out.append({"seed": seed + i, "options": {"randomize": {**zero, **widths}}})
    return out


HISTORY_KEYS = (
    "t_min",
    "l_km",
    "theta_deg",
    "phi_deg",
    "tension_N",
    "mission_function",
    "host_lat_deg",
    "host_lon_deg",
    "sub_lat_deg",
    "sub_lon_deg",
)


def _finite_or_none(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def evaluate_policy(
    policy: Any,
    env_id: str,
    env_kwargs: dict[str, Any] | None,
    scenarios: list[dict],
    record_history: bool = True,
) -> dict[str, Any]:
    """Run ``policy`` (deterministic) once per scenario; all episodes are stepped in lockstep.

    Returns ``{"episodes": [per-episode dict, ...], "history": {key: list} for episode 0}``.
    Per episode: ``success``, ``termination_reason``, ``t_end_min``, ``mission_time_min`` (the
    time of success; for an episode that does not succeed -- failure or time limit -- the
    env's ``max_time_min``, i.e. counted as censored at the limit), ``final_mission_function``
    (the paper's M at the last state), ``final_abs_theta_deg``, ``final_abs_phi_deg``,
    ``final_length_error_km`` (``|l - lm|``), ``peak_tension_N``, ``return`` (undiscounted).
    """
    kw = {k: v for k, v in (env_kwargs or {}).items() if k != "render_mode"}
    envs = [make_eval_env(env_id, kw) for _ in scenarios]
    p = envs[0].unwrapped.params
    n = len(envs)
    obs = np.zeros((n, envs[0].observation_space.shape[0]), dtype=np.float32)
    infos: list[dict] = [{} for _ in range(n)]
    for i, (env, sc) in enumerate(zip(envs, scenarios)):
        obs[i], infos[i] = env.reset(seed=sc["seed"], options=sc.get("options"))
    ret = np.zeros(n)
    peak = np.zeros(n)
    done = np.zeros(n, dtype=bool)
    hist: dict[str, list] = {k: [infos[0][k]] for k in HISTORY_KEYS} if record_history else {}
    while not done.all():
        idx = np.flatnonzero(~done)
        act, _ = policy.predict(obs[idx], deterministic=True)
        act = np.asarray(act, dtype=np.float32).reshape(len(idx), -1)
        for j, i in enumerate(idx):
            o, r, term, trunc, info = envs[i].step(act[j])
            obs[i] = o
            ret[i] += r
            peak[i] = max(peak[i], info["tension_N"])
            infos[i] = info
            if i == 0 and record_history:
                for k in HISTORY_KEYS:
                    hist[k].append(info[k])
            if term or trunc:
                done[i] = True
    episodes = []
    for i, info in enumerate(infos):
        success = bool(info["is_success"])
        episodes.append(
            {
                "seed": scenarios[i]["seed"],
                "paper_case": i == 0,
                "success": success,
                "termination_reason": info["termination_reason"],
                "t_end_min": float(info["t_min"]),
                "mission_time_min": float(info["t_min"]) if success else float(p.max_time_min),
                "final_mission_function": _finite_or_none(info["mission_function"]),
                "final_abs_theta_deg": _finite_or_none(abs(info["theta_deg"])),
                "final_abs_phi_deg": _finite_or_none(abs(info["phi_deg"])),
                "final_length_error_km": _finite_or_none(abs(info["l_km"] - p.lm_km)),
                "peak_tension_N": float(peak[i]),
                "return": float(ret[i]),
            }
        )
    for env in envs:
        env.close()
    return {"episodes": episodes, "history": hist}


def summarize(episodes: list[dict]) -> dict[str, Any]:
    """Mean and std of every metric in :data:`METRICS` over the episodes, plus the episodes."""
    out: dict[str, Any] = {"n_episodes": len(episodes)}
    for m in METRICS:
        if m == "success_rate":
            vals = [1.0 if e["success"] else 0.0 for e in episodes]
        else:
            vals = [e[m] for e in episodes if e[m] is not None]
        arr = np.asarray(vals, dtype=float)
        out[f"mean_{m}"] = float(arr.mean()) if arr.size else None
        out[f"std_{m}"] = float(arr.std()) if arr.size else None
    succ = [e["mission_time_min"] for e in episodes if e["success"]]
    out["mean_mission_time_successes_min"] = float(np.mean(succ)) if succ else None
    out["episodes"] = episodes
    return out


_LABELS = {
    "success_rate": ("success rate", "{:.2f}"),
    "mission_time_min": ("mission time [min]", "{:.1f}"),
    "final_mission_function": ("final M", "{:.3g}"),
    "final_abs_theta_deg": ("final abs Theta [deg]", "{:.2f}"),
    "final_abs_phi_deg": ("final abs phi [deg]", "{:.2f}"),
    "final_length_error_km": ("final abs(l - lm) [km]", "{:.3g}"),
    "peak_tension_N": ("peak tension [N]", "{:.1f}"),
    "return": ("return", "{:.2f}"),
}


def comparison_markdown(comp: dict[str, Any]) -> str:
    """``comparison.json`` as a Markdown table (mean +- std, one column per policy)."""
    names = list(comp["policies"])
    lines = [
        f"# Comparison on {comp['env_id']}",
        "",
        f"env kwargs: `{comp.get('env_kwargs', {})}`; {comp['n_episodes']} episodes: the paper's exact case "
        f"+ {comp['n_episodes'] - 1} randomized (half-widths `{comp.get('randomize', {})}`, seeds "
        f"{comp.get('seed', '')}..), deterministic policies.",
        "",
        "| metric | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for m in METRICS:
        label, fmt = _LABELS[m]
        cells = []
        for n in names:
            pol = comp["policies"][n]
            mu, sd = pol[f"mean_{m}"], pol[f"std_{m}"]
            cells.append("n/a" if mu is None else f"{fmt.format(mu)} ± {fmt.format(sd)}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    cells = []
    for n in names:
        e0 = comp["policies"][n]["episodes"][0]
        cells.append(f"{e0['termination_reason']} at {e0['t_end_min']:.1f} min, R={e0['return']:.2f}")
    lines.append("| paper case | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Mission time is the time of success; an episode that fails or hits the time limit counts "
        "as max_time_min. Final values are at the episode's last state.",
    ]
    return "\n".join(lines) + "\n"
