"""Multi-seed runs on the tuning engine, and their summary across seeds.

Every seed is one enqueued trial (fixed parameter ``seed``) of one Optuna study. Locally the
study lives in an SQLite file in ``--out`` and K worker processes run the seeds in parallel;
with ``--storage`` several machines share the study, each seed runs once (a seed already running
or done is skipped, a killed worker's seed is retried), and each machine's summary covers every
seed finished so far.

A seed's run returns :class:`SeedResult`-style dicts: ``{"metrics": {name: float | None},
"curve": [[timestep, return], ...]}``; they are stored as the trial's user attrs, so that the
summary needs nothing but the study.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from agents.harness.tuning import TuneConfig, enqueue_fixed, open_study, run_study
from tether_env.atomic import write_text_atomic

#: A seed's run: ``seed -> {"metrics": {...}, "curve": [[t, r], ...]}``.
SeedRun = Callable[[int], Mapping[str, Any]]
CURVE_POINTS = 50


class SeedObjective:
    """The objective of a seed trial: run the seed, store its metrics and curve, return
    ``metrics[value_key]`` (the study's value; None or NaN count as ``missing_value``)."""

    def __init__(self, run_one: SeedRun, value_key: str, missing_value: float = math.inf):
        self.run_one = run_one
        self.value_key = value_key
        self.missing_value = missing_value

    def __call__(self, trial: Any) -> float:
        seed = int(trial.suggest_int("seed", -(2**31), 2**31 - 1))  # fixed by enqueue_fixed
        res = dict(self.run_one(seed))
        metrics = {k: (None if v is None or not math.isfinite(float(v)) else float(v)) for k, v in dict(res.get("metrics") or {}).items()}
        trial.set_user_attr("metrics", metrics)
        trial.set_user_attr("curve", [[float(a), float(b)] for a, b in (res.get("curve") or [])])
        v = metrics.get(self.value_key)
        return float(v) if v is not None else float(self.missing_value)


def run_seeds(cfg: TuneConfig, seeds: Sequence[int], run_one: SeedRun, value_key: str) -> dict[int, dict[str, Any]]:
    """Run every seed once across all workers on ``cfg``'s storage; returns ``{seed: {"metrics",
    "curve"}}`` for every seed of ``seeds`` finished in the study (here or on another machine).

    Raises:
        ValueError: no seeds, or a seed given twice.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("need at least one seed")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct, got {seeds}")
    cfg = TuneConfig(**{**cfg.__dict__, "n_trials": len(seeds), "enqueued_only": True, "sampler": "random", "pruner": "none"})
    study = open_study(cfg)
    enqueue_fixed(study, [{"seed": s} for s in seeds])
    study, _ = run_study(cfg, SeedObjective(run_one, value_key))
    return collect_seed_results(study, seeds)


def collect_seed_results(study: Any, seeds: Sequence[int] | None = None) -> dict[int, dict[str, Any]]:
    """``{seed: {"metrics", "curve"}}`` from the study's completed seed trials."""
    from optuna.trial import TrialState

    out: dict[int, dict[str, Any]] = {}
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        s = int(t.params["seed"])
        if seeds is None or s in seeds:
            out[s] = {"metrics": dict(t.user_attrs.get("metrics") or {}), "curve": list(t.user_attrs.get("curve") or [])}
    return dict(sorted(out.items()))


def curve_points(timesteps: Sequence[float], returns: Sequence[float], n_points: int = CURVE_POINTS) -> list[list[float]]:
    """A training curve reduced to ``n_points``: the mean episode return in equal timestep bins
    (empty bins are left out), as ``[[bin centre timestep, mean return], ...]``."""
    t = np.asarray(timesteps, dtype=float)
    r = np.asarray(returns, dtype=float)
    ok = np.isfinite(t) & np.isfinite(r)
    t, r = t[ok], r[ok]
    if t.size == 0:
        return []
    edges = np.linspace(0.0, max(float(t.max()), 1.0), n_points + 1)
    idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, n_points - 1)
    out = []
    for i in range(n_points):
        m = idx == i
        if m.any():
            out.append([float(0.5 * (edges[i] + edges[i + 1])), float(r[m].mean())])
    return out


