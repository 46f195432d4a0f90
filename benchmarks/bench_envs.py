"""Speed of the tether envs next to Gymnasium/SB3 references, and the integrator's cost vs accuracy.

Run:  python benchmarks/bench_envs.py [--quick] [--write | --out FILE]

Prints the tables; writes markdown only when asked: ``--write`` replaces the committed
BENCHMARKS.md next to the README, ``--out FILE`` writes FILE instead.

Every row is measured side by side in the same run; rates are medians over repeats, and the
repeats interleave the rows being compared so that background load hits them alike.

1. Single env: steps/s of ``gymnasium.make("TetherDeploy-v0")`` and ``gymnasium.make("Pendulum-v1")``
   (both with Gymnasium's default wrappers) in the same loop with a fixed action, resetting at
   episode end.
2. Vector envs: env-steps/s of ``gymnasium.make_vec("TetherDeploy-v0", num_envs=N)`` (the batched
   TetherVectorEnv), of ``SyncVectorEnv`` over the single env, and of CartPole's own batched
   ``vector_entry_point`` (a ceiling: four Euler updates per step), over one whole deployment
   episode plus its autoreset (the fixed action 0 ends it, non-finite, at step 641).
3. SB3 PPO training steps/s: ``DummyVecEnv`` of ``Monitor(gym.make(...))`` against the batched
   adapter ``tether_env.sb3.make_vec_env``, with the split between rollout collection and gradient
   updates.
4. The RK4 integrator: error against DOP853 (rtol 1e-12, the same held tension) for one control
   interval and over a whole baseline deployment, and microseconds per control step, against
   ``step_rate``.
5. Where the single env's step time goes.

With ``--write`` (or ``--out``), the same text goes to a markdown file, atomically.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import platform
import pstats
import statistics
import sys
import time
import timeit
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import gymnasium as gym  # noqa: E402

import tether_env  # noqa: E402,F401
from agents import MissionFunctionPolicy  # noqa: E402
from tether_env import dynamics  # noqa: E402
from tether_env.atomic import write_text_atomic  # noqa: E402

ENV_ID = "TetherDeploy-v0"
ACTION = 0.0  # fixed action of the speed loops: half the tension range


# ---------------------------------------------------------------------------
def median(xs):
    return statistics.median(xs)


def fmt_rate(x):
    if x is None:
        return "n/a"
    if x >= 1e6:
        return f"{x / 1e6:.2f} M"
    if x >= 1e3:
        return f"{x / 1e3:.1f} k"
    return f"{x:.0f}"


def single_rate(env, n_steps):
    a = np.array([ACTION], dtype=np.float32)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return n_steps / (time.perf_counter() - t0)


def bench_single(quick):
    n_steps = 5000 if quick else 20000
    repeats = 3 if quick else 7
    envs = {"tether": gym.make(ENV_ID), "pendulum": gym.make("Pendulum-v1")}
    for e in envs.values():
        single_rate(e, 500)  # warm up
    rates = {k: [] for k in envs}
    for _ in range(repeats):
        for k, e in envs.items():
            rates[k].append(single_rate(e, n_steps))
    t, p = median(rates["tether"]), median(rates["pendulum"])
    ratios = [a / b for a, b in zip(rates["tether"], rates["pendulum"])]
    return {"tether": t, "pendulum": p, "ratio": median(ratios), "n_steps": n_steps, "repeats": repeats}


def vector_rate(make, action, n_steps):
    env = make()
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        env.step(action)
    dt = time.perf_counter() - t0
    env.close()
    return n_steps * env.num_envs / dt


def bench_vector(quick):
    ns = (1, 64, 1024, 8192)
    n_steps = 642  # one deployment episode with the fixed action (641 steps) + its autoreset
    repeats = 1 if quick else 3
    rows = {}
    for n in ns:
        kinds = {
            "tether_vector": (lambda n=n: gym.make_vec(ENV_ID, num_envs=n), np.full((n, 1), ACTION, np.float32)),
            "cartpole_vector": (
                lambda n=n: gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point"),
                np.ones(n, dtype=np.int64),
            ),
        }
        # SyncVectorEnv over the single env costs N single steps per step: only small N.
        if n <= (64 if quick else 1024):
            kinds["sync_vector"] = (
                lambda n=n: gym.vector.SyncVectorEnv([lambda: gym.make(ENV_ID) for _ in range(n)]),
                np.full((n, 1), ACTION, np.float32),
            )
        rates = {k: [] for k in kinds}
        for r in range(repeats if n < 1024 else max(1, repeats - 1)):
            for k, (make, action) in kinds.items():
                if k == "sync_vector" and n >= 1024 and r > 0:
                    continue  # ~20 s per repeat
                rates[k].append(vector_rate(make, action, n_steps))
        rows[n] = {k: median(v) for k, v in rates.items()}
    return rows, n_steps


def vector_rate_random(n=1024, n_warmup=300, n_steps=300, repeats=2):
    """TetherVectorEnv under uniform random actions, after a warm-up that desynchronizes the envs.

    Random tensions make tethers tumble and fail at random times, so every step mixes stiff and
    slow states and the per-env RK4 substep counts differ (up to ~6): the batch then pays numpy's
    per-call overhead once per substep of its slowest env. A worst case, like early RL training.
    """
    rates, subs = [], []
    for r in range(repeats):
        env = gym.make_vec(ENV_ID, num_envs=n)
        env.reset(seed=r)
        rng = np.random.default_rng(r)
        for _ in range(n_warmup):
            env.step(rng.uniform(-1, 1, (n, 1)).astype(np.float32))
        batch = env.batch
        subs.append(float(dynamics.substep_count_batch(batch.state, batch.params.dtau, batch.params.step_rate).max()))
        acts = rng.uniform(-1, 1, (n_steps, n, 1)).astype(np.float32)
        t0 = time.perf_counter()
        for a in acts:
            env.step(a)
        rates.append(n_steps * n / (time.perf_counter() - t0))
        env.close()
    return median(rates), max(subs)


def vector_breakdown(n=1024, n_steps=642):
    """Share of TetherVectorEnv.step's time in the integrator and in the info, at N envs."""
    from tether_env.envs import tether_vector as tv

    acc = {"integrator": 0.0, "info": 0.0}
    orig = {"hold": dynamics.step_hold_batch, "count": dynamics.substep_count_batch, "info": tv.TetherBatch.info_arrays}

    def timed(key, f):
        def g(*a, **k):
            t = time.perf_counter()
            r = f(*a, **k)
            acc[key] += time.perf_counter() - t
            return r
        return g

    dynamics.step_hold_batch = timed("integrator", orig["hold"])
    dynamics.substep_count_batch = timed("integrator", orig["count"])
    tv.TetherBatch.info_arrays = timed("info", orig["info"])
    try:
        env = gym.make_vec(ENV_ID, num_envs=n)
        env.reset(seed=0)
        a = np.full((n, 1), ACTION, np.float32)
        t0 = time.perf_counter()
        for _ in range(n_steps):
            env.step(a)
        total = time.perf_counter() - t0
        subs = 0
    finally:
        dynamics.step_hold_batch, dynamics.substep_count_batch = orig["hold"], orig["count"]
        tv.TetherBatch.info_arrays = orig["info"]
    # substeps per control step over the same episode (one env; all N are identical here)
    e = gym.make(ENV_ID)
    e.reset(seed=0)
    u = e.unwrapped
    for _ in range(n_steps - 1):
        subs += dynamics.substep_count(u.state, u.params.dtau, u.params.step_rate)
        _, _, te, tr, _ = e.step(a[0])
        if te or tr:
            break
    return {"us_per_step": total / n_steps * 1e6, "integrator": acc["integrator"] / total,
            "info": acc["info"] / total, "substeps": subs / (n_steps - 1)}


