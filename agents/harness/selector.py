"""Train a learned gain scheduler (:mod:`agents.gain_selector`) and compare it, per seed.

    python -m agents.harness.selector --env TetherDeploy-v0 --seed 0 1 2 --out runs/selector_deploy

Per seed ``s``:

1. **Data.** The candidates are the shipped law's distinct gain sets
   (``RateTrackingPolicy.entries``). ``--episodes`` missions from the mission ranges (the comparison's
   start widths) and ``--paper-starts`` randomized starts of the paper's mission
   (:data:`agents.tune_classical.PAPER_RANDOMIZE`) are flown under every candidate, on reset seeds
   :func:`agents.evaluation.seeds.selector_data_seeds` ``(s)``: ``SELECTOR_SEED + 100000 s ..`` for the missions and ``.. + 50000 ..``
   for the paper starts, disjoint from PPO training (small integers), the classical tuning
   (1000..1539), validation (2000..2499, 2500..2507), ES fine-tuning (4000 + 100000 seed + ...)
   and the comparison (12345.., 54321..); :func:`agents.harness.es.check_disjoint`'s blocks are
   checked. The costs go to ``dataset.npz`` (``--resume`` reuses them).
2. **Fit.** :func:`fit_selector` (torch seeded by ``s``); every
   ``--check-every`` steps the network is scored on the validation set
   (:func:`agents.evaluation.sets.validation_score`), and the best-validated one is kept.
3. **Compare.** ``selector.json`` and ``config.yaml`` make a run dir that ``train.py --evaluate``
   reloads; the comparison (``comparison.json``/``.md``) is written as for any learned policy.

With several seeds: ``summary.json``/``summary.md`` (mean and 95 % bootstrap CI over seeds) and
``selector_curve_seeds.png`` (validation score per fitting step, the seed band and the law's score)
in ``--out``. Ctrl-C (or SIGTERM) while flying the data loses only the unfinished seed's data; while
fitting, the best network so far is saved first.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from agents.evaluation.missions import PAPER_RANDOMIZE, paper_case, training_set
from agents.evaluation.rollout import run_policy
from agents.evaluation.scores import episode_cost_min
from agents.evaluation.seeds import selector_data_seeds
from agents.gain_selector import GainSelector, GainSelectorPolicy, mission_features
from agents.loading import SELECTOR_MODEL_FILE, SELECTOR_RECORD_KEY
from agents.rate_tracking import RateTrackingGains, RateTrackingPolicy
from tether_env.atomic import savez_atomic, write_csv_atomic, write_text_atomic

__all__ = ["check_fit_args", "distinct_entries", "episode_costs", "fit_selector", "main", "train_selector", "write_seed_summary"]


def distinct_entries(entries: Sequence[Any]) -> list[Any]:
    """The gain sets in order, each once (two regions may fly the same gains)."""
    out: list[Any] = []
    for g in entries:
        if g not in out:
            out.append(g)
    return out


def _check_disjoint(seed: int, n_missions: int, n_paper: int, cfg: dict[str, Any]) -> None:
    from agents.evaluation.seeds import check_clear

    check_clear(selector_data_seeds(seed, n_missions, n_paper), cfg, f"selector seed {seed}")


def _dataset(env_id: str, seed: int, n_missions: int, n_paper: int, entries: list, path: Path, resume: bool,
             log) -> dict[str, np.ndarray]:
    """Every candidate's cost on the seed's training episodes (``dataset.npz``, reused with ``resume``)."""
    from tether_env import env_scenario

    if resume and path.is_file():
        d = dict(np.load(path))
        if d["cost_min"].shape != (n_missions + n_paper, len(entries)):
            raise ValueError(f"--resume: {path} holds {d['cost_min'].shape} costs, not ({n_missions + n_paper}, "
                             f"{len(entries)}); it was made with other settings")
        log(f"[selector] seed {seed}: reusing {path}")
        return d
    sc = env_scenario(env_id)
    m_seeds, p_seeds = selector_data_seeds(seed, n_missions, n_paper)
    missions, rand = training_set(sc, n_missions, m_seeds.start) if n_missions else ([], {})
    missions = list(missions) + [paper_case(sc)] * n_paper
    widths = [rand] * n_missions + [PAPER_RANDOMIZE[sc]] * n_paper
    seeds = list(m_seeds) + list(p_seeds)
    t0 = time.perf_counter()
    cost = episode_costs(entries, sc, missions, seeds, widths, log=log)
    d = {"l0_km": np.array([m[0] for m in missions]), "lm_km": np.array([m[1] for m in missions]),
         "seed": np.array(seeds), "cost_min": cost, "wall_time_s": np.array(time.perf_counter() - t0)}

    savez_atomic(path, **d)
    return d


def train_selector(env_id: str, out: str | Path, seed: int = 0, n_missions: int = 6000, n_paper_starts: int = 600,
                   hidden: Sequence[int] = (64, 64), steps: int = 6000, check_every: int = 500, lr: float = 1e-3,
                   batch_size: int = 256, resume: bool = False, evaluate: bool = True, log=print) -> dict[str, Any]:
    """Data, fit and (``evaluate``) comparison of one seed into the run dir ``out`` (module docstring).

    Returns ``{"validation_score", "validation_success", "law_validation_score", "best_step",
    "wall_time_s", ...}``."""
    import yaml

    from agents.evaluation.sets import validation_score
    from agents.harness.config import RunConfig
    from agents.rate_tracking import RateTrackingPolicy
    from tether_env import env_scenario
    from tether_env.envs.core import make_params

    cfg = RunConfig(algo="selector", env_id=env_id, seed=seed, timesteps=0)
    _check_disjoint(seed, n_missions, n_paper_starts, cfg.to_dict())
    if n_missions + n_paper_starts < 1:
        raise ValueError("episodes + paper_starts must be >= 1")
    check_fit_args(list(hidden), steps, lr, batch_size, check_every)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sc = env_scenario(env_id)
    entries = distinct_entries(RateTrackingPolicy(make_params(sc)).entries())
    t0 = time.perf_counter()
    data = _dataset(env_id, seed, n_missions, n_paper_starts, entries, out / "dataset.npz", resume, log)
    law_val, law_succ = validation_score(lambda fam: RateTrackingPolicy(fam), env_id)
    log(f"[selector] seed {seed}: {len(entries)} gain sets, {len(data['cost_min'])} episodes; the law validates at "
        f"{law_val:.2f} min ({law_succ:.3f})")
    best: dict[str, Any] = {"score": math.inf}

    def check(sel: GainSelector, step: int) -> float:
        v, s = validation_score(lambda fam: GainSelectorPolicy(fam, sel), env_id)
        if v < best["score"]:
            best.update(score=v, success=s, step=step, selector=sel)
        return v

    rows: list[dict[str, float]] = []
    try:
        _, rows = fit_selector(sc, entries, data["l0_km"], data["lm_km"], data["cost_min"], seed=seed, hidden=list(hidden),
                               epochs=steps, lr=lr, batch_size=batch_size, check_every=check_every, check=check, log=log)
    finally:  # Ctrl-C while fitting: keep the best network so far
        if "selector" in best:
            record = {"seed": seed, "episodes": n_missions, "paper_starts": n_paper_starts,
                      "data_seeds": [r.start for r in selector_data_seeds(seed, n_missions, n_paper_starts)],
                      "hidden": list(hidden), "steps": steps, "check_every": check_every, "lr": lr,
                      "batch_size": batch_size, "best_step": best["step"], "validation_score": best["score"],
                      "validation_success": best["success"], "law_validation_score": law_val,
                      "law_validation_success": law_succ, "gain_sets": len(entries)}
            sel = best["selector"]
            sel.record = record
            sel.save(out / SELECTOR_MODEL_FILE)
            d = cfg.to_dict()
            d[SELECTOR_RECORD_KEY] = record
            write_text_atomic(out / "config.yaml", yaml.safe_dump(d, sort_keys=False))
            if rows:
                write_csv_atomic(out / "selector_log.csv", rows)
    wall = time.perf_counter() - t0
    summary = {"best_step": best["step"], "validation_score": best["score"], "validation_success": best["success"],
               "law_validation_score": law_val, "law_validation_success": law_succ, "wall_time_s": wall,
               "data_wall_time_s": float(data["wall_time_s"]), "seed": seed, "gain_sets": len(entries),
               "chosen_share": np.bincount(best["selector"].choose(data["l0_km"], data["lm_km"]),
                                           minlength=len(entries)).tolist()}
    write_text_atomic(out / "train_summary.json", json.dumps(summary, indent=2) + "\n")
    log(f"[selector] seed {seed}: kept step {best['step']} (validation {best['score']:.2f} min, success "
        f"{best['success']:.3f}; the law {law_val:.2f}); {wall:.0f} s")
    if evaluate:
        from agents.harness.experiment import Experiment

        Experiment(cfg, out).evaluate(GainSelectorPolicy(make_params(sc), best["selector"]))
    return summary


def plot_curves(outs: dict[int, Path], path: Path, reference: float | None = None) -> bool:
    """Validation score per fitting step, one line per seed, the seed band and the law's score."""
    from agents.harness.es import plot_validation_curves

    curves = {}
    for s, o in outs.items():
        rows = list(csv.DictReader(io.StringIO((o / "selector_log.csv").read_text())))
        curves[s] = (np.array([int(r["step"]) for r in rows]), np.array([float(r["check_score"]) for r in rows]))
    return plot_validation_curves(curves, path, "fitting step", None if reference is None else ("rate_tracking", reference))


