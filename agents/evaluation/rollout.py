"""The episode runners: a policy over many episodes in one env batch, or over Gymnasium envs."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np

import tether_env  # noqa: F401  (registers the env ids)
from agents.evaluation.missions import family_params, strip_render_mode
from agents.evaluation.scores import REPORT_FAILURE_MIN, box_distance, episode_cost_min
from agents.rate_tracking import RateTrackingGains, RateTrackingPolicy
from tether_env.envs.core import make_params
from tether_env.envs.tether_vector import TetherBatch


def run_law(gains: RateTrackingGains, scenario: str, missions: Sequence[tuple[float, float]], n_starts: int,
            seed: int, randomize: dict | None = None, deadline_min: float | None = None) -> list[tuple[bool, float, int, float]]:
    """:func:`run_policy` of the rate-tracking law with ``gains``."""
    return run_policy(lambda fam: RateTrackingPolicy(fam, gains), scenario, missions, n_starts, seed, randomize,
                      deadline_min=deadline_min)


@dataclass(frozen=True)
class Part:
    """One block of episodes of :func:`run_parts`: ``n_starts`` seeded starts of each mission
    (``(l0_km, lm_km)``), drawn within the half-widths ``randomize`` (None: the family's), on reset
    seeds ``seed + i`` or, given ``seeds``, one per episode."""

    missions: Sequence[tuple[float, float]]
    n_starts: int
    seed: int
    randomize: dict | None = None
    seeds: Sequence[int] | None = None


def run_policy(make_policy, scenario: str, missions: Sequence[tuple[float, float]], n_starts: int,
               seed: int, randomize: dict | None = None,
               seeds: Sequence[int] | None = None,
               deadline_min: float | None = None, replicas: int = 1) -> list[tuple[bool, float, int, float]]:
    """Run ``n_starts`` seeded episodes of each mission under a policy, all in one env batch.

    ``make_policy(family_params)`` returns a policy whose ``predict(obs (N, OBS_DIM))`` gives
    ``(N, 1)`` actions (any policy of this project, deterministic). Returns ``(success, t_end_min,
    termination code, closest box distance)`` per episode, mission-major. Episodes run on the
    env's own batched step (missions set as ``options["mission"]`` would). ``seeds``: the reset
    seed of each episode instead of ``seed + i`` (so that episodes can share a start). A policy with
    a ``set_rows(idx)`` method is told, before each ``predict``, which episodes its rows are.
    ``deadline_min``: cut the episodes at this time (min), and give as the closest distance the
    least, over the episode, of the largest :func:`box_distance` over a hold window (0 only for a
    success), instead of the least of the step's own.
    ``replicas``: fly every episode this many times, replica-major (row ``r * n + i`` is replica
    ``r`` of episode ``i``), in the same batch; a policy with ``set_replicas(n)`` is told ``n``
    first (a policy that flies each replica with other weights, :class:`agents.harness.es`'s).
    The env's step, the box distance and the results are elementwise per row, so each replica's
    results are those of its own run.
    """
    [res] = run_parts(make_policy, scenario, [Part(missions, n_starts, seed, randomize, seeds)], deadline_min, replicas)
    return res


def run_parts(make_policy, scenario: str, parts: Sequence[Part], deadline_min: float | None = None,
              replicas: int = 1) -> list[list[tuple[bool, float, int, float]]]:
    """:func:`run_policy` of each of ``parts`` (their own missions, starts, seeds and widths), all
    flown in one env batch: one result list per part, each the list its own :func:`run_policy`
    gives, bit for bit.

    One batch steps the env once per control interval for every part, where separate runs step it
    once per part (the fixed numpy cost of a step is paid once). The policy is still called on each
    part's rows alone (a network's rounding can depend on its row count), unless it has a
    ``set_parts(starts)`` method: then it is told the offset of each part within a replica and
    called once per step on every row (:class:`agents.harness.es`'s heads split the rows themselves).
    Rows are replica-major over the parts in order: row ``r * n + starts[p] + i`` is replica ``r``
    of part ``p``'s episode ``i``, ``n`` the episodes of all parts.
    """
    check_deadline(scenario, deadline_min)
    if isinstance(replicas, bool) or not isinstance(replicas, int) or replicas < 1:
        raise ValueError(f"replicas must be an integer >= 1, got {replicas!r}")
    if not parts:
        raise ValueError("parts is empty: give at least one Part")
    fams = [family_params(scenario, p.randomize, deadline_min) for p in parts]
    ms: list[dict] = []
    seeds: list[int] = []
    widths: list[dict] = []
    starts: list[int] = []
    for p, f in zip(parts, fams):
        pm = [{"l0_km": m[0], "lm_km": m[1]} for m in p.missions for _ in range(p.n_starts)]
        if p.seeds is None:
            ps = [p.seed + i for i in range(len(pm))]
        elif len(p.seeds) != len(pm):
            raise ValueError(f"seeds must give one reset seed per episode ({len(pm)}), got {len(p.seeds)}")
        else:
            ps = [int(x) for x in p.seeds]
        starts.append(len(ms))
        ms += pm
        seeds += ps
        widths += [f.randomize] * len(pm)
    n1 = len(ms)
    ms, seeds, widths = ms * replicas, seeds * replicas, widths * replicas
    n = len(ms)
    fam = fams[0]  # the parts' families differ only in their start widths, which only the resets read
    b = TetherBatch(fam, n)
    b.seed_envs(list(range(n)), [int(x) for x in seeds])
    b.reset_envs(np.arange(n), ranges=widths, missions=ms)
    pol = make_policy(fam)
    if hasattr(pol, "set_replicas"):
        pol.set_replicas(n1)
    pooled = len(parts) == 1 or hasattr(pol, "set_parts")
    if len(parts) > 1 and pooled:
        pol.set_parts(np.array(starts))
    part_of = np.searchsorted(np.array(starts), np.arange(n) % n1, side="right") - 1
    alive = np.ones(n, dtype=bool)
    t_end, ok, reason = np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64)
    closest = np.full(n, np.inf)
    if deadline_min is not None:
        hold = np.full((fam.hold_steps, n), np.inf)  # the last hold window's distances
    with np.errstate(all="ignore"):
        while alive.any():
            idx = np.flatnonzero(alive)
            # While every episode runs, the batch steps whole (slices, not index copies of every
            # array: the same numbers, the env's step is elementwise per row).
            rows = None if idx.size == n else idx
            a = _predict(pol, b.obs, idx, None if pooled else part_of[idx])
            _, term, trunc = b.step(a, rows)
            d = box_distance(b.state if rows is None else b.state[:, idx], b._params(rows))
            if deadline_min is None:
                closest[idx] = np.minimum(closest[idx], d)
            else:
                hold[b.steps[idx] % fam.hold_steps, idx] = d
                closest[idx] = np.minimum(closest[idx], hold[:, idx].max(axis=0))
            done = term | trunc
            if done.any():
                end = idx[done]
                t_end[end] = b.steps[end] * fam.control_interval_min
                ok[end] = b.success[end]
                reason[end] = b.reason[end]
                alive[end] = False
    res = [(bool(ok[i]), float(t_end[i]), int(reason[i]), float(closest[i])) for i in range(n)]
    out = []
    for k, p in enumerate(parts):
        lo, hi = starts[k], (starts[k + 1] if k + 1 < len(starts) else n1)
        out.append([res[r * n1 + j] for r in range(replicas) for j in range(lo, hi)])
    return out


def _predict(pol: Any, obs: np.ndarray, idx: np.ndarray, part: np.ndarray | None) -> np.ndarray:
    # The actions of rows idx: one predict on them all, or (part given) one per part on its rows.
    if part is None:
        if hasattr(pol, "set_rows"):
            pol.set_rows(idx)
        return np.asarray(pol.predict(obs[idx], deterministic=True)[0]).reshape(len(idx), -1)[:, 0]
    a = None
    for k in np.unique(part):
        sel = np.flatnonzero(part == k)
        sub = idx[sel]
        if hasattr(pol, "set_rows"):
            pol.set_rows(sub)
        ak = np.asarray(pol.predict(obs[sub], deterministic=True)[0]).reshape(len(sub), -1)[:, 0]
        if a is None:
            a = np.empty(len(idx), dtype=ak.dtype)  # the policy's own dtype, as a run of one part steps it
        elif ak.dtype != a.dtype:
            raise TypeError(f"the policy gave {a.dtype} actions on one part and {ak.dtype} on another")
        a[sel] = ak
    return a


def check_deadline(scenario: str, deadline_min: float | None) -> None:
    """ValueError unless ``deadline_min`` is None or a finite time (min) longer than the hold."""
    hold_min = make_params(scenario).hold_min
    if deadline_min is not None and not (math.isfinite(deadline_min) and deadline_min > hold_min):
        raise ValueError(f"deadline_min must be a finite time (min) longer than the {hold_min:g}-min hold, got {deadline_min}")


HISTORY_KEYS = (
    "t_min", "l_km", "theta_deg", "phi_deg", "tension_N", "mission_function",
    "host_lat_deg", "host_lon_deg", "sub_lat_deg", "sub_lon_deg",
)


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

    A policy may have hooks: ``begin_episodes(env_id, env_kwargs, scenarios)`` is called before the
    resets (a policy that plans each start, :class:`agents.nmpc.NMPCPolicy`), ``set_rows(idx)``
    before each ``predict`` with the episodes its rows are, and ``action_dtype`` (default float32,
    the dtype of SB3's action space) is the dtype its actions are stepped in (float64: the env maps
    the action exactly as given).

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
    kw = strip_render_mode(env_kwargs)
    n = len(scenarios)
    if hasattr(policy, "begin_episodes"):
        policy.begin_episodes(env_id, kw, scenarios)
    act_dtype = np.dtype(getattr(policy, "action_dtype", np.float32))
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
            if hasattr(policy, "set_rows"):
                policy.set_rows(idx)
            a, _ = policy.predict(obs[idx], deterministic=True)
            o, r, end, info = stepper.step(idx, np.asarray(a, dtype=act_dtype).reshape(len(idx), -1))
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
            "mission_time_min": episode_cost_min(success, float(final["t_min"][i]), float(fam.max_time_min), REPORT_FAILURE_MIN),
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
        act = np.zeros((self.n, 1), dtype=actions.dtype)
        act[idx] = actions
        o, r, term, trunc, info = self.venv.step(act)
        return o[idx], r[idx], (term | trunc)[idx], {k: np.asarray(info[k])[idx] for k in _INFO_KEYS}

    def close(self) -> None:
        self.venv.close()


#: Info keys kept at each episode's last step.
_FINAL_KEYS = ("t_min", "l_km", "theta_deg", "phi_deg", "mission_function", "is_success", "termination_reason",
               "l0_km", "lm_km")