class _RolloutTimer:
    """SB3 callback timing rollout collection (the rest of learn() is mostly gradient updates)."""

    def __new__(cls):
        from stable_baselines3.common.callbacks import BaseCallback

        class T(BaseCallback):
            def __init__(self):
                super().__init__()
                self.rollout_s = 0.0

            def _on_rollout_start(self):
                self._t = time.perf_counter()

            def _on_rollout_end(self):
                self.rollout_s += time.perf_counter() - self._t

            def _on_step(self):
                return True

        return T()


def bench_ppo(quick):
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from tether_env.sb3 import make_vec_env

    # One thread: on a small machine torch's OpenMP threads contend with the env loop (and with any
    # background load) and can slow a 64x64 MLP down twentyfold.
    torch.set_num_threads(1)
    total = 4096 if quick else 8192
    repeats = 1 if quick else 2
    configs = {
        "DummyVecEnv, 8 envs": lambda: DummyVecEnv([lambda: Monitor(gym.make(ENV_ID)) for _ in range(8)]),
        "adapter, 8 envs": lambda: make_vec_env(ENV_ID, 8),
        "DummyVecEnv, 64 envs": lambda: DummyVecEnv([lambda: Monitor(gym.make(ENV_ID)) for _ in range(64)]),
        "adapter, 64 envs": lambda: make_vec_env(ENV_ID, 64),
    }
    out = {k: [] for k in configs}
    for _ in range(repeats):
        for k, make in configs.items():
            venv = make()
            venv.seed(0)
            n_envs = venv.num_envs
            # One rollout buffer of 2048 transitions, PPO's other defaults (batch 64, 10 epochs).
            model = PPO("MlpPolicy", venv, n_steps=2048 // n_envs, seed=0, device="cpu", verbose=0)
            timer = _RolloutTimer()
            t0 = time.perf_counter()
            model.learn(total_timesteps=total, callback=timer)
            dt = time.perf_counter() - t0
            out[k].append((model.num_timesteps / dt, model.num_timesteps / timer.rollout_s, timer.rollout_s / dt))
            venv.close()
    res = {k: tuple(median(x[i] for x in v) for i in range(3)) for k, v in out.items()}
    return res, total, torch.get_num_threads()


# ---------------------------------------------------------------------------
def _dop853_hold(state, t_hat, dtau):
    from scipy.integrate import solve_ivp

    sol = solve_ivp(lambda t, y: dynamics.rhs(y, t_hat), (0.0, dtau), np.asarray(state, float),
                    method="DOP853", rtol=1e-12, atol=1e-14)
    return sol.y[:, -1]


def _state_err(a, b):
    # Max-norm of the nondimensional state difference, Theta and phi in rad.
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))))