def main(argv: Sequence[str] | None = None, prog: str = "python -m agents.harness.selector") -> int:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", required=True, choices=("TetherDeploy-v0", "TetherRetrieve-v0"))
    ap.add_argument("--out", required=True, type=Path, help="output dir (seed<s>/ per seed when several seeds)")
    ap.add_argument("--seed", type=int, nargs="+", default=[0])
    ap.add_argument("--episodes", type=int, default=6000, help="training missions per seed")
    ap.add_argument("--paper-starts", type=int, default=600, help="randomized paper-case starts per seed")
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 64], help="hidden layer widths")
    ap.add_argument("--steps", type=int, default=6000, help="Adam minibatch steps")
    ap.add_argument("--check-every", type=int, default=500, help="steps between validations")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--resume", action="store_true", help="reuse each out dir's dataset.npz")
    ap.add_argument("--no-evaluate", action="store_true", help="skip the comparison at the end")
    ap.add_argument("--summary-only", action="store_true",
                    help="fit nothing: write the summary across the seeds' finished run dirs (seeds run as separate processes)")
    args = ap.parse_args(argv)
    if len(set(args.seed)) != len(args.seed) or min(args.seed) < 0:
        ap.error(f"--seed: distinct integers >= 0, got {args.seed}")
    if args.summary_only:
        if len(args.seed) < 2:
            ap.error("--summary-only needs at least two --seed values")
        try:
            write_seed_summary(args.out, args.seed)
        except (ValueError, FileNotFoundError) as e:
            ap.error(str(e))
        return 0
    from agents.harness.rundir import check_out_dir, sigterm_as_ctrl_c, write_command

    outs = {s: (args.out / f"seed{s}" if len(args.seed) > 1 else args.out) for s in args.seed}
    try:
        for o in {args.out, *outs.values()}:
            check_out_dir(o)
    except ValueError as e:
        ap.error(str(e))
    import torch

    torch.set_num_threads(1)
    law = None
    for s, o in outs.items():
        if (o / SELECTOR_MODEL_FILE).exists() and not args.resume:
            ap.error(f"{o / SELECTOR_MODEL_FILE} exists; pass --resume to refit it from its dataset, or another --out")
        try:
            with sigterm_as_ctrl_c():  # kill saves as Ctrl-C does
                summ = train_selector(args.env, o, seed=s, n_missions=args.episodes, n_paper_starts=args.paper_starts,
                                      hidden=args.hidden, steps=args.steps, check_every=args.check_every, lr=args.lr,
                                      resume=args.resume, evaluate=not args.no_evaluate,
                                      log=lambda m: print(m, flush=True))
        except ValueError as e:
            ap.error(str(e))
        except KeyboardInterrupt:
            return 130
        law = summ["law_validation_score"]
        write_command(o)
    if len(outs) > 1:
        if args.no_evaluate:
            plot_curves(outs, args.out / "selector_curve_seeds.png", law)
        else:
            write_seed_summary(args.out, args.seed)
    return 0


