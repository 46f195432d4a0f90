"""Time to solve, in one run: the recommended policies' rollout speed against the raw env, the toy
recipes' wall time and one ES generation's, with the machine's load average.

Run:  python benchmarks/time_to_solve.py [--missions 38] [--starts 10] [--repeats 3] [--popsize 10]
                                         [--es-missions 340] [--es-paper-starts 40] [--skip-recipes]

Rows (each printed with its command or setting, as a markdown table):

* rollout, per env: the env's recommended policy (:data:`agents.loading.RECOMMENDED`:
  ``selector_TetherDeploy-v0`` on deploy episodes, ``ppo_es_TetherRetrieve-v0`` on retrieval) through
  :func:`agents.evaluation.rollout.run_policy` on ``--missions`` x ``--starts`` episodes, against the
  raw batched env replaying the same actions on the same episodes
  (:func:`benchmarks.rollout_speed.measure`): env-steps/s of both and their ratio, median of
  ``--repeats`` interleaved repeats.
* recipe, per env: the wall time of ``python train.py recipe <env> --toy --out TMP``
  (:mod:`agents.harness.recipes`; every stage at toy size, in a fresh temporary directory).
* ES generation: the wall time of one generation of the shipped retrieval ES settings (popsize 10,
  340 missions, 40 paper starts, ES seed 5's generation-0 episodes; the shipped layer plus Gaussian
  steps of sigma 0.01): the candidates flown in one batch, as the engine's worker flies them, and
  in the same run each candidate alone, one after another (the reference; the scores must agree).

Torch runs on one intra-op thread (``--torch-threads``), as the CLIs and the ES workers do.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(HERE))

import rollout_speed  # noqa: E402

from agents.loading import PRETRAINED_DIR, RECOMMENDED  # noqa: E402

#: The shipped retrieval ES run's settings (agents/pretrained/ppo_es_TetherRetrieve-v0/command.txt).
ES_SEED, ES_SIGMA0 = 5, 0.01


def load_average() -> str:
    """The 1, 5 and 15 minute load averages, as ``os.getloadavg`` gives them."""
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def rollout_rows(n_missions: int, n_starts: int, repeats: int) -> list[tuple[str, str, str]]:
    """``(what, setting, figure)`` of each recommended policy's rollout against the replayed env."""
    rows = []
    for env_id in sorted(RECOMMENDED):
        policy = PRETRAINED_DIR / RECOMMENDED[env_id]
        res = rollout_speed.measure(env_id, policy, n_missions, n_starts, repeats, law=False)
        rate = {k: s / t for k, (s, t) in res.items()}
        setting = (f"`python benchmarks/rollout_speed.py --env {env_id} --missions {n_missions} --starts {n_starts} "
                   f"--repeats {repeats}`: {policy.name}, {n_missions * n_starts} episodes, {res['env'][0]} env steps")
        rows.append((f"rollout, {env_id}", setting,
                     f"{rate['policy']:,.0f} against {rate['env']:,.0f} env-steps/s: **{rate['policy'] / rate['env']:.2f}x**"))
    return rows


def recipe_rows() -> list[tuple[str, str, str]]:
    """``(what, command, wall time)`` of each toy recipe, run as a subprocess of this checkout."""
    rows = []
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    for env_id in sorted(RECOMMENDED):
        with tempfile.TemporaryDirectory(prefix="time_to_solve_") as tmp:
            out = Path(tmp) / "recipe"
            cmd = [sys.executable, "train.py", "recipe", env_id, "--toy", "--out", str(out)]
            t0 = time.perf_counter()
            done = subprocess.run(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            dt = time.perf_counter() - t0
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr[-2000:]}")
        rows.append((f"recipe, {env_id}", f"`python train.py recipe {env_id} --toy --out TMP`", f"{dt:.1f} s"))
    return rows


def es_generation_row(popsize: int, n_missions: int, n_paper: int) -> tuple[str, str, str]:
    """``(what, setting, wall times)`` of one ES generation of the shipped retrieval settings: the
    candidates flown in one batch as the engine flies them (:meth:`agents.harness.es._Candidate.score_batch`),
    against the reference in the same run, each candidate scored alone one after another
    (:meth:`~agents.harness.es._Candidate.score`); the scores must agree exactly."""
    from agents.evaluation.seeds import es_train_seed
    from agents.harness.es import _Candidate

    cand = _Candidate(PRETRAINED_DIR / RECOMMENDED["TetherRetrieve-v0"])
    x0 = cand.layer.get()
    rng = np.random.default_rng(0)
    xs = [x0 + ES_SIGMA0 * rng.standard_normal(x0.size) for _ in range(popsize)]
    seed = es_train_seed(ES_SEED, 0)
    t0 = time.perf_counter()
    alone = [cand.score(x, seed, n_missions, n_paper) for x in xs]
    t_alone = time.perf_counter() - t0
    t0 = time.perf_counter()
    batch = cand.score_batch(xs, seed, n_missions, n_paper)
    t_batch = time.perf_counter() - t0
    if batch != alone:
        raise RuntimeError("the batched generation's scores differ from the candidates' own runs")
    scores = [f for f, _ in batch]
    setting = (f"{cand.files.model.parent.name}'s layer + N(0, {ES_SIGMA0}^2) steps, popsize {popsize}, {n_missions} "
               f"missions + {n_paper} paper starts a candidate (ES seed {ES_SEED}, generation 0's episodes); the "
               f"engine's batch against one candidate after another, the same scores ({min(scores):.2f}..{max(scores):.2f} min)")
    return ("ES generation, TetherRetrieve-v0", setting,
            f"**{t_batch:.1f} s** batched against {t_alone:.1f} s one after another ({t_alone / t_batch:.2f}x)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", type=int, default=38, help="rollout rows: missions (paper's case first)")
    ap.add_argument("--starts", type=int, default=10, help="rollout rows: seeded starts per mission")
    ap.add_argument("--repeats", type=int, default=3, help="rollout rows: interleaved repeats (median)")
    ap.add_argument("--popsize", type=int, default=10, help="ES row: candidates in the generation")
    ap.add_argument("--es-missions", type=int, default=340, help="ES row: training missions per candidate")
    ap.add_argument("--es-paper-starts", type=int, default=40, help="ES row: randomized paper starts per candidate")
    ap.add_argument("--skip-recipes", action="store_true", help="leave out the toy recipes")
    ap.add_argument("--torch-threads", type=int, default=1, help="torch intra-op threads (0: torch's default)")
    args = ap.parse_args(argv)
    for name in ("missions", "starts", "repeats", "popsize"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.es_missions < 0 or args.es_paper_starts < 0 or args.es_missions + args.es_paper_starts < 1:
        ap.error("--es-missions and --es-paper-starts must be >= 0, and not both 0")
    rollout_speed.set_torch_threads(args.torch_threads)
    t_start, load_start = time.perf_counter(), load_average()
    rows = rollout_rows(args.missions, args.starts, args.repeats)
    if not args.skip_recipes:
        rows += recipe_rows()
    rows.append(es_generation_row(args.popsize, args.es_missions, args.es_paper_starts))
    print(f"time to solve: load average (1, 5, 15 min) {load_start} at the start, {load_average()} at the end; "
          f"torch threads {args.torch_threads or 'default'}; {time.perf_counter() - t_start:.0f} s in all\n")
    print("| what | command / setting | figure |")
    print("|---|---|---|")
    for what, setting, figure in rows:
        print(f"| {what} | {setting} | {figure} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
