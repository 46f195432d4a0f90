"""Evolution-strategy fine-tuning of a saved policy's output layer (CMA-ES on the deterministic policy).

Why: PPO's exploration noise wrecks the tuned law that a residual policy starts from, so its
gradient mostly teaches the policy to live with its own noise (see the README's PPO diagnosis).
An evolution strategy (Salimans et al., 2017) needs no action noise: it perturbs the weights and
scores each candidate by running the *deterministic* policy, so it optimizes what the comparison
measures.

What it searches: the weights and bias of the policy's last layer (PPO's ``action_net``, SAC's
``actor.mu``): 65 numbers for a 64-unit network; the hidden layers, the observation statistics and
the action map stay as saved. ``--residual-finish G`` sets the action map's finish gate (the base law
flies alone once the tether is within a length ratio G of lm; :class:`agents.action_map.ResidualMixer`)
for the run and its output; ``--generations 0`` then only validates and writes the start with it.

Each generation draws fresh training episodes (so the search cannot fit one fixed set): ``n_missions``
missions from the issue's ranges and ``n_paper_starts`` randomized paper-case starts, on reset seeds
:func:`agents.evaluation.seeds.es_train_seed` ``(seed, generation)`` = ``ES_SEED + 100000 seed + 1000 generation`` and onwards,
disjoint from PPO training (small integers), the classical tuning (1000..1539), the validation set
(2000..2499, 2500..2507) and the comparison (12345.., 54321..). Every candidate of a generation flies
the same episodes; :func:`check_disjoint` refuses a run whose seeds would reach a reserved block
(e.g. seed 0 past generation 8 with 500 missions). The score is
:func:`agents.evaluation.sets.policy_score` (success-weighted mission time, min). After each
generation the distribution's mean is scored on the validation set
(:func:`agents.evaluation.sets.validation_score`; ``--validation-missions`` sets its size, 64 by
default, up to 500 on seeds 2000..2499); the best-validated weights are kept, the starting weights
included, so the result is never worse on validation than its start. The kept weights are the best
of many noisy validations, so a small validation set flatters them; a larger one makes the pick
less of a lottery over the rare missions whose time jumps by a whole libration crossing.

Output, in ``--out`` (``seed<s>/`` per seed): a run dir that ``train.py --evaluate`` reloads
(``model.zip``, ``vecnormalize.npz``, ``config.yaml`` with an ``es_finetuned`` record), ``es_log.csv``
(one row per generation), ``es_state.npz`` (for ``--resume``: the mean, step size and generation;
the covariance restarts; and the run's missions, paper starts, popsize and validation size, which a
resume must repeat), ``train_summary.json`` and the comparison of ``train.py --evaluate``.
With several seeds: ``summary.json``/``summary.md`` (mean and 95 % bootstrap CI) and
``es_curve_seeds.png`` in ``--out``. Ctrl-C or SIGTERM saves the best weights so far and the state
of the last finished generation before it exits (status 130).

    python -m agents.harness.es --model runs/ppo_deploy_v5/seed{seed} --seed 0 1 2 --out runs/es_deploy
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from agents.harness.rundir import signals_held, sigterm_as_ctrl_c, write_command
from agents.learned import LearnedPolicy
from agents.loading import ES_RECORD_KEY, find_run_files, load_policy, policy_label, read_config
from agents.action_map import ResidualMixer
from tether_env.atomic import atomic_write, savez_atomic, write_csv_atomic, write_text_atomic
from agents.evaluation.seeds import check_clear, es_train_seed, es_used_seeds

__all__ = ["OutputLayer", "check_disjoint", "finetune", "main"]

#: Config-record key of a fine-tuned run (skipped when a config is read back; names the policy ``<algo>_es``).
RECORD_KEY = ES_RECORD_KEY


def check_disjoint(seed: int, generations: int, n_missions: int, n_paper_starts: int, cfg: dict[str, Any]) -> None:
    """ValueError naming the first generation whose training episodes would reuse a reserved seed."""
    for g in range(generations):
        check_clear(es_used_seeds(seed, g, n_missions, n_paper_starts), cfg, f"ES seed {seed}, generation {g}",
                    "; use fewer missions, generations or another seed")


class OutputLayer:
    """The last linear layer of an SB3 policy as one flat float64 vector (weights, then bias)."""

    def __init__(self, model: Any):
        policy = model.policy
        if hasattr(policy, "action_net"):  # PPO, A2C
            self.layer = policy.action_net
        elif hasattr(getattr(policy, "actor", None), "mu") and hasattr(policy.actor.mu, "weight"):  # SAC
            self.layer = policy.actor.mu
        else:
            raise ValueError(f"{type(model).__name__}: no linear output layer to fine-tune (PPO, A2C and SAC have one)")

    def get(self) -> np.ndarray:
        w, b = self.layer.weight.detach(), self.layer.bias.detach()
        return np.concatenate([w.cpu().numpy().ravel(), b.cpu().numpy().ravel()]).astype(np.float64)

    def set(self, x: np.ndarray) -> None:
        import torch

        x = np.asarray(x, dtype=np.float64)
        nw = self.layer.weight.numel()
        if x.shape != (nw + self.layer.bias.numel(),):
            raise ValueError(f"expected {nw + self.layer.bias.numel()} parameters, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("output-layer parameters must be finite")
        with torch.no_grad():
            self.layer.weight.copy_(torch.as_tensor(x[:nw].reshape(self.layer.weight.shape), dtype=self.layer.weight.dtype))
            self.layer.bias.copy_(torch.as_tensor(x[nw:], dtype=self.layer.bias.dtype))


class _Candidate:
    """The loaded policy with swappable output weights, as ``make_policy(family_params)``."""

    def __init__(self, model_dir: Path):
        self.files = find_run_files(model_dir)
        self.cfg = read_config(self.files.config)
        if "env_id" not in self.cfg:
            raise ValueError(f"{model_dir}: no config.yaml with an env_id beside the model")
        self.env_id = self.cfg["env_id"]
        self.policy = load_policy(model_dir)
        self.layer = OutputLayer(self.policy.model)

    def __call__(self, fam: Any) -> LearnedPolicy:
        p = self.policy
        return LearnedPolicy(p.model, p.obs_norm, name=p.name, residual=ResidualMixer.from_config(fam, self.cfg),
                             obs_dim=p.obs_dim)

    def score(self, x: np.ndarray, seed: int, n_missions: int, n_paper: int) -> tuple[float, float]:
        self.layer.set(x)
        from agents.evaluation.sets import policy_score

        return policy_score(self, self.env_id, seed, n_missions, n_paper)

    def validate(self, x: np.ndarray, n_missions: int) -> tuple[float, float]:
        from agents.evaluation.sets import validation_score

        self.layer.set(x)
        return validation_score(self, self.env_id, n_missions)


def _write_run(cand: _Candidate, x: np.ndarray, out: Path, record: dict[str, Any]) -> None:
    """model.zip (atomically), the observation statistics and config.yaml with the ES record."""
    import yaml

    cand.layer.set(x)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "model.zip", lambda tmp: cand.policy.model.save(tmp))
    if cand.files.vecnormalize is not None:
        atomic_write(out / cand.files.vecnormalize.name, lambda tmp: shutil.copyfile(cand.files.vecnormalize, tmp))
    cfg = dict(cand.cfg)
    cfg[RECORD_KEY] = record
    write_text_atomic(out / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))


def finetune(model_dir: str | Path, out: str | Path, seed: int = 0, generations: int = 20, popsize: int = 12,
             sigma0: float = 0.02, n_missions: int = 40, n_paper_starts: int = 8, resume: bool = False,
             evaluate: bool = True, validation_missions: int | None = None, residual_finish: float | None = None,
             log=print) -> dict[str, Any]:
    """CMA-ES on the output layer of the policy saved in ``model_dir``; writes the run dir ``out``.

    Args:
        model_dir: a run dir, checkpoint dir or ``.zip`` with ``config.yaml`` beside it.
        seed: the ES seed: CMA's sampler and the training episodes (:func:`agents.evaluation.seeds.es_train_seed`).
        generations: CMA generations in all (``resume`` continues up to this number).
        popsize: candidates per generation.
        sigma0: initial step size, in the units of the layer's weights.
        n_missions, n_paper_starts: training episodes per generation.
        resume: continue from ``out/es_state.npz``.
        evaluate: run the comparison (``train.py --evaluate``'s) on the kept weights at the end.
        validation_missions: missions of the validation set that picks the kept weights
            (:func:`agents.evaluation.sets.validation_score`; default its 64). More missions make
            the pick less of a lottery over the rare episodes that change by a whole libration crossing.
        residual_finish: set the policy's ``residual_finish`` (:class:`agents.action_map.ResidualMixer`:
            the base law flies alone within that length ratio of lm) for the whole run and the saved
            run dir; None keeps the saved config's. With ``generations=0`` this only validates and
            writes the start with the finish set.

    Returns ``{"best_generation", "validation_score", "validation_success", "wall_time_s", ...}``.
    """
    from cmaes import CMA

    for name, v, lo in (("generations", generations, 0), ("popsize", popsize, 4), ("n_missions", n_missions, 0),
                        ("n_paper_starts", n_paper_starts, 0), ("seed", seed, 0)):
        if not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    if n_missions + n_paper_starts < 1:
        raise ValueError("n_missions + n_paper_starts must be >= 1")
    if n_missions > 500 or n_paper_starts > 500 or generations > 100:
        raise ValueError(f"at most 500 missions, 500 paper starts and 100 generations (the seed blocks of "
                         f"train_seed), got {n_missions}, {n_paper_starts}, {generations}")
    if not (math.isfinite(sigma0) and sigma0 > 0):
        raise ValueError(f"sigma0 must be a positive number, got {sigma0!r}")
    from agents.evaluation.seeds import VALIDATION_MISSIONS
    from agents.evaluation.sets import check_validation_missions

    n_val = VALIDATION_MISSIONS if validation_missions is None else validation_missions
    check_validation_missions(n_val)
    out = Path(out)
    cand = _Candidate(Path(model_dir))
    if residual_finish is not None:
        if not cand.cfg.get("residual_scale"):
            raise ValueError(f"{model_dir}: residual_finish needs a residual policy (residual_scale in its config)")
        cand.cfg["residual_finish"] = ResidualMixer.check_finish(residual_finish)
    finish = cand.cfg.get("residual_finish")
    check_disjoint(seed, generations, n_missions, n_paper_starts, cand.cfg)
    state_path, log_path = out / "es_state.npz", out / "es_log.csv"
    t0 = time.perf_counter()
    if resume:
        if not state_path.is_file():
            raise ValueError(f"--resume: no {state_path}")
        st = np.load(state_path)
        mean, sigma, start_gen = st["mean"], float(st["sigma"]), int(st["generation"])
        best_x, best_val, best_gen = st["best_x"], float(st["best_val"]), int(st["best_generation"])
        best_succ, x_start = float(st["best_success"]), st["x_start"]
        saved_val = int(st["validation_missions"]) if "validation_missions" in st.files else VALIDATION_MISSIONS
        if saved_val != n_val:
            raise ValueError(f"--resume: {state_path} validated on {saved_val} missions, not {n_val}; "
                             "its kept weights were picked on that set")
        # The record names one setting for the whole run, so a resume keeps the run's own.
        for key, now in (("n_missions", n_missions), ("n_paper_starts", n_paper_starts), ("popsize", popsize)):
            if key in st.files and int(st[key]) != now:
                raise ValueError(f"--resume: {state_path} ran with {key} = {int(st[key])}, not {now}; "
                                 "pass the run's own setting or start another --out")
        was = float(st["residual_finish"]) if "residual_finish" in st.files else math.nan
        was = None if math.isnan(was) else was
        if was != finish:
            raise ValueError(f"--resume: {state_path} ran with residual_finish = {was}, not {finish}; "
                             "pass the run's own setting or start another --out")
        elapsed0 = float(st["wall_time_s"])
        rows = list(csv.DictReader(io.StringIO(log_path.read_text()))) if log_path.is_file() else []
    else:
        x_start = cand.layer.get()
        mean, sigma, start_gen, elapsed0 = x_start.copy(), float(sigma0), 0, 0.0
        best_val, best_succ = cand.validate(x_start, n_val)
        best_x, best_gen = x_start.copy(), -1
        rows = [{"generation": -1, "train_best": "", "train_median": "", "validation_score": best_val,
                 "validation_success": best_succ, "sigma": sigma, "wall_time_s": 0.0}]
        log(f"[es] start: validation {best_val:.2f} min, success {best_succ:.3f}")
    opt = CMA(mean=np.array(mean, dtype=np.float64), sigma=sigma, population_size=popsize, seed=seed + 7919 * start_gen)

    def record(gen_done: int) -> dict[str, Any]:
        return {"from": str(model_dir), "seed": seed, "generations": gen_done, "popsize": popsize, "sigma0": sigma0,
                "n_missions": n_missions, "n_paper_starts": n_paper_starts, "train_seed": es_train_seed(seed, 0),
                "best_generation": best_gen, "validation_score": best_val, "validation_success": best_succ,
                "validation_missions": n_val, "parameters": int(best_x.size), "residual_finish": finish,
                **({"previous": cand.cfg[RECORD_KEY]} if cand.cfg.get(RECORD_KEY) else {})}

    def save(gen_done: int, mean: np.ndarray, sigma: float) -> None:
        elapsed = elapsed0 + time.perf_counter() - t0
        savez_atomic(state_path, mean=mean, sigma=sigma, generation=gen_done, best_x=best_x, best_val=best_val,
                  best_generation=best_gen, best_success=best_succ, x_start=x_start, wall_time_s=elapsed,
                  validation_missions=n_val, n_missions=n_missions, n_paper_starts=n_paper_starts, popsize=popsize,
                  residual_finish=math.nan if finish is None else finish)
        write_csv_atomic(log_path, rows)
        _write_run(cand, best_x, out, record(gen_done))

    # The last finished generation: what an interrupt saves (the mean before a half-done generation's tell).
    done, committed = start_gen, (opt.mean.copy(), float(opt._sigma))
    try:
        save(done, *committed)
        for gen in range(start_gen, generations):
            s = es_train_seed(seed, gen)
            sols = []
            for _ in range(opt.population_size):
                x = opt.ask()
                sols.append((x, cand.score(x, s, n_missions, n_paper_starts)[0]))
            opt.tell(sols)
            fs = np.array([f for _, f in sols])
            val, succ = cand.validate(opt.mean, n_val)
            with signals_held():  # the generation is recorded whole or not at all
                if val < best_val:
                    best_val, best_succ, best_x, best_gen = val, succ, opt.mean.copy(), gen
                rows.append({"generation": gen, "train_best": float(fs.min()), "train_median": float(np.median(fs)),
                             "validation_score": val, "validation_success": succ, "sigma": float(opt._sigma),
                             "wall_time_s": elapsed0 + time.perf_counter() - t0})
                log(f"[es] gen {gen}: train best {fs.min():.2f} median {np.median(fs):.2f}; mean validates {val:.2f} "
                    f"min ({succ:.3f}); best {best_val:.2f} (gen {best_gen}); sigma {opt._sigma:.4f}")
                save(gen + 1, opt.mean, opt._sigma)
                done, committed = gen + 1, (opt.mean.copy(), float(opt._sigma))
    except KeyboardInterrupt:
        with signals_held():
            save(done, *committed)
        log(f"[es] interrupted: saved the best weights so far (gen {best_gen}) to {out}; --resume continues")
        raise
    wall = elapsed0 + time.perf_counter() - t0
    summary = {"best_generation": best_gen, "validation_score": best_val, "validation_success": best_succ,
               "validation_missions": n_val, "wall_time_s": wall, "generations": generations, "seed": seed, "from": str(model_dir)}
    write_text_atomic(out / "train_summary.json", json.dumps(summary, indent=2) + "\n")
    if evaluate:
        from agents.harness.config import RunConfig
        from agents.harness.experiment import Experiment

        cfg = RunConfig.from_dict(read_config(out / "config.yaml"))
        pol = load_policy(out, algo=cfg.algo, env_id=cfg.env_id, env_kwargs=cfg.eval_env_kwargs)
        Experiment(cfg, out).evaluate(pol)
    return summary


def base_law_validation(model_dir: str | Path) -> tuple[str, float] | None:
    """(name, validation score) of the base law of a residual policy, or None for a plain policy."""
    from agents.evaluation.sets import validation_score
    from agents.action_map import base_law

    cfg = read_config(find_run_files(model_dir).config)
    name = cfg.get("residual_base") if cfg.get("residual_scale") else None
    if name is None:
        return None
    return name, validation_score(lambda fam: base_law(name, fam), cfg["env_id"])[0]


def plot_validation_curves(curves: dict[int, tuple[np.ndarray, np.ndarray]], path: Path, xlabel: str,
                           reference: tuple[str, float] | None = None) -> bool:
    """Validation score against ``curves[seed] = (x, score)``, one line per seed, with the seed band
    and (``reference``) a law's score; False when matplotlib is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for s, (g, v) in curves.items():
        ax.plot(g, v, lw=1, label=f"seed {s}")
    n = min(len(g) for g, _ in curves.values())
    if len(curves) > 1 and n > 1:
        vs = np.array([v[:n] for _, v in curves.values()])
        g0 = next(iter(curves.values()))[0][:n]
        ax.fill_between(g0, vs.min(0), vs.max(0), alpha=0.2, label="seed range")
    if reference is not None:
        ax.axhline(reference[1], color="k", ls="--", lw=1, label=f"{reference[0]} law ({reference[1]:.1f})")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("validation score [min]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)
    return True


def plot_curves(outs: dict[int, Path], path: Path, reference: tuple[str, float] | None = None) -> bool:
    """Validation score of the CMA mean per generation, one line per seed, with the seed band and
    (``reference``) the base law's score."""
    curves = {}
    for s, o in outs.items():
        rows = list(csv.DictReader(io.StringIO((o / "es_log.csv").read_text())))
        curves[s] = (np.array([int(r["generation"]) + 1 for r in rows]), np.array([float(r["validation_score"]) for r in rows]))
    return plot_validation_curves(curves, path, "CMA generation (0: the starting weights)", reference)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m agents.harness.es", description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="run dir / checkpoint / .zip to start from; '{seed}' is replaced by each seed")
    ap.add_argument("--out", required=True, type=Path, help="output dir (seed<s>/ per seed when several seeds)")
    ap.add_argument("--seed", type=int, nargs="+", default=[0])
    ap.add_argument("--generations", type=int, default=20)
    ap.add_argument("--popsize", type=int, default=12)
    ap.add_argument("--sigma0", type=float, default=0.02)
    ap.add_argument("--missions", type=int, default=40, help="training missions per generation")
    ap.add_argument("--paper-starts", type=int, default=8, help="randomized paper starts per generation")
    ap.add_argument("--validation-missions", type=int, default=None,
                    help="missions of the validation set that picks the kept weights (default 64, at most 500)")
    ap.add_argument("--residual-finish", type=float, default=None,
                    help="the base law flies alone once l is within this length ratio (>= 1) of lm; "
                         "with --generations 0 this only validates and writes the start with it")
    ap.add_argument("--resume", action="store_true", help="continue from each out dir's es_state.npz")
    ap.add_argument("--no-evaluate", action="store_true", help="skip the comparison at the end")
    args = ap.parse_args(argv)
    if len(set(args.seed)) != len(args.seed) or min(args.seed) < 0:
        ap.error(f"--seed: distinct integers >= 0, got {args.seed}")
    import torch

    torch.set_num_threads(1)
    outs = {s: (args.out / f"seed{s}" if len(args.seed) > 1 else args.out) for s in args.seed}
    results = {}
    for s, o in outs.items():
        model = args.model.replace("{seed}", str(s))
        for p in (o / "model.zip", o / "es_state.npz"):
            if p.exists() and not args.resume:
                ap.error(f"{p} exists; pass --resume to continue it, or another --out")
        try:
            with sigterm_as_ctrl_c():  # kill saves as Ctrl-C does
                finetune(model, o, seed=s, generations=args.generations, popsize=args.popsize, sigma0=args.sigma0,
                         n_missions=args.missions, n_paper_starts=args.paper_starts, resume=args.resume,
                         evaluate=not args.no_evaluate, validation_missions=args.validation_missions,
                         residual_finish=args.residual_finish)
        except (ValueError, FileNotFoundError) as e:
            ap.error(str(e))
        except KeyboardInterrupt:
            return 130
        write_command(o)
        if not args.no_evaluate:
            from agents.harness.multiseed import run_result

            saved = read_config(o / "config.yaml")
            results[s] = run_result(o, policy_label(saved, saved["algo"]))
    if len(outs) > 1:
        ref = base_law_validation(args.model.replace("{seed}", str(args.seed[0])))
        if ref is not None:
            print(f"[es] the base law ({ref[0]}) validates at {ref[1]:.2f} min")
        plot_curves(outs, args.out / "es_curve_seeds.png", ref)
        if results:
            from agents.harness.multiseed import write_summary

            write_summary(results, args.out, title="ES fine-tuning across seeds")
    return 0


if __name__ == "__main__":
    sys.exit(main())