def write_seed_summary(out: str | Path, seeds: Sequence[int]) -> dict[str, Any]:
    """``summary.json``/``summary.md`` and ``selector_curve_seeds.png`` in ``out`` from the finished
    run dirs ``out/seed<s>`` (each with its comparison); FileNotFoundError naming a missing one."""
    from agents.harness.multiseed import run_result, write_summary

    out = Path(out)
    outs = {int(s): out / f"seed{s}" for s in seeds}
    for o in outs.values():
        for f in ("comparison.json", "selector_log.csv", "train_summary.json"):
            if not (o / f).is_file():
                raise FileNotFoundError(f"{o / f} is missing: that seed has not finished")
    from agents.safe_io import MAX_RESULT_BYTES, read_json_limited

    law = read_json_limited(next(iter(outs.values())) / "train_summary.json", MAX_RESULT_BYTES)["law_validation_score"]
    plot_curves(outs, out / "selector_curve_seeds.png", law)
    return write_summary({s: run_result(o, "selector") for s, o in outs.items()}, out,
                         title="Learned gain selector across seeds")


def episode_costs(entries: Sequence[RateTrackingGains], scenario: str, missions: Sequence[tuple[float, float]],
                  seeds: Sequence[int], randomize: Sequence[dict], log: Callable[[str], None] | None = None
                  ) -> np.ndarray:
    """``(N, K)`` cost (min) of each gain set on each episode: the mission time, or
    ``max_time_min + FAIL_EXTRA_MIN`` for a failure.

    ``missions[i]`` starts from reset seed ``seeds[i]`` with the start half-widths
    ``randomize[i]`` (episodes with equal widths run in one batch); every gain set flies the same
    episodes."""
    from tether_env.envs.core import make_params

    n = len(missions)
    if len(seeds) != n or len(randomize) != n or n == 0:
        raise ValueError(f"need one seed and one start width per mission (>= 1), got {n}, {len(seeds)}, {len(randomize)}")
    max_time_min = make_params(scenario).max_time_min
    groups: dict[str, list[int]] = {}
    for i, w in enumerate(randomize):
        groups.setdefault(json.dumps(w, sort_keys=True), []).append(i)
    cost = np.empty((n, len(entries)))
    for k, g in enumerate(entries):
        for key, rows in groups.items():
            res = run_policy(lambda fam, g=g: RateTrackingPolicy(fam, g), scenario, [missions[i] for i in rows], 1,
                                0, json.loads(key), seeds=[seeds[i] for i in rows])
            cost[rows, k] = [episode_cost_min(ok, t, max_time_min) for ok, t, *_ in res]
        if log is not None:
            log(f"[selector] gain set {k + 1}/{len(entries)}: mean cost {cost[:, k].mean():.1f} min")
    return cost


