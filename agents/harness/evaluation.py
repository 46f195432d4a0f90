"""The evaluation protocol: seeded evaluation sets and a lockstep run of a policy over each.

Three sets (:data:`EVAL_SET_NAMES`, built by :func:`eval_sets`), all episodes of a set stepped in
lockstep with one batched ``predict`` per step (:func:`run_scenarios`; one env per episode, or one
vector env with ``backend="vector"``):

* ``paper``: the eval env's nominal mission from its exact initial state (the paper's case by
  default), one episode (:func:`paper_set`).
* ``randomized``: :func:`scenario_set`: the nominal exact case first, then initial states perturbed
  uniformly within :data:`EVAL_RANDOMIZE` (the length width scales with the mission's start length),
  reset seeds ``12345 + i`` (:func:`randomized_set`).
* ``missions``: missions drawn log-uniformly by the env itself from :data:`MISSION_RANGES` (its
  ``l0_range_km`` / ``lm_range_km``), each with a start perturbed within :func:`mission_randomize`,
  reset seeds ``54321 + i`` (:func:`mission_set`; default 40 missions).

The seeds (:data:`EVAL_SEEDS`, :data:`SEED_POLICY`) are disjoint from training's (the run's
``--seed s``, env ``i`` of the training VecEnv gets ``s + i``: small integers) and from the
classical-gain tuning's (1000..). No step limit is imposed here: the env ends its own episodes
(it truncates at ``max_time_min``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import gymnasium as gym
import numpy as np

import tether_env  # noqa: F401  (registers the env ids)
from agents.learned import env_scenario
from tether_env.envs.core import MISSION_RANGES_KM, RANDOMIZE_KEYS, make_params

__all__ = [
    "VALIDATION_SEED", "check_validation_missions", "policy_score", "validation_score",
    "DEFAULT_EVAL_MISSIONS", "EVAL_RANDOMIZE", "EVAL_SEEDS", "EVAL_SET_NAMES", "HISTORY_KEYS", "MISSION_RANGES",
    "SEED_POLICY", "EvalResult", "EvalSet", "eval_sets", "evaluate_scenarios", "make_eval_env", "mission_randomize",
    "mission_set", "paper_set", "parse_eval_sets", "randomized_set", "run_scenarios", "run_set", "scenario_set",
]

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


# ---------------------------------------------------------------------------------------------
# The evaluation sets
# ---------------------------------------------------------------------------------------------
EVAL_SET_NAMES = ("paper", "randomized", "missions")

#: Base reset seeds of the evaluation sets (episode i gets base + i). The paper set has no random
#: draw (all widths 0, no mission range); its seed is the randomized set's.
EVAL_SEEDS = {"paper": 12345, "randomized": 12345, "missions": 54321}

#: Which seeds what uses; the evaluation seeds are disjoint from the others.
SEED_POLICY = (
    "training: the run's --seed s, env i of the training VecEnv reset with s + i (small integers); "
    "classical-gain tuning (agents.tune_classical): seeds 1000..; evaluation: randomized set 12345.. "
    "(episode 0 the exact case), mission set 54321.."
)

#: The mission ranges of issue 9 (log-uniform draws by the env: ``l0_range_km`` / ``lm_range_km``).
MISSION_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    sc: {"l0_range_km": r["l0_km"], "lm_range_km": r["lm_km"]} for sc, r in MISSION_RANGES_KM.items()
}
#: Default size of the mission set.
DEFAULT_EVAL_MISSIONS = 40
#: Env kwargs that choose the mission (the paper/randomized sets drop the ranges, the mission set all four).
_MISSION_KW = ("l0_km", "lm_km", "l0_range_km", "lm_range_km")
_RANGE_KW = ("l0_range_km", "lm_range_km")


@dataclass
class EvalSet:
    """One evaluation set: the env kwargs of its vector env and one scenario (seed, options) per episode."""

    name: str
    env_kwargs: dict[str, Any]
    scenarios: list[dict]
    seed: int
    randomize: dict[str, float]
    description: str

    def info(self) -> dict[str, Any]:
        """The set's description for ``comparison.json`` (plain data)."""
        return {
            "description": self.description,
            "env_kwargs": {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.env_kwargs.items()},
            "n_episodes": len(self.scenarios),
            "seeds": [int(self.scenarios[0]["seed"]), int(self.scenarios[-1]["seed"])],
            "randomize": dict(self.randomize),
        }


