"""Fuzz soak of the tether envs: random actions, random valid kwargs and randomize widths, and
adversarial starts, through ``gymnasium.make`` and ``gymnasium.make_vec``.

Run:  python benchmarks/fuzz_soak.py [--steps N] [--vector-steps N] [--num-envs N] [--seed S]

It prints the steps run and every finding it met:

* ``exception``: anything raised by ``reset`` or ``step`` of an env whose constructor accepted
  its kwargs (a constructor's ValueError is a refusal, counted apart: the samplers below aim at
  valid kwargs, so many refusals would mean they drifted);
* ``non_finite``: a NaN or inf in an observation, a reward or any numeric info value;
* ``out_of_bounds``: an observation outside ``observation_space`` (or, for the vector env, a row
  outside ``single_observation_space``), or one that is no tether state (``sin^2 Theta + cos^2
  Theta`` = obs[3]^2 + obs[4]^2 away from 1, e.g. an env left all-zero);
* ``spurious_failure``: an episode of an accepted start that ends ``non_finite``, at any step (the
  integrator re-plans its substeps within a hold, so no accepted start should diverge).

The exit code is 1 when there are findings. The short form of the test suite
(``tests/test_fuzz_soak.py``) runs :func:`soak` for a few thousand seeded steps and asserts that
there are none; the long form is this script with a large ``--steps``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402

import tether_env  # noqa: E402,F401  (registers the env ids)
from tether_env.envs import core  # noqa: E402

ENV_IDS = ("TetherDeploy-v0", "TetherRetrieve-v0")
SCENARIO = {"TetherDeploy-v0": "deploy", "TetherRetrieve-v0": "retrieve"}


@dataclass
class Finding:
    kind: str  # exception | non_finite | out_of_bounds | spurious_failure
    where: str  # "single TetherDeploy-v0" / "vector TetherRetrieve-v0 env 3"
    detail: str
    context: dict[str, Any]

    def line(self) -> str:
        return f"[{self.kind}] {self.where}: {self.detail} | {self.context}"


@dataclass
class Report:
    single_steps: int = 0
    vector_steps: int = 0  # batched steps
    vector_env_steps: int = 0  # steps summed over the envs of the batches
    episodes: int = 0
    starts: int = 0  # resets
    constructed: int = 0  # envs built (refusals not counted)
    refused_kwargs: int = 0
    refused_options: int = 0  # resets refused with a ValueError for their randomize widths
    reasons: Counter = field(default_factory=Counter)
    findings: list[Finding] = field(default_factory=list)

    def add(self, kind: str, where: str, detail: str, **context: Any) -> None:
        self.findings.append(Finding(kind, where, detail, context))

    def summary(self) -> str:
        kinds = Counter(f.kind for f in self.findings)
        return (f"fuzz soak: {self.single_steps} single-env steps, {self.vector_steps} vector steps "
                f"({self.vector_env_steps} env-steps), {self.starts} starts, {self.episodes} episodes ended "
                f"{dict(sorted(self.reasons.items()))}, {self.constructed} envs built, {self.refused_kwargs} kwarg "
                f"sets and {self.refused_options} reset widths refused; "
                f"{len(self.findings)} findings {dict(sorted(kinds.items()))}")


# ---------------------------------------------------------------------------------------------
# Random valid kwargs, widths and adversarial starts
# ---------------------------------------------------------------------------------------------
def _loguniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def random_kwargs(rng: np.random.Generator, env_id: str) -> dict[str, Any]:
    """A random subset of kwargs with values inside their documented valid ranges."""
    base = core.make_params(SCENARIO[env_id])
    deploy = base.l0_km < base.lm_km
    choices = {
        "control_interval_min": lambda: _loguniform(rng, 0.02, 1.0),
        "max_time_min": lambda: float(rng.uniform(2.0, 300.0)),
        "mass_kg": lambda: _loguniform(rng, 10.0, 1000.0),
        "step_rate": lambda: _loguniform(rng, 0.02, 0.2),
        "tension_max_N": lambda: float(rng.uniform(50.0, 500.0)),
        "inclination_deg": lambda: float(rng.uniform(0.0, 180.0)),
        "raan_deg": lambda: float(rng.uniform(0.0, 360.0)),
        "arg_lat0_deg": lambda: float(rng.uniform(0.0, 360.0)),
        "lm_km": lambda: float(rng.uniform(20.0, 150.0) if deploy else rng.uniform(0.5, 5.0)),
        "phi_max_deg": lambda: float(rng.uniform(30.0, 89.0)),
        "k": lambda: base.gains.k * _loguniform(rng, 0.5, 2.0),
        "a2": lambda: base.gains.a2 * _loguniform(rng, 0.5, 2.0),
    }
    names = list(choices)
    picked = rng.choice(len(names), size=int(rng.integers(0, 5)), replace=False)
    kw = {names[i]: choices[names[i]]() for i in sorted(picked)}
    if rng.random() < 0.1:
        # Edges: a mission length close to the start, a huge orbit radius or
        # initial rate. Either the observations stay in bounds or the constructor refuses them.
        edge = int(rng.integers(3))
        if edge == 0:
            kw["lm_km"] = float(base.l0_km * rng.uniform(1.05, 1.5) if deploy else base.l0_km * rng.uniform(0.9, 0.999))
        elif edge == 1:
            kw["r0_km"] = _loguniform(rng, 7e3, 1e9)
        else:
            # Large, or far beyond any tether (asinh(Theta') leaves the obs bounds past ~1e21 deg/min).
            # Rates in between are valid but make every step take ~1e6 RK4 substeps: skipped here.
            kw["thetadot0_deg_per_min"] = _loguniform(rng, 1e2, 1e4) if rng.random() < 0.5 else _loguniform(rng, 1e20, 1e30)
    if rng.random() < 0.6:
        kw["randomize"] = random_widths(rng, env_id, kw)
    return kw


def random_widths(rng: np.random.Generator, env_id: str, kw: dict[str, Any]) -> dict[str, float]:
    """Randomize half-widths that always give a valid start: the length stays well inside
    (l_min, l_max) and phi inside the phi limit."""
    p = core.make_params(SCENARIO[env_id], **{k: v for k, v in kw.items() if k != "randomize"})
    l_room = min(p.l0_km - p.l_min_km, p.l_max_km - p.l0_km)
    phi0_deg = abs(p.init_physical[4])  # (l, ldot, Theta, Theta', phi, phi') in km, min, deg
    return {
        "l_km": float(rng.uniform(0.0, 0.5) * l_room),
        "ldot_km_per_min": float(rng.uniform(0.0, 2.0)),
        "theta_deg": float(rng.uniform(0.0, 90.0)),
        "thetadot_deg_per_min": float(rng.uniform(0.0, 50.0)),
        "phi_deg": float(rng.uniform(0.0, 0.9) * (p.phi_max_deg - phi0_deg)),
        "phidot_deg_per_min": float(rng.uniform(0.0, 50.0)),
    }


def adversarial_options(rng: np.random.Generator, env) -> dict[str, Any]:
    """Reset options near the edges: phi close to its limit, large rates."""
    p = env.unwrapped.params if hasattr(env, "unwrapped") else env.params
    return {"randomize": {
        "l_km": 0.0,
        "ldot_km_per_min": float(rng.uniform(0.0, 20.0)),
        "theta_deg": float(rng.uniform(0.0, 180.0)),
        "thetadot_deg_per_min": float(rng.uniform(50.0, 300.0)),
        "phi_deg": float(rng.uniform(0.75, 0.99) * (p.phi_max_deg - abs(p.init_physical[4]))),
        "phidot_deg_per_min": float(rng.uniform(50.0, 300.0)),
    }}


def random_actions(rng: np.random.Generator, n: int, shape: tuple[int, ...]) -> np.ndarray:
    """n actions: uniform, bang-bang runs, or out-of-range finite values (documented as clipped)."""
    mode = rng.random()
    if mode < 0.5:
        a = rng.uniform(-1.0, 1.0, size=(n, *shape))
    elif mode < 0.85:
        a = np.broadcast_to(rng.choice([-1.0, 1.0], size=(1, *shape)), (n, *shape)).copy()
    else:
        a = rng.uniform(-3.0, 3.0, size=(n, *shape))
    return a.astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Checks
# ---------------------------------------------------------------------------------------------
def _check_obs(rep: Report, where: str, obs: np.ndarray, space, ctx: dict[str, Any]) -> None:
    o = np.asarray(obs)
    if o.dtype != np.float32 or o.shape != space.shape:
        rep.add("out_of_bounds", where, f"obs dtype/shape {o.dtype}{o.shape}, space {space.dtype}{space.shape}", **ctx)
        return
    bad = ~np.isfinite(o)
    for i in np.flatnonzero(bad):
        rep.add("non_finite", where, f"obs[{i}] = {o[i]}", **ctx)
    out = ~bad & ((o < space.low) | (o > space.high))
    for i in np.flatnonzero(out):
        rep.add("out_of_bounds", where, f"obs[{i}] = {o[i]:.6g} outside [{space.low[i]:.6g}, {space.high[i]:.6g}]", **ctx)
    if not bad[3:5].any() and abs(float(o[3]) ** 2 + float(o[4]) ** 2 - 1.0) > 1e-3:
        rep.add("out_of_bounds", where, f"obs[3:5] = ({o[3]:.3g}, {o[4]:.3g}) is no (sin, cos) pair", **ctx)


def _check_scalar(rep: Report, where: str, name: str, value: Any, ctx: dict[str, Any]) -> None:
    if isinstance(value, (bool, np.bool_, str)):
        return
    try:
        x = float(value)
    except (TypeError, ValueError):
        rep.add("non_finite", where, f"{name} = {value!r} is not a number", **ctx)
        return
    if not math.isfinite(x):
        rep.add("non_finite", where, f"{name} = {x}", **ctx)


def _check_info(rep: Report, where: str, info: dict, ctx: dict[str, Any], row: int | None = None) -> None:
    for key, value in info.items():
        if key.startswith("_"):
            continue
        if row is not None:
            arr = np.asarray(value)
            if arr.dtype.kind in "fc" or arr.dtype.kind in "iu":
                if not np.isfinite(arr[row]):
                    rep.add("non_finite", where, f"info[{key!r}] = {arr[row]}", **ctx)
            continue
        _check_scalar(rep, where, f"info[{key!r}]", value, ctx)


def _suspect_rows(obs: np.ndarray, reward: np.ndarray, info: dict, space) -> np.ndarray:
    """Rows of a vector step that any check of :func:`_check_obs`, :func:`_check_scalar` or
    :func:`_check_info` could flag (a superset: a wrong dtype or shape flags every row)."""
    o = np.asarray(obs)
    n = o.shape[0]
    if o.dtype != np.float32 or o.shape[1:] != space.shape:
        return np.ones(n, dtype=bool)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(o).all(axis=1) | ((o < space.low) | (o > space.high)).any(axis=1)
        bad |= np.abs(o[:, 3].astype(np.float64) ** 2 + o[:, 4].astype(np.float64) ** 2 - 1.0) > 1e-3
    r = np.asarray(reward)
    bad |= ~np.isfinite(r.astype(np.float64)) if r.dtype.kind in "fciu" else True
    for key, value in info.items():
        arr = np.asarray(value)
        if not key.startswith("_") and arr.dtype.kind in "fciu" and arr.shape[:1] == (n,):
            bad |= ~np.isfinite(arr.astype(np.float64)).reshape(n, -1).all(axis=1)
    return bad


# ---------------------------------------------------------------------------------------------
# Single env
# ---------------------------------------------------------------------------------------------
def soak_single(rep: Report, rng: np.random.Generator, steps: int, p_adversarial: float = 0.3,
                max_episode_steps: int | None = None) -> None:
    """Episodes of ``gymnasium.make`` envs with random kwargs until ``steps`` steps have run.

    ``max_episode_steps`` cuts episodes short (a reset mid-episode), for more starts per step.
    """
    while rep.single_steps < steps:
        env_id = ENV_IDS[int(rng.integers(len(ENV_IDS)))]
        try:
            kw = random_kwargs(rng, env_id)
            env = gym.make(env_id, **kw)
        except ValueError:
            rep.refused_kwargs += 1
            continue
        rep.constructed += 1
        where = f"single {env_id}"
        n_episodes = int(rng.integers(1, 4))
        for _ in range(n_episodes):
            seed = int(rng.integers(2**31))
            options = adversarial_options(rng, env) if rng.random() < p_adversarial else None
            ctx = {"kwargs": kw, "seed": seed, "options": options}
            budget = steps if max_episode_steps is None else min(steps, rep.single_steps + max_episode_steps)
            if not _run_single_episode(rep, rng, env, where, ctx, budget):
                break
            if rep.single_steps >= steps:
                break
        env.close()


def _run_single_episode(rep: Report, rng, env, where: str, ctx: dict[str, Any], budget: int,
                        actions: np.ndarray | None = None) -> bool:
    """One episode; False when it raised (the env is then not used again)."""
    rep.starts += 1
    try:
        obs, info = env.reset(seed=ctx["seed"], options=ctx["options"])
    except ValueError as exc:
        if not (ctx["options"] or {}).get("randomize"):
            rep.add("exception", where, f"reset: {type(exc).__name__}: {exc}", **ctx)
        else:  # widths that cannot give a valid start are refused with a clear error: a clean answer
            rep.refused_options += 1
        return False
    except Exception as exc:  # noqa: BLE001 - every other exception is a finding
        rep.add("exception", where, f"reset: {type(exc).__name__}: {exc}", **ctx)
        return False
    _check_obs(rep, where, obs, env.observation_space, {**ctx, "step": 0})
    _check_info(rep, where, info, {**ctx, "step": 0})
    k = 0
    plan = iter(())
    while True:
        if actions is not None:
            if k >= len(actions):
                return True
            a = actions[k]
        else:
            a = next(plan, None)
            if a is None:
                plan = iter(random_actions(rng, int(rng.integers(1, 40)), env.action_space.shape))
                a = next(plan)
        k += 1
        sctx = {**ctx, "step": k}
        try:
            obs, reward, term, trunc, info = env.step(a)
        except Exception as exc:  # noqa: BLE001
            rep.single_steps += 1
            rep.add("exception", where, f"step: {type(exc).__name__}: {exc}", **sctx)
            return False
        rep.single_steps += 1
        _check_obs(rep, where, obs, env.observation_space, sctx)
        _check_scalar(rep, where, "reward", reward, sctx)
        _check_info(rep, where, info, sctx)
        if term or trunc:
            reason = info.get("termination_reason", "") or ("truncated" if trunc else "?")
            rep.reasons[reason] += 1
            rep.episodes += 1
            if reason == "non_finite":
                rep.add("spurious_failure", where, f"non_finite at step {k} of an episode", **sctx)
            return True
        if rep.single_steps >= budget and actions is None:
            return True


# ---------------------------------------------------------------------------------------------
# Vector env
# ---------------------------------------------------------------------------------------------
def soak_vector(rep: Report, rng: np.random.Generator, steps: int, num_envs: int = 8,
                p_adversarial: float = 0.3) -> None:
    """``gymnasium.make_vec`` envs with random kwargs, random partial resets, ``steps`` batched steps."""
    while rep.vector_steps < steps:
        env_id = ENV_IDS[int(rng.integers(len(ENV_IDS)))]
        n = int(rng.integers(1, num_envs + 1))
        try:
            kw = random_kwargs(rng, env_id)
            venv = gym.make_vec(env_id, num_envs=n, **kw)
        except ValueError:
            rep.refused_kwargs += 1
            continue
        rep.constructed += 1
        where = f"vector {env_id} (num_envs={n})"
        seed = int(rng.integers(2**31))
        ctx = {"kwargs": kw, "seed": seed, "num_envs": n}
        try:
            _run_vector(rep, rng, venv, where, ctx, min(steps, rep.vector_steps + int(rng.integers(50, 400))),
                        p_adversarial)
        except Exception as exc:  # noqa: BLE001
            rep.add("exception", where, f"{type(exc).__name__}: {exc}", **ctx)
        venv.close()


def _first_reset(rep: Report, rng, venv, where: str, ctx: dict[str, Any]):
    n = venv.num_envs
    rep.starts += n
    if n > 1 and rng.random() < 0.3:  # a partial first reset
        mask = rng.random(n) < 0.5
        mask[int(rng.integers(n))] = True
        if not mask.all():
            ctx["first_reset_mask"] = mask.tolist()
            try:
                return venv.reset(seed=ctx["seed"], options={"reset_mask": mask})
            except ValueError:
                ctx["first_reset_mask"] = "refused"  # refusing it is a clean answer
    return venv.reset(seed=ctx["seed"])


def _run_vector(rep: Report, rng, venv, where: str, ctx: dict[str, Any], until: int, p_adversarial: float) -> None:
    space = venv.single_observation_space
    n = venv.num_envs
    try:
        obs, info = _first_reset(rep, rng, venv, where, ctx)
    except Exception as exc:  # noqa: BLE001
        rep.add("exception", where, f"reset: {type(exc).__name__}: {exc}", **ctx)
        return
    ep_steps = np.zeros(n, dtype=np.int64)
    for i in range(n):
        _check_obs(rep, f"{where} env {i}", obs[i], space, {**ctx, "step": 0})
        _check_info(rep, f"{where} env {i}", info, {**ctx, "step": 0}, row=i)
    done = np.zeros(n, dtype=bool)
    k = 0
    while rep.vector_steps < until:
        if rng.random() < 0.02:  # a partial reset of some envs mid-run, sometimes adversarial
            mask = rng.random(n) < 0.5
            if mask.any():
                opts = {"reset_mask": mask}
                if rng.random() < p_adversarial:
                    opts.update(adversarial_options(rng, venv))
                rctx = {**ctx, "step": k, "reset_mask": mask.tolist(), "options": {k_: v for k_, v in opts.items() if k_ != "reset_mask"}}
                try:
                    obs, info = venv.reset(options=opts)
                except ValueError as exc:
                    if "randomize" in opts:  # refused widths: a clean answer; the env is not used again
                        rep.refused_options += 1
                    else:
                        rep.add("exception", where, f"partial reset: {type(exc).__name__}: {exc}", **rctx)
                    return
                except Exception as exc:  # noqa: BLE001
                    rep.add("exception", where, f"partial reset: {type(exc).__name__}: {exc}", **rctx)
                    return
                ep_steps[mask] = 0
                done[mask] = False
                rep.starts += int(mask.sum())
                for i in np.flatnonzero(mask):
                    _check_obs(rep, f"{where} env {i}", obs[i], space, rctx)
        a = random_actions(rng, 1, venv.single_action_space.shape)[0]
        actions = np.broadcast_to(a, (n, *a.shape)).copy() if rng.random() < 0.5 else \
            random_actions(rng, n, venv.single_action_space.shape)
        k += 1
        sctx = {**ctx, "step": k}
        try:
            obs, reward, term, trunc, info = venv.step(actions)
        except Exception as exc:  # noqa: BLE001
            rep.vector_steps += 1
            rep.add("exception", where, f"step: {type(exc).__name__}: {exc}", **sctx)
            return
        rep.vector_steps += 1
        rep.vector_env_steps += n
        stepped = ~done  # NEXT_STEP autoreset: envs done last step were reset by this one
        ep_steps[stepped] += 1
        ep_steps[done] = 0
        reasons = info.get("termination_reason")
        ended = stepped & (np.asarray(term) | np.asarray(trunc))
        # The row checks, only on rows that a whole-batch check flags (the same findings, faster).
        for i in np.flatnonzero(_suspect_rows(obs, reward, info, space) | ended):
            w = f"{where} env {i}"
            _check_obs(rep, w, obs[i], space, sctx)
            _check_scalar(rep, w, "reward", reward[i], sctx)
            _check_info(rep, w, info, sctx, row=i)
            if ended[i]:
                reason = (str(reasons[i]) if reasons is not None else "") or ("truncated" if trunc[i] else "?")
                rep.reasons[reason] += 1
                rep.episodes += 1
                if reason == "non_finite":
                    rep.add("spurious_failure", w, f"non_finite at step {ep_steps[i]} of an episode", **sctx)
        done = np.asarray(term) | np.asarray(trunc)


# ---------------------------------------------------------------------------------------------
# Fixed adversarial scenarios (always run)
# ---------------------------------------------------------------------------------------------
def soak_fixed(rep: Report) -> None:
    """The known reproductions: a step through phi = 90 deg with a full-tension hold, single
    and vector, and a partial first vector reset (item 6)."""
    opts = {"randomize": {"phi_deg": 60.0, "phidot_deg_per_min": 100.0}}
    env = gym.make("TetherDeploy-v0")
    ctx = {"kwargs": {}, "seed": 0, "options": opts, "case": "phi through 90 deg"}
    _run_single_episode(rep, None, env, "single TetherDeploy-v0", ctx, 0, actions=np.ones((1105, 1), np.float32))
    env.close()
    venv = gym.make_vec("TetherDeploy-v0", num_envs=4)
    where = "vector TetherDeploy-v0 (num_envs=4)"
    ctx = {"seed": 0, "options": opts, "case": "phi through 90 deg"}
    try:
        obs, info = venv.reset(seed=0, options=opts)
        reported = np.zeros(4, dtype=bool)
        for k in range(1, 1106):
            obs, reward, term, trunc, info = venv.step(np.ones((4, 1), np.float32))
            rep.vector_steps += 1
            rep.vector_env_steps += 4
            for i in range(4):
                if reported[i]:
                    continue
                before = len(rep.findings)
                _check_obs(rep, f"{where} env {i}", obs[i], venv.single_observation_space, {**ctx, "step": k})
                _check_scalar(rep, f"{where} env {i}", "reward", reward[i], {**ctx, "step": k})
                _check_info(rep, f"{where} env {i}", info, {**ctx, "step": k}, row=i)
                l_km = float(np.asarray(info["l_km"])[i])
                if l_km > 1e6:  # l_km = 2.4e75 was returned
                    rep.add("out_of_bounds", f"{where} env {i}", f"info['l_km'] = {l_km:.3g} (state blew up)", **ctx, step=k)
                reported[i] = len(rep.findings) > before  # one report per env is enough here
    except Exception as exc:  # noqa: BLE001
        rep.add("exception", where, f"{type(exc).__name__}: {exc}", **ctx)
    venv.close()
    venv = gym.make_vec("TetherRetrieve-v0", num_envs=3)
    where = "vector TetherRetrieve-v0 (num_envs=3)"
    ctx = {"seed": 1, "case": "partial first reset", "reset_mask": [True, False, False]}
    try:
        try:
            obs, info = venv.reset(seed=1, options={"reset_mask": np.array([True, False, False])})
            for i in range(3):
                _check_obs(rep, f"{where} env {i}", obs[i], venv.single_observation_space, {**ctx, "step": 0})
        except ValueError:
            obs, info = venv.reset(seed=1)  # refusing a partial first reset is a clean answer
        obs, reward, term, trunc, info = venv.step(np.zeros((3, 1), np.float32))
        rep.vector_steps += 1
        rep.vector_env_steps += 3
        for i in range(3):
            _check_obs(rep, f"{where} env {i}", obs[i], venv.single_observation_space, {**ctx, "step": 1})
            if term[i] and str(info["termination_reason"][i]) == "non_finite":
                rep.add("spurious_failure", f"{where} env {i}", "non_finite on the first step", **ctx)
    except Exception as exc:  # noqa: BLE001
        rep.add("exception", where, f"{type(exc).__name__}: {exc}", **ctx)
    venv.close()


def soak(steps: int = 3000, vector_steps: int = 300, num_envs: int = 8, seed: int = 0,
         fixed: bool = True, max_episode_steps: int | None = 400) -> Report:
    """Run the soak; deterministic for a given seed. Returns the :class:`Report`.

    ``steps`` single-env steps and ``vector_steps`` batched steps of random episodes (each cut
    after ``max_episode_steps``; None: run to the end), after the fixed scenarios (``fixed``).
    """
    rep = Report()
    rng = np.random.default_rng(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the passive env checker's warnings repeat the findings
        with np.errstate(all="ignore"):
            if fixed:
                soak_fixed(rep)
            soak_single(rep, rng, rep.single_steps + steps, max_episode_steps=max_episode_steps)
            soak_vector(rep, rng, rep.vector_steps + vector_steps, num_envs=num_envs)
    return rep


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="fuzz_soak.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=100_000, help="single-env steps (default: %(default)s)")
    ap.add_argument("--vector-steps", type=int, default=10_000, help="batched vector steps (default: %(default)s)")
    ap.add_argument("--num-envs", type=int, default=16, help="largest vector size drawn (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="seed of every random draw (default: %(default)s)")
    ap.add_argument("--max-episode-steps", type=int, default=3000,
                    help="cut single-env episodes after this many steps (default: %(default)s)")
    ap.add_argument("--max-print", type=int, default=1000, help="findings printed in full (default: %(default)s)")
    args = ap.parse_args(argv)
    for name in ("steps", "vector_steps", "num_envs", "max_episode_steps", "max_print"):
        lo = 1 if name in ("num_envs", "max_episode_steps") else 0
        if getattr(args, name) < lo:
            ap.error(f"--{name.replace('_', '-')} must be >= {lo}, got {getattr(args, name)}")
    t0 = time.perf_counter()
    rep = soak(args.steps, args.vector_steps, args.num_envs, args.seed, max_episode_steps=args.max_episode_steps)
    for f in rep.findings[: args.max_print]:
        print(f.line())
    if len(rep.findings) > args.max_print:
        print(f"... and {len(rep.findings) - args.max_print} more")
    print(rep.summary())
    print(f"({time.perf_counter() - t0:.1f} s)")
    return 1 if rep.findings else 0


if __name__ == "__main__":
    raise SystemExit(main())
