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

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from agents.evaluation.missions import (
    MISSION_RANGES,
    PAPER_RANDOMIZE,
    eval_randomize,
    mission_randomize,
    paper_case,
    strip_render_mode,
    training_set,
)
from agents.evaluation.rollout import EvalResult, Part, run_parts, run_scenarios
from agents.evaluation.scores import score
from agents.evaluation.seeds import (
    EVAL_SEEDS,
    VALIDATION_MAX_MISSIONS,
    VALIDATION_MISSIONS,
    VALIDATION_PAPER_STARTS,
    VALIDATION_SEED,
)
from tether_env import env_scenario
from tether_env.envs.core import RANDOMIZE_KEYS, make_params

__all__ = [
    "DEFAULT_EVAL_MISSIONS", "EVAL_SET_NAMES", "EvalSet", "check_validation_missions", "eval_sets", "evaluate_scenarios",
    "mission_set", "paper_set", "parse_eval_sets", "policy_score", "policy_scores", "randomized_set", "run_set",
    "run_training_set", "scenario_set", "validation_score", "validation_scores",
]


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


# ---------------------------------------------------------------------------------------------
# The evaluation sets
# ---------------------------------------------------------------------------------------------
EVAL_SET_NAMES = ("paper", "randomized", "missions")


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
    kw = {k: v for k, v in strip_render_mode(env_kwargs).items() if k not in _RANGE_KW}
    seed = _check_seed(seed)
    sc = scenario_set(env_id, 1, seed=seed, env_kwargs=kw)
    return EvalSet("paper", kw, sc, seed, dict(sc[0]["options"]["randomize"]),
                   "the nominal mission of the eval env kwargs (the paper's by default) from its exact initial state")


def randomized_set(env_id: str, n_episodes: int, seed: int = EVAL_SEEDS["randomized"],
                   env_kwargs: Mapping[str, Any] | None = None) -> EvalSet:
    """:func:`scenario_set` (the exact case + ``n_episodes - 1`` perturbed starts) on the nominal
    mission; mission ranges in ``env_kwargs`` are dropped."""
    kw = {k: v for k, v in strip_render_mode(env_kwargs).items() if k not in _RANGE_KW}
    widths = eval_randomize(env_id, kw)
    sc = scenario_set(env_id, n_episodes, seed=_check_seed(seed), ranges=widths)
    return EvalSet("randomized", kw, sc, int(seed), widths,
                   f"episode 0 the nominal exact case, then {len(sc) - 1} starts perturbed uniformly within the "
                   "half-widths, reset seeds seed + i")


def mission_set(env_id: str, n_missions: int = DEFAULT_EVAL_MISSIONS, seed: int = EVAL_SEEDS["missions"],
                env_kwargs: Mapping[str, Any] | None = None) -> EvalSet:
    """``n_missions`` missions the env draws itself, log-uniformly over ``l0_range_km`` /
    ``lm_range_km`` (``env_kwargs``' own ranges where given, else :data:`MISSION_RANGES`), each from
    a start perturbed within :func:`mission_randomize`, reset seeds ``seed + i``. ``l0_km`` and
    ``lm_km`` of ``env_kwargs`` are dropped (the nominal mission is not drawn); its other kwargs stay."""
    if isinstance(n_missions, bool) or not isinstance(n_missions, (int, np.integer)) or n_missions < 1:
        raise ValueError(f"need at least one mission, got {n_missions!r}")
    seed = _check_seed(seed)
    given = strip_render_mode(env_kwargs)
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


def run_set(policy: Any, env_id: str, evalset: EvalSet, record_history: bool = True) -> EvalResult:
    """:func:`run_scenarios` of ``policy`` on one :class:`EvalSet`."""
    return run_scenarios(policy, env_id, evalset.env_kwargs, evalset.scenarios, record_history)


def evaluate_scenarios(policy: Any, env_id: str, env_kwargs: Mapping[str, Any] | None, scenarios: list[dict]) -> list[dict]:
    """Per-episode metrics of ``policy`` on ``scenarios`` (see :func:`run_scenarios`)."""
    return run_scenarios(policy, env_id, env_kwargs, scenarios, record_history=False).episodes