def parse_eval_sets(names: Any) -> tuple[str, ...]:
    """``"paper,randomized"`` or a list of names -> a tuple of :data:`EVAL_SET_NAMES` (in that order,
    no repeats); ValueError naming a bad or missing entry."""
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",")]
    if not isinstance(names, (list, tuple)) or not names:
        raise ValueError(f"eval sets must be a non-empty list of {EVAL_SET_NAMES}, got {names!r}")
    bad = [n for n in names if n not in EVAL_SET_NAMES]
    if bad:
        raise ValueError(f"unknown eval set(s) {bad}; choose from {', '.join(EVAL_SET_NAMES)} (comma-separated)")
    return tuple(n for n in EVAL_SET_NAMES if n in names)


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    return int(seed)


def paper_set(env_id: str, env_kwargs: Mapping[str, Any] | None = None, seed: int = EVAL_SEEDS["paper"]) -> EvalSet:
    """One episode: the eval env's nominal mission (``l0_km``, ``lm_km``; the paper's by default) from
    its exact initial state (no draw, so ``seed`` changes nothing). Mission ranges in ``env_kwargs``
    are dropped."""
    kw = {k: v for k, v in _env_kw(env_kwargs).items() if k not in _RANGE_KW}
    seed = _check_seed(seed)
    sc = scenario_set(env_id, 1, seed=seed, env_kwargs=kw)
    return EvalSet("paper", kw, sc, seed, dict(sc[0]["options"]["randomize"]),
                   "the nominal mission of the eval env kwargs (the paper's by default) from its exact initial state")


def randomized_set(env_id: str, n_episodes: int, seed: int = EVAL_SEEDS["randomized"],
                   env_kwargs: Mapping[str, Any] | None = None) -> EvalSet:
    """:func:`scenario_set` (the exact case + ``n_episodes - 1`` perturbed starts) on the nominal
    mission; mission ranges in ``env_kwargs`` are dropped."""
    kw = {k: v for k, v in _env_kw(env_kwargs).items() if k not in _RANGE_KW}
    widths = eval_randomize(env_id, kw)
    sc = scenario_set(env_id, n_episodes, seed=_check_seed(seed), ranges=widths)
    return EvalSet("randomized", kw, sc, int(seed), widths,
                   f"episode 0 the nominal exact case, then {len(sc) - 1} starts perturbed uniformly within the "
                   "half-widths, reset seeds seed + i")


def mission_randomize(env_id: str, ranges: Mapping[str, tuple[float, float]]) -> dict[str, float]:
    """Start half-widths of the mission set: :data:`EVAL_RANDOMIZE`, with ``l_km`` scaled to the
    shortest start length of the range (10 % of it), so that every mission of the range can take them."""
    sc = env_scenario(env_id)
    widths = dict(EVAL_RANDOMIZE[sc])
    widths["l_km"] *= float(ranges["l0_range_km"][0]) / make_params(sc).l0_km
    return widths


def mission_set(env_id: str, n_missions: int = DEFAULT_EVAL_MISSIONS, seed: int = EVAL_SEEDS["missions"],
                env_kwargs: Mapping[str, Any] | None = None) -> EvalSet:
    """``n_missions`` missions the env draws itself, log-uniformly over ``l0_range_km`` /
    ``lm_range_km`` (``env_kwargs``' own ranges where given, else :data:`MISSION_RANGES`), each from
    a start perturbed within :func:`mission_randomize`, reset seeds ``seed + i``. ``l0_km`` and
    ``lm_km`` of ``env_kwargs`` are dropped (the nominal mission is not drawn); its other kwargs stay."""
    if isinstance(n_missions, bool) or not isinstance(n_missions, (int, np.integer)) or n_missions < 1:
        raise ValueError(f"need at least one mission, got {n_missions!r}")
    seed = _check_seed(seed)
    given = _env_kw(env_kwargs)
    ranges = {**MISSION_RANGES[env_scenario(env_id)],
              **{k: tuple(given[k]) for k in _RANGE_KW if given.get(k) is not None}}
    kw = {**{k: v for k, v in given.items() if k not in _MISSION_KW and k != "randomize"}, **ranges}
    widths = mission_randomize(env_id, ranges)
    zero = {k: 0.0 for k in RANDOMIZE_KEYS}
    sc = [{"seed": seed + i, "options": {"randomize": {**zero, **widths}}} for i in range(int(n_missions))]
    return EvalSet("missions", kw, sc, seed, widths,
                   f"{int(n_missions)} missions drawn log-uniformly by the env over l0_range_km x lm_range_km, "
                   "starts perturbed uniformly within the half-widths, reset seeds seed + i")