def bootstrap_ci(values: Sequence[float], confidence: float = 0.95, seed: int = 0, n_resamples: int = 9999) -> tuple[float, float] | None:
    """The ``confidence`` bootstrap interval of the mean (scipy.stats.bootstrap, BCa, seeded).

    None for fewer than 2 values; ``(v, v)`` when all values are equal (no spread to resample);
    the percentile interval if BCa is undefined for these data.
    """
    from scipy.stats import bootstrap

    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size < 2:
        return None
    if np.all(x == x[0]):
        return float(x[0]), float(x[0])
    for method in ("BCa", "percentile"):
        with np.errstate(all="ignore"):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = bootstrap((x,), np.mean, confidence_level=confidence, n_resamples=n_resamples, method=method, rng=np.random.default_rng(seed))
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if math.isfinite(lo) and math.isfinite(hi):
            return lo, hi
    return None


def summarize_seeds(results: Mapping[int, Mapping[str, Any]], confidence: float = 0.95, seed: int = 0) -> dict[str, Any]:
    """Mean, std and the bootstrap CI of every metric across seeds."""
    seeds = sorted(results)
    names: list[str] = []
    for s in seeds:
        names += [k for k in results[s]["metrics"] if k not in names]
    metrics = {}
    for k in names:
        vals = [results[s]["metrics"].get(k) for s in seeds]
        good = [float(v) for v in vals if v is not None]
        ci = bootstrap_ci(good, confidence, seed)
        metrics[k] = {
            "n": len(good),
            "mean": float(np.mean(good)) if good else None,
            "std": float(np.std(good, ddof=1)) if len(good) > 1 else None,
            "ci_low": ci[0] if ci else None,
            "ci_high": ci[1] if ci else None,
            "per_seed": {str(s): v for s, v in zip(seeds, vals)},
        }
    return {"seeds": seeds, "n_seeds": len(seeds), "confidence": confidence, "bootstrap": {"method": "BCa (percentile if undefined)", "n_resamples": 9999, "seed": seed}, "metrics": metrics}


def summary_markdown(summary: Mapping[str, Any], title: str = "Summary across seeds") -> str:
    """A Markdown table: metric, mean, std, CI, n."""
    pct = int(round(100 * summary["confidence"]))
    lines = [f"# {title}", "", f"Seeds: {', '.join(map(str, summary['seeds']))} (n = {summary['n_seeds']}); "
             f"{pct} % bootstrap CI of the mean ({summary['bootstrap']['method']}, {summary['bootstrap']['n_resamples']} resamples, seed {summary['bootstrap']['seed']}).", "",
             f"| metric | mean | std | {pct} % CI | n |", "|---|---:|---:|---|---:|"]

    def f(v: Any) -> str:
        return "n/a" if v is None else f"{v:.4g}"

    for k, m in summary["metrics"].items():
        ci = "n/a" if m["ci_low"] is None else f"[{f(m['ci_low'])}, {f(m['ci_high'])}]"
        lines.append(f"| {k} | {f(m['mean'])} | {f(m['std'])} | {ci} | {m['n']} |")
    return "\n".join(lines) + "\n"


def plot_seed_curves(results: Mapping[int, Mapping[str, Any]], path: str | Path, title: str = "Learning curve across seeds") -> bool:
    """Each seed's curve (thin), their mean on a common grid and the min-max band across seeds.
    Returns False (and writes nothing) when no seed has a curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = {s: np.asarray(r.get("curve") or [], dtype=float).reshape(-1, 2) for s, r in results.items()}
    curves = {s: c for s, c in curves.items() if len(c)}
    if not curves:
        return False
    t_max = min(c[-1, 0] for c in curves.values())  # the band only where every seed has data
    t_min = max(c[0, 0] for c in curves.values())
    fig, ax = plt.subplots(figsize=(7, 4))
    for s, c in curves.items():
        ax.plot(c[:, 0], c[:, 1], lw=0.8, alpha=0.5, label=f"seed {s}")
    if len(curves) > 1 and t_max > t_min:
        grid = np.linspace(t_min, t_max, CURVE_POINTS)
        ys = np.array([np.interp(grid, c[:, 0], c[:, 1]) for c in curves.values()])
        ax.fill_between(grid, ys.min(0), ys.max(0), color="C0", alpha=0.2, label="seed range")
        ax.plot(grid, ys.mean(0), color="k", lw=2, label=f"mean of {len(curves)} seeds")
    ax.set_xlabel("timesteps")
    ax.set_ylabel("episode return (binned mean)")
    ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def write_summary(results: Mapping[int, Mapping[str, Any]], out_dir: str | Path, title: str = "Summary across seeds", seed: int = 0) -> dict[str, Any]:
    """summary.json, summary.md and learning_curve_seeds.png in ``out_dir``; returns the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize_seeds(results, seed=seed)
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2, allow_nan=False) + "\n")
    write_text_atomic(out / "summary.md", summary_markdown(summary, title))
    summary["learning_curve"] = "learning_curve_seeds.png" if plot_seed_curves(results, out / "learning_curve_seeds.png", title) else None
    return summary


