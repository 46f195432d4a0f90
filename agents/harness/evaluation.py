"""The evaluation protocol: a fixed, seeded scenario set and a lockstep run of a policy over it.

* :func:`scenario_set`: the paper's exact case first, then initial states perturbed uniformly within
  :data:`EVAL_RANDOMIZE` (documented ranges; the length width scales with the mission's start length).
* :func:`evaluate_scenarios`: per-episode metrics of a policy on those scenarios (deterministic).
* :func:`run_scenarios`: the same plus the paper case's time history, for the figures.

No step limit is imposed here: the env ends its own episodes (it truncates at ``max_time_min``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import gymnasium as gym
import numpy as np

import tether_env  # noqa: F401  (registers the env ids)
from agents.learned import env_scenario
from tether_env.envs.core import RANDOMIZE_KEYS, make_params

__all__ = ["EVAL_RANDOMIZE", "HISTORY_KEYS", "EvalResult", "evaluate_scenarios", "make_eval_env", "run_scenarios", "scenario_set"]

#: Half-widths of the uniform perturbations of the randomized evaluation episodes (all but the
#: first, which is the paper's exact case). Deployment keeps ldot0 (15.6 km/min) and phidot0
#: (286 deg/min) near the paper's values; retrieval starts near rest at 100 km. ``l_km`` is
#: 10 % of the paper's l0 and is rescaled to 10 % of another mission's l0 (see scenario_set).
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

HISTORY_KEYS = (
    "t_min", "l_km", "theta_deg", "phi_deg", "tension_N", "mission_function",
    "host_lat_deg", "host_lon_deg", "sub_lat_deg", "sub_lon_deg",
)


def _env_kw(env_kwargs: Mapping[str, Any] | None) -> dict[str, Any]:
    return {k: v for k, v in (env_kwargs or {}).items() if k != "render_mode"}


def eval_randomize(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> dict[str, float]:
    """:data:`EVAL_RANDOMIZE` for the env's scenario, with ``l_km`` scaled by ``l0_km / paper l0``."""
    sc = env_scenario(env_id)
    widths = dict(EVAL_RANDOMIZE[sc])
    kw = _env_kw(env_kwargs)
    if "l0_km" in kw:
        paper_l0 = make_params(sc).l0_km
        widths["l_km"] = widths["l_km"] * make_params(sc, **{k: v for k, v in kw.items() if k != "randomize"}).l0_km / paper_l0
    return widths


def scenario_set(env_id: str, n_episodes: int, seed: int = 12345, ranges: Mapping[str, float] | None = None,
                 env_kwargs: Mapping[str, Any] | None = None) -> list[dict]:
    """The fixed evaluation scenarios: ``[{"seed": s, "options": {"randomize": widths}}, ...]``.

    Episode 0 is the paper's exact case (all widths 0); episodes 1.. are randomized within
    ``ranges`` (default :func:`eval_randomize` of the env and ``env_kwargs``), reset with seed
    ``seed + i``. Every randomize key is given explicitly, so a training-time ``randomize`` in
    the env kwargs does not leak into the evaluation.
    """
    if isinstance(n_episodes, bool) or not isinstance(n_episodes, (int, np.integer)) or n_episodes < 1:
        raise ValueError(f"need at least one evaluation episode, got {n_episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    widths = dict(ranges if ranges is not None else eval_randomize(env_id, env_kwargs))
    bad = sorted(set(widths) - set(RANDOMIZE_KEYS))
    if bad:
        raise ValueError(f"unknown randomize key(s) {bad}; allowed: {list(RANDOMIZE_KEYS)}")
    zero = {k: 0.0 for k in RANDOMIZE_KEYS}
    out = [{"seed": int(seed), "options": {"randomize": dict(zero)}}]
    for i in range(1, int(n_episodes)):
        out.append({"seed": int(seed) + i, "options": {"randomize": {**zero, **widths}}})
    return out


def make_eval_env(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> gym.Env:
    """``gym.make(env_id, **env_kwargs)``; the env's own ``max_time_min`` ends the episode."""
    return gym.make(env_id, **dict(env_kwargs or {}))


def _finite_or_none(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass
class EvalResult:
    """Per-episode metrics (:func:`evaluate_scenarios`) and the first episode's history (key -> list)."""

    episodes: list[dict]
    history: dict[str, list] = field(default_factory=dict)


def run_scenarios(policy: Any, env_id: str, env_kwargs: Mapping[str, Any] | None, scenarios: list[dict],
                  record_history: bool = True) -> EvalResult:
    """Run ``policy`` (deterministic) once per scenario, all episodes stepped in lockstep (one batch per step).

    Per episode: ``seed``, ``paper_case``, ``success``, ``termination_reason``, ``t_end_min``,
    ``mission_time_min`` (the time of success; an episode that does not succeed -- failure or
    time limit -- counts as the env's ``max_time_min``), ``final_mission_function`` (the paper's M
    at the last state), ``final_abs_theta_deg``, ``final_abs_phi_deg``, ``final_length_error_km``
    (``|l - lm|``), ``peak_tension_N``, ``return`` (undiscounted).
    """
    if not scenarios:
        raise ValueError("scenarios is empty; make them with scenario_set(env_id, n_episodes)")
    kw = _env_kw(env_kwargs)
    envs = [make_eval_env(env_id, kw) for _ in scenarios]
    try:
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
    finally:
        for env in envs:
            env.close()
    episodes = []
    for i, info in enumerate(infos):
        success = bool(info["is_success"])
        episodes.append({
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
        })
    return EvalResult(episodes, hist)


def evaluate_scenarios(policy: Any, env_id: str, env_kwargs: Mapping[str, Any] | None, scenarios: list[dict]) -> list[dict]:
    """Per-episode metrics of ``policy`` on ``scenarios`` (see :func:`run_scenarios`)."""
    return run_scenarios(policy, env_id, env_kwargs, scenarios, record_history=False).episodes