# ---------------------------------------------------------------------------------------------
# Validation during training (model selection on training seeds)
# ---------------------------------------------------------------------------------------------


def policy_score(make_policy: Any, env_id: str, seed: int, n_missions: int, n_paper_starts: int,
                 exact: int = 0) -> tuple[float, float]:
    """(score, success rate) of a deterministic policy, lower is better: ``n_missions`` missions
    drawn from the mission ranges (the paper's case first) with the classical tuner's start widths
    (reset seeds ``seed..``), ``n_paper_starts`` randomized paper-case starts (``seed + 500..``) and,
    with ``exact``, the exact paper start (seed ``seed``). The score is
    :func:`agents.evaluation.scores.score` (success-weighted mission time, min, with a failure counted
    as ``max_time_min`` + 50..100). ``make_policy(family_params)`` returns the policy (see
    :func:`agents.evaluation.rollout.run_policy`)."""

    sc = env_scenario(env_id)
    missions, rand = training_set(sc, n_missions, seed)
    res = run_training_set(make_policy, sc, missions, rand, 1, seed, n_paper_starts, exact)
    if not res:
        raise ValueError("n_missions + n_paper_starts + exact must be >= 1")
    return score(res, make_params(sc).max_time_min), float(np.mean([r[0] for r in res]))


def policy_scores(make_policy: Any, env_id: str, seed: int, n_missions: int, n_paper_starts: int, replicas: int,
                  exact: int = 0) -> list[tuple[float, float]]:
    """:func:`policy_score` of each of ``replicas`` policies flown in one batch (the same episodes;
    ``make_policy(family_params)`` returns a policy with ``set_replicas``, see
    :func:`agents.evaluation.rollout.run_policy`), in replica order."""
    sc = env_scenario(env_id)
    missions, rand = training_set(sc, n_missions, seed)
    res = run_training_set(make_policy, sc, missions, rand, 1, seed, n_paper_starts, exact, replicas=replicas)
    if not res:
        raise ValueError("n_missions + n_paper_starts + exact must be >= 1")
    max_t = make_params(sc).max_time_min
    return [(score(r, max_t), float(np.mean([e[0] for e in r]))) for r in res]


def validation_scores(make_policy: Any, env_id: str, replicas: int,
                      n_missions: int = VALIDATION_MISSIONS) -> list[tuple[float, float]]:
    """:func:`validation_score` of each of ``replicas`` policies flown in one batch (:func:`policy_scores`)."""
    check_validation_missions(n_missions)
    return policy_scores(make_policy, env_id, VALIDATION_SEED, n_missions, VALIDATION_PAPER_STARTS, replicas, exact=1)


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


def run_training_set(make_policy, scenario: str, missions, rand, n_starts: int, seed: int, paper_starts: int = 0,
                     exact: int = 0, deadline_min: float | None = None, replicas: int | None = None) -> list:
    """:func:`run_policy` over a tuning or validation set: the missions x ``n_starts`` (reset seeds
    ``seed..``, half-widths ``rand``), ``paper_starts`` randomized paper-case starts
    (:data:`PAPER_RANDOMIZE`, seeds ``seed + 500..``) and the exact paper start counted ``exact`` times.
    With ``replicas`` R (:func:`run_policy`'s), a list of R such result lists, one per replica."""
    r = replicas or 1
    parts, times = [], []
    if missions:
        parts.append(Part(missions, n_starts, seed, rand))
        times.append(1)
    paper = [paper_case(scenario)]
    if paper_starts:
        parts.append(Part(paper, paper_starts, seed + 500, PAPER_RANDOMIZE[scenario]))
        times.append(1)
    if exact:
        parts.append(Part(paper, 1, seed, {k: 0.0 for k in rand}))
        times.append(exact)
    out: list[list] = [[] for _ in range(r)]
    if not parts:
        return out if replicas is not None else out[0]
    # One env batch for every part (run_parts: the same episodes as a run of each).
    for count, res in zip(times, run_parts(make_policy, scenario, parts, deadline_min, r)):
        n = len(res) // r
        for k in range(r):
            out[k] += count * res[k * n:(k + 1) * n]
    return out if replicas is not None else out[0]