# ---------------------------------------------------------------------------------------------
# train.py --seed S1 S2 ... (agents/harness/cli.py hands over here)
# ---------------------------------------------------------------------------------------------
#: Per evaluation set, the learned policy's metrics that a summary across seeds reports as ``<set>_<metric>``.
SET_METRICS = ("success_rate", "success_weighted_mission_time_min", "mean_mission_time_successes_min", "mean_return")

#: The study value of a seed trial: the learned policy's mean mission time [min] on the comparison.
SEED_VALUE_KEY = "mean_mission_time_min"


def set_metrics(st: Mapping[str, Any], set_name: str, algo: str) -> dict[str, float]:
    """The learned policy ``algo``'s :data:`SET_METRICS` on one set of a comparison
    (``<set>_<metric>``), and its mean gap to the time-optimal bound (``<set>_optimality_gap``)
    where the set has bounds."""
    sp = st.get("policies", {}).get(algo, {})
    out = {f"{set_name}_{k}": sp[k] for k in SET_METRICS if isinstance(sp.get(k), (int, float))}
    gap = (sp.get("optimality_gap") or {}).get("mean")
    if isinstance(gap, (int, float)):
        out[f"{set_name}_optimality_gap"] = gap
    return out


def run_result(out: str | Path, algo: str) -> dict[str, Any]:
    """A finished run's ``{"metrics", "curve"}``: every ``mean_<metric>`` of the learned policy in
    ``comparison.json`` (plus ``success_rate``), its :data:`SET_METRICS` on each evaluation set
    (``<set>_<metric>``), and the binned training curve of ``episodes.csv``."""
    from agents.safe_io import MAX_RESULT_BYTES, read_json_limited

    out = Path(out)
    comp = read_json_limited(out / "comparison.json", MAX_RESULT_BYTES)
    pol = comp["policies"][algo]
    metrics = {k: pol[k] for k in pol if k.startswith("mean_") and (pol[k] is None or isinstance(pol[k], (int, float)))}
    metrics["success_rate"] = pol.get("success_rate", pol.get("mean_success_rate"))
    for set_name, st in comp.get("sets", {}).items():  # the paper case, randomized and mission sets
        metrics.update(set_metrics(st, set_name, algo))
    curve: list[list[float]] = []
    ep = out / "episodes.csv"
    if ep.is_file():
        rows = [r.split(",") for r in ep.read_text().splitlines()[1:] if r.strip()]
        if rows:
            curve = curve_points([float(r[0]) for r in rows], [float(r[1]) for r in rows])
    return {"metrics": metrics, "curve": curve}


class SeedTraining:
    """Train and evaluate one seed of the plan into its own out dir (a picklable seed run).

    A dir left by an interrupted attempt of the same seed is moved aside (``seed<S>.attempt<k>``),
    so that its episode log does not mix into the retry's curve.
    """

    def __init__(self, configs: Mapping[int, Any], outs: Mapping[int, str | Path]):
        self.configs = dict(configs)
        self.outs = {s: Path(o) for s, o in outs.items()}

    def __call__(self, seed: int) -> dict[str, Any]:
        from agents.harness.experiment import Experiment

        cfg, out = self.configs[seed], self.outs[seed]
        if out.is_dir() and any(out.iterdir()):
            k = 1
            while out.with_name(f"{out.name}.attempt{k}").exists():
                k += 1
            out.rename(out.with_name(f"{out.name}.attempt{k}"))
        print(f"[train.py] train {cfg.algo} on {cfg.env_id} seed {seed} -> {out}", flush=True)
        exp = Experiment(cfg, out)
        try:
            summary = exp.train()
            if summary.get("interrupted"):
                from agents.harness.tuning import TrialInterrupted

                raise TrialInterrupted("signal during training")
            exp.evaluate()
        finally:
            exp.close()
        return run_result(out, cfg.algo)