def eval_sets(env_id: str, env_kwargs: Mapping[str, Any] | None, names: Any = EVAL_SET_NAMES,
              n_episodes: int = 10, n_missions: int = DEFAULT_EVAL_MISSIONS, seed: int = EVAL_SEEDS["randomized"],
              mission_seed: int = EVAL_SEEDS["missions"]) -> dict[str, EvalSet]:
    """The evaluation sets ``names`` (see the module docstring) for the eval env ``env_kwargs``."""
    out: dict[str, EvalSet] = {}
    for n in parse_eval_sets(names):
        if n == "paper":
            out[n] = paper_set(env_id, env_kwargs, seed)  # seed: the randomized set's episode 0 is this one
        elif n == "randomized":
            out[n] = randomized_set(env_id, n_episodes, seed, env_kwargs)
        else:
            out[n] = mission_set(env_id, n_missions, mission_seed, env_kwargs)
    return out


# ---------------------------------------------------------------------------------------------
# Running a policy over a set
# ---------------------------------------------------------------------------------------------
def _finite_or_none(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass
class EvalResult:
    """Per-episode metrics (:func:`evaluate_scenarios`) and the first episode's history (key -> list)."""

    episodes: list[dict]
    history: dict[str, list] = field(default_factory=dict)


def _options_key(options: Mapping[str, Any] | None) -> str:
    import json

    return json.dumps(options or {}, sort_keys=True, default=repr)


def run_scenarios(policy: Any, env_id: str, env_kwargs: Mapping[str, Any] | None, scenarios: list[dict],
                  record_history: bool = True, backend: str = "envs") -> EvalResult:
    """Run ``policy`` (deterministic) once per scenario, all episodes stepped in lockstep with one
    ``predict`` per step on the rows still running.

    Env ``i`` is reset with ``scenarios[i]["seed"]`` and ``["options"]`` (``randomize``, ``mission``),
    so it runs the episode ``gymnasium.make(env_id, **env_kwargs).reset(seed=..., options=...)`` would.
    ``backend``: ``"envs"`` (default) steps one ``gymnasium.make`` env per episode; ``"vector"`` one
    ``gymnasium.make_vec`` env of ``len(scenarios)`` envs. Both give the same episodes (the vector env
    matches the single env); the single envs' scalar step is the faster of the two for the sets used
    here (2-40 episodes: 0.4-1.0 s against 0.5-1.5 s of CPU per policy and set at 30 min), the vector
    env for large sets of short tethers.

    Per episode: ``seed``, ``paper_case`` (episode 0 with every width 0 and no mission draw),
    ``l0_km``, ``lm_km`` (its mission), ``success``, ``termination_reason``, ``t_end_min``,
    ``mission_time_min`` (the time of success; an episode that does not succeed -- failure or time
    limit -- counts as the env's ``max_time_min``), ``final_mission_function`` (the paper's M at the
    last state), ``final_abs_theta_deg``, ``final_abs_phi_deg``, ``final_length_error_km``
    (``|l - lm|``), ``peak_tension_N``, ``return`` (undiscounted). ``history``: episode 0's
    :data:`HISTORY_KEYS` at every step (with ``record_history``).
    """
    if not scenarios:
        raise ValueError("scenarios is empty; make them with scenario_set(env_id, n_episodes)")
    if backend not in ("envs", "vector"):
        raise ValueError(f"backend must be 'envs' or 'vector', got {backend!r}")
    kw = _env_kw(env_kwargs)
    n = len(scenarios)
    stepper = _VectorStepper(env_id, kw, scenarios) if backend == "vector" else _EnvsStepper(env_id, kw, scenarios)
    try:
        fam = stepper.family
        obs, info = stepper.obs, stepper.info
        ret = np.zeros(n)
        peak = np.zeros(n)
        done = np.zeros(n, dtype=bool)
        final: dict[str, np.ndarray] = {k: np.array(info[k], copy=True) for k in _FINAL_KEYS}
        hist: dict[str, list] = {k: [float(info[k][0])] for k in HISTORY_KEYS} if record_history else {}
        while not done.all():
            idx = np.flatnonzero(~done)
            a, _ = policy.predict(obs[idx], deterministic=True)
            o, r, end, info = stepper.step(idx, np.asarray(a, dtype=np.float32).reshape(len(idx), -1))
            obs[idx] = o
            ret[idx] += r
            peak[idx] = np.maximum(peak[idx], info["tension_N"])
            for k in _FINAL_KEYS:
                final[k][idx] = info[k]
            if record_history and not done[0]:
                for k in HISTORY_KEYS:
                    hist[k].append(float(info[k][0]))
            done[idx] |= end
    finally:
        stepper.close()
    episodes = []
    for i in range(n):
        success = bool(final["is_success"][i])
        opts = scenarios[i].get("options") or {}
        exact = "mission" not in opts and not fam.has_mission_range and not any(
            (opts.get("randomize") or fam.randomize).values())
        episodes.append({
            "seed": int(scenarios[i]["seed"]),
            "paper_case": i == 0 and exact,
            "l0_km": float(final["l0_km"][i]),
            "lm_km": float(final["lm_km"][i]),
            "success": success,
            "termination_reason": str(final["termination_reason"][i]),
            "t_end_min": float(final["t_min"][i]),
            "mission_time_min": float(final["t_min"][i]) if success else float(fam.max_time_min),
            "final_mission_function": _finite_or_none(final["mission_function"][i]),
            "final_abs_theta_deg": _finite_or_none(abs(final["theta_deg"][i])),
            "final_abs_phi_deg": _finite_or_none(abs(final["phi_deg"][i])),
            "final_length_error_km": _finite_or_none(abs(final["l_km"][i] - final["lm_km"][i])),
            "peak_tension_N": float(peak[i]),
            "return": float(ret[i]),
        })
    return EvalResult(episodes, hist)


#: Info keys the run reads (each episode's last step, the history, the peak tension).
_INFO_KEYS = tuple(dict.fromkeys(("tension_N", "t_min", "l_km", "theta_deg", "phi_deg", "mission_function",
                                  "is_success", "termination_reason", "l0_km", "lm_km", *HISTORY_KEYS)))


class _EnvsStepper:
    """One ``gymnasium.make`` env per scenario; ``step(idx, actions)`` steps envs ``idx`` once each."""

    def __init__(self, env_id: str, kw: dict[str, Any], scenarios: list[dict]):
        self.envs = [make_eval_env(env_id, kw) for _ in scenarios]
        self.family = self.envs[0].unwrapped.params
        rows, infos = [], []
        for env, sc in zip(self.envs, scenarios):
            o, info = env.reset(seed=sc["seed"], options=sc.get("options"))
            rows.append(o)
            infos.append(info)
        self.obs = np.array(rows, dtype=np.float32)
        self.info = self._stack(infos)

    @staticmethod
    def _stack(infos: list[dict]) -> dict[str, np.ndarray]:
        return {k: np.array([inf[k] for inf in infos], dtype=object if k == "termination_reason" else None)
                for k in _INFO_KEYS}

    def step(self, idx: np.ndarray, actions: np.ndarray):
        rows, rews, ends, infos = [], [], [], []
        for j, i in enumerate(idx):
            o, r, term, trunc, info = self.envs[i].step(actions[j])
            rows.append(o)
            rews.append(r)
            ends.append(term or trunc)
            infos.append(info)
        return np.array(rows, dtype=np.float32), np.array(rews, dtype=np.float64), np.array(ends), self._stack(infos)

    def close(self) -> None:
        for env in self.envs:
            env.close()


class _VectorStepper:
    """One ``gymnasium.make_vec`` env over the scenarios; finished envs' autoresets are ignored."""

    def __init__(self, env_id: str, kw: dict[str, Any], scenarios: list[dict]):
        n = len(scenarios)
        self.venv = gym.make_vec(env_id, num_envs=n, **kw)
        self.family = self.venv.unwrapped.tether_params
        seeds = [int(sc["seed"]) for sc in scenarios]
        # One reset per distinct options dict (the vector env takes one per call), masked to its envs.
        groups: dict[str, list[int]] = {}
        for i, sc in enumerate(scenarios):
            groups.setdefault(_options_key(sc.get("options")), []).append(i)
        for g, idx in enumerate(groups.values()):
            options = dict(scenarios[idx[0]].get("options") or {})
            if g > 0:
                mask = np.zeros(n, dtype=bool)
                mask[idx] = True
                options["reset_mask"] = mask
            obs, info = self.venv.reset(seed=seeds, options=options)
        self.obs = np.array(obs, dtype=np.float32)
        self.info = {k: np.array(info[k]) for k in _INFO_KEYS}
        self.n = n

    def step(self, idx: np.ndarray, actions: np.ndarray):
        act = np.zeros((self.n, 1), dtype=np.float32)
        act[idx] = actions
        o, r, term, trunc, info = self.venv.step(act)
        return o[idx], r[idx], (term | trunc)[idx], {k: np.asarray(info[k])[idx] for k in _INFO_KEYS}

    def close(self) -> None:
        self.venv.close()


#: Info keys kept at each episode's last step.
_FINAL_KEYS = ("t_min", "l_km", "theta_deg", "phi_deg", "mission_function", "is_success", "termination_reason",
               "l0_km", "lm_km")


def run_set(policy: Any, env_id: str, evalset: EvalSet, record_history: bool = True) -> EvalResult:
    """:func:`run_scenarios` of ``policy`` on one :class:`EvalSet`."""
    return run_scenarios(policy, env_id, evalset.env_kwargs, evalset.scenarios, record_history)


def evaluate_scenarios(policy: Any, env_id: str, env_kwargs: Mapping[str, Any] | None, scenarios: list[dict]) -> list[dict]:
    """Per-episode metrics of ``policy`` on ``scenarios`` (see :func:`run_scenarios`)."""
    return run_scenarios(policy, env_id, env_kwargs, scenarios, record_history=False).episodes


# ---------------------------------------------------------------------------------------------
# Validation during training (model selection on training seeds)
# ---------------------------------------------------------------------------------------------
#: Reset seeds of the validation set: disjoint from learned-policy training (small integers),
#: from the classical tuning (1000..1539) and from the comparison (12345.., 54321..).
VALIDATION_SEED = 2000
VALIDATION_MISSIONS = 64
VALIDATION_PAPER_STARTS = 8
#: A larger validation set (``n_missions`` of :func:`validation_score`) may use mission seeds up to
#: ``VALIDATION_SEED + VALIDATION_MAX_MISSIONS - 1``, below the paper starts' ``VALIDATION_SEED + 500``;
#: the whole block is reserved (:func:`agents.harness.es.reserved_seeds`).
VALIDATION_MAX_MISSIONS = 500


def policy_score(make_policy: Any, env_id: str, seed: int, n_missions: int, n_paper_starts: int,
                 exact: int = 0) -> tuple[float, float]:
    """(score, success rate) of a deterministic policy, lower is better: ``n_missions`` missions
    drawn from the issue's ranges (the paper's case first) with the classical tuner's start widths
    (reset seeds ``seed..``), ``n_paper_starts`` randomized paper-case starts (``seed + 500..``) and,
    with ``exact``, the exact paper start (seed ``seed``). The score is
    :func:`agents.tune_classical.score` (success-weighted mission time, min, with a failure counted
    as ``max_time_min`` + 50..100). ``make_policy(family_params)`` returns the policy (see
    :func:`agents.tune_classical.run_policy`)."""
    from agents import tune_classical as tc

    sc = env_scenario(env_id)
    missions, rand = tc.training_set(sc, n_missions, seed)
    res = tc.run_training_set(make_policy, sc, missions, rand, 1, seed, n_paper_starts, exact)
    if not res:
        raise ValueError("n_missions + n_paper_starts + exact must be >= 1")
    return tc.score(res, make_params(sc).max_time_min), float(np.mean([r[0] for r in res]))


def validation_score(make_policy: Any, env_id: str, n_missions: int = VALIDATION_MISSIONS) -> tuple[float, float]:
    """(score, success rate) of a policy on the validation set (:func:`policy_score`), lower is better:
    ``n_missions`` missions (default :data:`VALIDATION_MISSIONS`, at most
    :data:`VALIDATION_MAX_MISSIONS`; the first 64 are the default set's), :data:`VALIDATION_PAPER_STARTS`
    randomized paper-case starts and the exact paper start, all on seeds from :data:`VALIDATION_SEED`."""
    check_validation_missions(n_missions)
    return policy_score(make_policy, env_id, VALIDATION_SEED, n_missions, VALIDATION_PAPER_STARTS, exact=1)


def check_validation_missions(n_missions: Any) -> None:
    """ValueError unless ``n_missions`` is an integer in 1..:data:`VALIDATION_MAX_MISSIONS`."""
    if isinstance(n_missions, bool) or not isinstance(n_missions, int) or not 1 <= n_missions <= VALIDATION_MAX_MISSIONS:
        raise ValueError(f"validation missions must be an integer in 1..{VALIDATION_MAX_MISSIONS} (the seed block "
                         f"{VALIDATION_SEED}..{VALIDATION_SEED + VALIDATION_MAX_MISSIONS - 1}), got {n_missions!r}")