def check_fit_args(hidden: Sequence[int], epochs: int, lr: float, batch_size: int, check_every: int) -> None:
    """ValueError naming the first bad setting of :func:`fit_selector`."""
    for name, v in (("epochs", epochs), ("batch_size", batch_size), ("check_every", check_every)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
    if not hidden or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in hidden):
        raise ValueError(f"hidden must be a non-empty list of layer widths >= 1, got {hidden!r}")
    if isinstance(lr, bool) or not isinstance(lr, (int, float)) or not (math.isfinite(lr) and lr > 0):
        raise ValueError(f"lr must be a positive number, got {lr!r}")


def fit_selector(scenario: str, entries: Sequence[RateTrackingGains], l0_km: np.ndarray, lm_km: np.ndarray,
                 cost_min: np.ndarray, seed: int = 0, hidden: Sequence[int] = (64, 64), epochs: int = 6000,
                 lr: float = 1e-3, batch_size: int = 256, check_every: int = 500,
                 check: Callable[[GainSelector, int], float] | None = None, cost_scale_min: float = 100.0,
                 log: Callable[[str], None] | None = None) -> tuple[GainSelector, list[dict[str, float]]]:
    """Fit a :class:`GainSelector` to measured costs (Adam on the mean squared error, in units of
    ``cost_scale_min``), seeded by ``seed`` (torch's generator; one thread gives the same weights
    every run).

    ``epochs`` are minibatch steps of ``batch_size`` episodes drawn with replacement. Every
    ``check_every`` steps (and at the end) ``check(selector, step)`` scores the current network
    (lower is better, e.g. the validation set's score); the best-checked network is returned, the
    last one when ``check`` is None. Returns ``(selector, log rows)``.
    """
    import torch

    cost = np.asarray(cost_min, dtype=np.float64)
    l0, lm = np.asarray(l0_km, dtype=np.float64).reshape(-1), np.asarray(lm_km, dtype=np.float64).reshape(-1)
    if cost.ndim != 2 or cost.shape != (l0.size, len(entries)) or lm.shape != l0.shape:
        raise ValueError(f"cost_min must be (N, {len(entries)}) for N missions, got {cost.shape} for {l0.size}")
    if not np.all(np.isfinite(cost)):
        raise ValueError("cost_min must be finite (a failure costs max_time_min + FAIL_EXTRA_MIN)")
    check_fit_args(hidden, epochs, lr, batch_size, check_every)
    gen = torch.Generator().manual_seed(int(seed))
    sizes = [2, *hidden, len(entries)]
    layers = []
    for a, b in zip(sizes, sizes[1:]):
        lin = torch.nn.Linear(a, b, dtype=torch.float64)
        bound = 1.0 / math.sqrt(a)  # torch's default init, from our own generator
        with torch.no_grad():
            lin.weight.uniform_(-bound, bound, generator=gen)
            lin.bias.uniform_(-bound, bound, generator=gen)
        layers += [lin, torch.nn.Tanh()]
    net = torch.nn.Sequential(*layers[:-1])
    x = torch.as_tensor(mission_features(scenario, l0, lm))
    y = torch.as_tensor(cost / cost_scale_min)
    opt = torch.optim.Adam(net.parameters(), lr=lr)

    def snapshot(step: int) -> GainSelector:
        lins = [m for m in net if isinstance(m, torch.nn.Linear)]
        return GainSelector(scenario, list(entries), [m.weight.detach().numpy().T.copy() for m in lins],
                            [m.bias.detach().numpy().copy() for m in lins], cost_scale_min, {"step": step})

    best, best_score, rows = None, math.inf, []
    for step in range(1, epochs + 1):
        idx = torch.randint(0, len(x), (batch_size,), generator=gen)
        loss = ((net(x[idx]) - y[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % check_every == 0 or step == epochs:
            with torch.no_grad():
                full = float(((net(x) - y) ** 2).mean())
            sel = snapshot(step)
            score = check(sel, step) if check is not None else math.nan
            rows.append({"step": step, "train_rmse_min": math.sqrt(full) * cost_scale_min, "check_score": score})
            if log is not None:
                log(f"[selector] step {step}: train rmse {math.sqrt(full) * cost_scale_min:.1f} min"
                    + ("" if check is None else f", check score {score:.2f}"))
            if check is None or score < best_score:
                best, best_score = sel, score
    return best, rows


if __name__ == "__main__":  # last: main() needs the whole module
    sys.exit(main())