def summary_dir(args: Any, plan: Any) -> Path:
    """Where the summary across seeds goes: --out, else ``runs/<algo>_<env>_seeds<S..>_<stamp>``."""
    if args.out is not None:
        return Path(args.out)
    from datetime import datetime

    c = plan.configs[0]
    root = Path(plan.outs[0]).parent
    return root / f"{c.algo}_{c.env_id}_seeds{'-'.join(str(x.seed) for x in plan.configs)}_{datetime.now():%Y%m%d-%H%M%S}"


def seeds_main(args: Any, plan: Any) -> int:
    """Several seeds as enqueued trials of one study (--workers local processes, --storage shared)."""
    from agents.harness.tuning import TuneConfig, _safe_url

    c0 = plan.configs[0]
    where = summary_dir(args, plan)
    where.mkdir(parents=True, exist_ok=True)
    seeds = [c.seed for c in plan.configs]
    tc = TuneConfig(storage_url=args.storage or f"sqlite:///{where.resolve() / 'seeds.db'}",
                    study_name=args.study_name or f"{c0.algo}_{c0.env_id}_seeds", n_trials=len(seeds),
                    workers=args.workers, seed=c0.seed, heartbeat_interval_s=args.heartbeat_interval)
    run = SeedTraining({c.seed: c.replace(progress=False) if args.workers > 1 else c for c in plan.configs}, dict(zip(seeds, plan.outs)))
    print(f"[train.py] seeds {seeds}: study {tc.study_name!r} on {_safe_url(tc.storage_url)}, {tc.workers} local worker(s)", flush=True)
    results = run_seeds(tc, seeds, run, SEED_VALUE_KEY)
    return _finish(results, seeds, where, c0)


def write_plan_summary(args: Any, plan: Any) -> int:
    """After the sequential multi-seed loop: the summary across the seeds' run dirs."""
    c0 = plan.configs[0]
    results = {c.seed: run_result(o, c.algo) for c, o in zip(plan.configs, plan.outs) if (Path(o) / "comparison.json").is_file()}
    return _finish(results, [c.seed for c in plan.configs], summary_dir(args, plan), c0)


def _finish(results: Mapping[int, Mapping[str, Any]], seeds: Sequence[int], where: Path, c0: Any) -> int:
    missing = [s for s in seeds if s not in results]
    s = write_summary(results, where, title=f"{c0.algo} on {c0.env_id}: summary across seeds", seed=0)
    m = s["metrics"].get(SEED_VALUE_KEY, {})
    pct = int(round(100 * s["confidence"]))
    ci = "n/a" if m.get("ci_low") is None else f"[{m['ci_low']:.1f}, {m['ci_high']:.1f}]"
    print(f"[train.py] {len(results)} of {len(seeds)} seeds: mission time {m.get('mean') if m.get('mean') is None else round(m['mean'], 1)} min, "
          f"{pct} % CI {ci}; summary.json, summary.md in {where}", flush=True)
    if missing:
        print(f"[train.py] seeds not finished (yet): {missing}", flush=True)
    return 0 if not missing else 1