def bench_integrator(quick):
    from tether_env.envs import core

    env = gym.make(ENV_ID)
    p = env.unwrapped.params
    policy = MissionFunctionPolicy(env)
    obs, _ = env.reset(seed=0)
    states, tensions = [env.unwrapped.state], []
    while True:
        a, _ = policy.predict(obs)
        t_hat = core.action_to_tension_hat(float(np.clip(a[0], -1, 1)), p)
        obs, _, term, trunc, info = env.step(a)
        tensions.append(t_hat)
        states.append(env.unwrapped.state)
        if term or trunc:
            break
    n_ep = len(tensions)
    if quick:
        n_ep = min(n_ep, 300)
    # Reference: DOP853 through the whole episode with the same held tensions (open loop).
    ref = [np.asarray(states[0], float)]
    for k in range(n_ep):
        ref.append(_dop853_hold(ref[-1], tensions[k], p.dtau))
    ref = np.array(ref)
    sample = list(range(0, n_ep, max(1, n_ep // (20 if quick else 60))))
    one_ref = {k: _dop853_hold(states[k], tensions[k], p.dtau) for k in sample}
    rows = []
    for rate in (0.2, 0.1, 0.05, 0.02, 0.01):
        # one interval, from states along the closed-loop episode
        errs = []
        for k in sample:
            n = dynamics.substep_count(states[k], p.dtau, rate)
            errs.append(_state_err(dynamics.step_hold(states[k], tensions[k], p.dtau, n), one_ref[k]))
        # whole episode, open loop with the same tensions
        y = tuple(states[0])
        n_sub_total = 0
        max_l_err_m = 0.0
        t0 = time.perf_counter()
        for k in range(n_ep):
            n = dynamics.substep_count(y, p.dtau, rate)
            n_sub_total += n
            y = dynamics.step_hold(y, tensions[k], p.dtau, n)
        dt = time.perf_counter() - t0
        # the error pass (not timed)
        y = tuple(states[0])
        for k in range(n_ep):
            y = dynamics.step_hold(y, tensions[k], p.dtau, dynamics.substep_count(y, p.dtau, rate))
            max_l_err_m = max(max_l_err_m, abs(y[0] - ref[k + 1][0]) * p.length_scale_km * 1000.0)
        rows.append({
            "step_rate": rate, "step_err_max": max(errs), "step_err_med": median(errs),
            "episode_final_err": _state_err(y, ref[-1]), "episode_l_err_m": max_l_err_m,
            "us_per_step": dt / n_ep * 1e6, "substeps_per_step": n_sub_total / n_ep,
        })
    return rows, n_ep, info["termination_reason"] if n_ep == len(tensions) else f"first {n_ep} steps"


def bench_profile(quick):
    """Component costs of one single-env step (timeit, mid-episode state) and a cProfile summary."""
    from tether_env.envs import core

    env = gym.make(ENV_ID)
    u = env.unwrapped
    a = np.array([ACTION], dtype=np.float32)
    env.reset(seed=0)
    for _ in range(200):
        env.step(a)
    s, p = u.state, u.params
    n_sub = dynamics.substep_count(s, p.dtau, p.step_rate)
    number = 5000 if quick else 20000

    def t(fn):
        return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6

    comps = [
        ("integrator: substep_count + step_hold (1 substep here)",
         t(lambda: dynamics.step_hold(s, 0.3, p.dtau, dynamics.substep_count(s, p.dtau, p.step_rate)))),
        ("observation: core.observe", t(lambda: core.observe(s, 0.1, p))),
        ("reward/termination: potential + failure_code + in_box",
         t(lambda: (core.potential(s, p), core.failure_code(s, p), core.in_box(s, p)))),
        ("info: TetherEnv._info (incl. ground track)", t(lambda: u._info(s, 200, False, ""))),
    ]

    def loop():
        env.reset(seed=0)
        for _ in range(number):
            _, _, te, tr, _ = env.step(a)
            if te or tr:
                env.reset()

    pr = cProfile.Profile()
    pr.enable()
    loop()
    pr.disable()
    buf = io.StringIO()
    pstats.Stats(pr, stream=buf).sort_stats("tottime").print_stats(10)
    lines = [ln for ln in buf.getvalue().splitlines() if ln.strip()]
    start = next(i for i, ln in enumerate(lines) if ln.lstrip().startswith("ncalls"))
    prof = "\n".join(ln.replace(str(ROOT) + "/", "").replace(sys.prefix, "<py>") for ln in lines[start:start + 11])
    return comps, n_sub, prof


# ---------------------------------------------------------------------------
def machine():
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for ln in f:
                if ln.startswith("model name"):
                    cpu = ln.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import stable_baselines3
    import torch

    return (
        f"- platform: {platform.platform()}\n- CPU: {cpu or 'unknown'}; {os.cpu_count()} logical cores\n"
        f"- Python {platform.python_version()}, numpy {np.__version__}, gymnasium {gym.__version__}, "
        f"stable-baselines3 {stable_baselines3.__version__}, torch {torch.__version__}\n"
        f"- date: {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}"
    )


def write_atomic(path: Path, text: str) -> None:
    write_text_atomic(path, text)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="bench_envs.py", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and steps")
    ap.add_argument("--write", action="store_true",
                    help="write the results to BENCHMARKS.md next to the README (the committed file; "
                         "default: print only)")
    ap.add_argument("--out", default=None, help="write the results to this markdown file instead (implies --write)")
    return ap


def output_path(args: argparse.Namespace) -> Path | None:
    """Where to write the markdown: None unless --write or --out was given.

    The committed BENCHMARKS.md is replaced only on request, so that a --quick or exploratory run
    cannot overwrite the published full run.
    """
    if args.out is not None:
        return Path(args.out)
    return ROOT / "BENCHMARKS.md" if args.write else None


def main(argv=None):
    args = build_parser().parse_args(argv)
    out_path = output_path(args)
    quick = args.quick
    t_start = time.perf_counter()
    out = []

    def emit(s=""):
        print(s, flush=True)
        out.append(s)

    mode = "quick" if quick else "full"
    emit(f"# Benchmarks\n\n`python benchmarks/bench_envs.py{' --quick' if quick else ''}"
         f"{' --write' if out_path is not None else ''}` ({mode} run)\n")
    emit(machine())

    single = bench_single(quick)
    emit("\n## 1. Single env, through `gymnasium.make` (default wrappers), fixed action\n")
    emit(f"{single['n_steps']} steps per repeat, median of {single['repeats']} interleaved repeats.\n")
    emit("| env | steps/s |\n|---|---:|")
    emit(f"| TetherDeploy-v0 | {fmt_rate(single['tether'])} |")
    emit(f"| Pendulum-v1 | {fmt_rate(single['pendulum'])} |")
    emit(f"| **ratio TetherDeploy / Pendulum** | **{single['ratio']:.2f}x** |")

    vec, n_steps = bench_vector(quick)
    emit("\n## 2. Vector envs: env-steps/s\n")
    emit(f"{n_steps} steps from `reset(seed=0)` (one whole episode with action 0 and its autoreset), "
         "median of repeats. SyncVectorEnv only up to N = "
         f"{64 if quick else 1024} (it costs N single steps per step).\n")
    emit("| N | TetherVectorEnv (`make_vec`) | SyncVectorEnv(TetherDeploy) | speed-up | "
         "CartPole `vector_entry_point` (ceiling) | tether / CartPole |")
    emit("|---:|---:|---:|---:|---:|---:|")
    for n, r in vec.items():
        sync = r.get("sync_vector")
        speedup = f"{r['tether_vector'] / sync:.1f}x" if sync else "-"
        emit(f"| {n} | {fmt_rate(r['tether_vector'])} | {fmt_rate(sync)} | {speedup} | "
             f"{fmt_rate(r['cartpole_vector'])} | {r['tether_vector'] / r['cartpole_vector']:.2f} |")

    rnd_rate, rnd_sub = vector_rate_random(repeats=1 if quick else 2)
    emit(f"\nDesynchronized worst case, N = 1024, uniform random actions after 300 warm-up steps: "
         f"{fmt_rate(rnd_rate)} env-steps/s (the slowest env needed {rnd_sub:.0f} RK4 substeps; the batch "
         "loops once per substep of its slowest env, at numpy's per-call cost, on the envs still stepping). "
         "The rows above start all envs together with one fixed action, so their episodes stay in step.")

    bd = vector_breakdown()
    emit(f"\nAt N = 1024 (one instrumented run): {bd['us_per_step']:.0f} us per step, of which the RK4 integrator "
         f"(substep_count_batch + step_hold_batch, {bd['substeps']:.2f} substeps per control step on average over "
         f"the episode) {bd['integrator']:.0%} and the info arrays (incl. the ground track of every env) "
         f"{bd['info']:.0%}; the rest is observation, reward, termination and bookkeeping.")

    ppo, total, threads = bench_ppo(quick)
    emit("\n## 3. SB3 PPO training\n")
    emit(f"`PPO('MlpPolicy', venv, n_steps=2048 // n_envs)` (PPO defaults otherwise: batch 64, 10 epochs), "
         f"`learn({total})`, torch threads {threads}, CPU.\n")
    emit("| VecEnv | training steps/s | rollout-collection steps/s | share of time collecting |")
    emit("|---|---:|---:|---:|")
    for k, (train, coll, share) in ppo.items():
        emit(f"| {k} | {fmt_rate(train)} | {fmt_rate(coll)} | {share:.0%} |")
    base = ppo["DummyVecEnv, 8 envs"]
    a8 = ppo["adapter, 8 envs"]
    base64, a64 = ppo["DummyVecEnv, 64 envs"], ppo["adapter, 64 envs"]
    emit(f"\nAdapter vs DummyVecEnv: at 8 envs **{a8[0] / base[0]:.2f}x** training steps/s "
         f"({a8[1] / base[1]:.2f}x rollout collection); at 64 envs **{a64[0] / base64[0]:.2f}x** "
         f"({a64[1] / base64[1]:.2f}x rollout collection).")

    integ, n_ep, ep_end = bench_integrator(quick)
    emit("\n## 4. RK4 integrator: cost vs accuracy (against DOP853, rtol 1e-12, same held tension)\n")
    emit(f"Baseline (mission-function) deployment, {n_ep} control steps ({ep_end}). Errors are the max-norm of the "
         "nondimensional state (Lambda, Lambda', Theta, Theta', phi, phi'; rad). 'One step' starts from states "
         "along the episode; 'episode' replays the same tensions open loop from the initial state, so its "
         "error also contains the growth of early local errors along that trajectory (without the feedback of the "
         "closed loop).\n")
    emit("| step_rate | substeps / step | one step: max err | one step: median err | episode: final err | "
         "episode: max length err | us / control step |")
    emit("|---:|---:|---:|---:|---:|---:|---:|")
    for r in integ:
        mark = " (default)" if r["step_rate"] == dynamics.DEFAULT_STEP_RATE else ""
        emit(f"| {r['step_rate']}{mark} | {r['substeps_per_step']:.2f} | {r['step_err_max']:.1e} | "
             f"{r['step_err_med']:.1e} | {r['episode_final_err']:.1e} | {r['episode_l_err_m']:.2g} m | "
             f"{r['us_per_step']:.1f} |")

    comps, n_sub, prof = bench_profile(quick)
    emit("\n## 5. Where a single-env step goes (mid-episode state, step 200)\n")
    emit("| part | us |\n|---|---:|")
    for name, us in comps:
        emit(f"| {name} | {us:.2f} |")
    emit(f"\ncProfile of {'5000' if quick else '20000'} `gymnasium.make` steps with resets (top by own time):\n")
    emit("```\n" + prof + "\n```")

    # Goals
    emit("\n## Goals\n")
    v1024 = vec[1024]["tether_vector"]
    goals = [
        ("single env >= 0.25x Pendulum-v1", single["ratio"] >= 0.25, f"{single['ratio']:.2f}x"),
        ("TetherVectorEnv >= 1e6 env-steps/s at N = 1024", v1024 >= 1e6, f"{fmt_rate(v1024)}"),
        ("PPO with the adapter >= 2x DummyVecEnv at 8 envs", a8[0] / base[0] >= 2.0, f"{a8[0] / base[0]:.2f}x"),
        ("PPO with the adapter >= 2x DummyVecEnv at 64 envs", a64[0] / base64[0] >= 2.0,
         f"{a64[0] / base64[0]:.2f}x"),
    ]
    emit("| goal | met | measured |\n|---|:---:|---:|")
    for name, ok, val in goals:
        emit(f"| {name} | {'yes' if ok else 'no'} | {val} |")
    notes = []
    if not goals[1][1]:
        notes.append(
            f"- Vector env below 1e6 env-steps/s at N = 1024: the RK4 integrator itself takes "
            f"{bd['integrator']:.0%} of a batched step (four (6, N) right-hand sides per substep, "
            f"{bd['substeps']:.2f} substeps per control step over the episode: the stiff start of a deployment "
            f"takes 32 and the approach to the non-finite end up to ~40), and the per-step info "
            f"{bd['info']:.0%} (above all the ground track's geodetic conversion for every env). Both are "
            "numpy expressions of ~20-40 operations on N-vectors, where numpy's per-call overhead is still a "
            "large part at N = 1024 (the rate keeps rising with N: see N = 8192). Background load on this "
            "2-core machine moves these rates by up to +-30% between runs."
        )
    for (name, ok, _), (b, a), n_envs in zip(goals[2:], ((base, a8), (base64, a64)), (8, 64)):
        if ok:
            continue
        small = (
            f" At {n_envs} envs the batched core's collection is also slower than {n_envs} scalar envs "
            f"(x{a[1] / b[1]:.2f}): after the single-env speed-up (section 1) one single step costs about as "
            "much as a few numpy calls, while a batched step is a few hundred numpy calls whatever N "
            "(section 2, N = 1)." if a[1] < b[1] else
            f" The adapter does collect x{a[1] / b[1]:.1f} faster here."
        )
        notes.append(
            f"- {name}: not met. With PPO's default 10 epochs of minibatch 64, gradient updates take "
            f"{1 - b[2]:.0%} of DummyVecEnv's learn() time, and the policy's forward pass per step remains in "
            f"collection; a faster env only shortens the {b[2]:.0%} spent collecting, so by Amdahl's law "
            f"the speed-up of learn() is bounded by 1 / (1 - {b[2]:.2f}) = {1 / (1 - b[2]):.2f}x at these "
            "settings, whatever the env." + small
        )
    if notes:
        emit("\nWhat bounds the goals not met:\n")
        for n_ in notes:
            emit(n_)
    emit(f"\nTotal benchmark time: {time.perf_counter() - t_start:.0f} s.")
    if out_path is not None:
        write_atomic(out_path, "\n".join(out) + "\n")
        print(f"\nwrote {out_path}")
    else:
        print("\n(not written: pass --write to replace BENCHMARKS.md, or --out FILE)")


if __name__ == "__main__":
    main()