# ---------------------------------------------------------------------------------------------
# The gap to the time-optimal bound, over a shipped model's seeds
# ---------------------------------------------------------------------------------------------
def add_seed_gaps(model_dir: str | Path) -> dict[str, Any]:
    """Give a model dir's other seeds the optimality gap that ``comparison.json`` has.

    Each ``comparison_seed<s>.json`` gets, from ``comparison.json``'s ``time_optimal`` sections,
    the same bounds (:func:`agents.harness.report.add_bounds`): its sets must be the same episodes
    (seeds, randomization, env kwargs and every episode's seed and mission), else ValueError. Then
    ``summary.json`` (and ``summary.md``) gain ``<set>_optimality_gap``, the learned policy's mean
    gap on each set, over the seeds, with the same bootstrap as its other metrics; the rest of the
    summary stays as it is. Returns those new metrics."""
    from agents.harness.report import add_bounds
    from agents.safe_io import MAX_RESULT_BYTES, read_json_limited

    d = Path(model_dir)
    comp = read_json_limited(d / "comparison.json", MAX_RESULT_BYTES)
    summary = read_json_limited(d / "summary.json", MAX_RESULT_BYTES)
    bounded = {k: st["time_optimal"] for k, st in comp["sets"].items() if "time_optimal" in st}
    if not bounded:
        raise ValueError(f"{d / 'comparison.json'} has no time_optimal section: re-make it with train.py --evaluate {d}")
    learned = {st["paired"]["learned"] for st in comp["sets"].values() if "paired" in st}
    if len(learned) != 1:
        raise ValueError(f"{d / 'comparison.json'} names no single learned policy in its paired sections: {sorted(learned)}")
    algo = learned.pop()
    files = {int(f.stem[len("comparison_seed"):]): f for f in d.glob("comparison_seed*.json")
             if f.stem[len("comparison_seed"):].isdigit()}
    shipped = [s for s in summary["seeds"] if s not in files]
    if len(shipped) != 1 or sorted(files) != sorted(s for s in summary["seeds"] if s != shipped[0]):
        raise ValueError(f"{d}: summary.json's seeds {summary['seeds']} should be the shipped one plus those of "
                         f"comparison_seed<s>.json ({sorted(files)})")

    def gaps(c: Mapping[str, Any]) -> dict[str, float]:
        return {k: v for name, st in c["sets"].items() for k, v in set_metrics(st, name, algo).items()
                if k.endswith("_optimality_gap")}

    results = {shipped[0]: {"metrics": gaps(comp)}}
    for s, f in sorted(files.items()):
        other = read_json_limited(f, MAX_RESULT_BYTES)
        for name in bounded:
            a, b = comp["sets"][name], other["sets"].get(name, {})
            if any(a.get(k) != b.get(k) for k in ("seeds", "randomize", "env_kwargs", "n_episodes")) or \
                    _starts(a) != _starts(b):
                raise ValueError(f"{f}: its {name} set is not comparison.json's (other episodes): no bounds for it")
        add_bounds(other, {k: v["t_opt_min"] for k, v in bounded.items()}, next(iter(bounded.values()))["source"])
        write_text_atomic(f, json.dumps(other, indent=2, allow_nan=False))
        results[s] = {"metrics": gaps(other)}
    new = summarize_seeds(results, confidence=summary["confidence"], seed=summary["bootstrap"]["seed"])["metrics"]
    summary["metrics"].update(new)
    write_text_atomic(d / "summary.json", json.dumps(summary, indent=2, allow_nan=False) + "\n")
    md = d / "summary.md"
    title = md.read_text(encoding="utf-8").splitlines()[0].removeprefix("# ") if md.is_file() else "Summary across seeds"
    write_text_atomic(md, summary_markdown(summary, title))
    return new


def _starts(st: Mapping[str, Any]) -> list[tuple]:
    # Each episode's seed and mission, of every policy of a comparison set.
    return [(p, e.get("seed"), e.get("l0_km"), e.get("lm_km")) for p, pol in sorted(st.get("policies", {}).items())
            for e in pol.get("episodes", [])]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m agents.harness.multiseed --add-gaps DIR [DIR ...]``: :func:`add_seed_gaps` of each dir."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m agents.harness.multiseed",
                                 description="The optimality gap over a shipped model's seeds (summary.json).")
    ap.add_argument("--add-gaps", nargs="+", required=True, metavar="DIR",
                    help="model dirs with comparison.json (with time_optimal), comparison_seed<s>.json and summary.json")
    args = ap.parse_args(argv)
    for d in args.add_gaps:
        try:
            new = add_seed_gaps(d)
        except (OSError, ValueError, KeyError) as e:
            print(f"python -m agents.harness.multiseed: {d}: {e}", file=sys.stderr)
            return 2
        for k, m in new.items():
            ci = "n/a" if m["ci_low"] is None else f"[{100 * m['ci_low']:+.1f}, {100 * m['ci_high']:+.1f}] %"
            mean = "n/a" if m["mean"] is None else f"{100 * m['mean']:+.1f} %"
            print(f"{d}: {k} over seeds {', '.join(m['per_seed'])}: mean {mean}, CI {ci}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
