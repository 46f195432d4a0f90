"""Comparison reports: :func:`summarize` (metrics over episodes), ``comparison.json`` and ``comparison.md``."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from agents.harness.config import _plain
from agents.harness.rundir import write_text

__all__ = ["METRICS", "MISSION_TIME_DEFINITION", "GAP_DEFINITION", "TUNED_LAW", "VERDICT_CONFIDENCE", "build_comparison",
           "add_bounds", "comparison_markdown", "optimality_gap",
           "paired_difference", "summarize", "time_verdict", "verdict_lines", "write_comparison"]

#: Metric name -> per-episode key. Each appears in comparison.json as ``mean_<name>`` and
#: ``std_<name>`` (population std over the episodes); ``success_rate`` and
#: ``mean_mission_time_min`` also appear under their plain names.
METRICS = (
    "success_rate",
    "mission_time_min",
    "final_mission_function",
    "final_abs_theta_deg",
    "final_abs_phi_deg",
    "final_length_error_km",
    "peak_tension_N",
    "return",
)

MISSION_TIME_DEFINITION = (
    "mission_time_min is the time of success; failures and time-limit truncations count as max_time_min. "
    "success_weighted_mission_time_min = mean over all episodes of that (= mean_mission_time_min: a policy "
    "cannot look fast by failing); mean_mission_time_successes_min = mean over the successful episodes only"
)


def summarize(episodes: list[dict]) -> dict[str, Any]:
    """Mean and std of every metric in :data:`METRICS` over the episodes, plus the episodes.

    Keys: ``n_episodes``, ``n_successes``, ``success_rate`` (fraction of episodes that succeed,
    0..1), ``mean_<m>``/``std_<m>`` for each metric (``mean_success_rate`` equals ``success_rate``;
    ``mean_mission_time_min`` in minutes), ``mean_mission_time_successes_min`` (successful episodes
    only; None without one), ``success_weighted_mission_time_min`` (all episodes, failures at
    ``max_time_min``; see :data:`MISSION_TIME_DEFINITION`) and ``episodes``. A metric that is None
    in every episode has mean and std None.
    """
    if not episodes:
        raise ValueError("summarize needs at least one episode")
    out: dict[str, Any] = {"n_episodes": len(episodes)}
    for m in METRICS:
        if m == "success_rate":
            vals = [1.0 if e["success"] else 0.0 for e in episodes]
        else:
            vals = [e[m] for e in episodes if e[m] is not None]
        arr = np.asarray(vals, dtype=float)
        out[f"mean_{m}"] = float(arr.mean()) if arr.size else None
        out[f"std_{m}"] = float(arr.std()) if arr.size else None
    out["success_rate"] = out["mean_success_rate"]
    succ = [e["mission_time_min"] for e in episodes if e["success"]]
    out["n_successes"] = len(succ)
    out["mean_mission_time_successes_min"] = float(np.mean(succ)) if succ else None
    out["success_weighted_mission_time_min"] = out["mean_mission_time_min"]
    out["episodes"] = episodes
    return out


#: The tuned classical law (agents/rate_tracking.py), the law a learned policy is judged against.
TUNED_LAW = "rate_tracking"
#: Confidence level of the paired interval behind the verdict.
VERDICT_CONFIDENCE = 0.95


def paired_difference(a: Sequence[float], b: Sequence[float], confidence: float = 0.95) -> dict[str, Any]:
    """The mean of the paired differences ``a[i] - b[i]`` and its two-sided Student-t interval.

    The interval is ``mean +- t_{(1 + confidence) / 2, n - 1} * s / sqrt(n)`` (``scipy.stats.t``
    quantile, ``s`` the sample standard deviation of the differences, ddof 1): the standard
    paired t-interval, which treats the pairs as independent draws. Values keep the units of
    ``a`` and ``b`` (minutes for mission times).

    Returns:
        ``{"n", "mean", "sd", "ci_low", "ci_high", "confidence", "method"}``; all values equal
        give the zero-width interval ``(mean, mean)``.

    Raises:
        ValueError: ``a`` and ``b`` differ in length, have fewer than 2 pairs or a non-finite
            value, or ``confidence`` is not in (0, 1).
    """
    from scipy.stats import t

    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.ndim != 1 or x.shape != y.shape:
        raise ValueError(f"paired_difference needs two sequences of equal length, got {x.shape} and {y.shape}")
    if x.size < 2:
        raise ValueError(f"paired_difference needs at least 2 pairs, got {x.size}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("paired_difference needs finite values")
    if isinstance(confidence, bool) or not isinstance(confidence, (int, float)) or not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be a number in (0, 1), got {confidence!r}")
    d = x - y
    n = int(d.size)
    mean, sd = float(d.mean()), float(d.std(ddof=1))
    half = float(t.ppf(0.5 + 0.5 * confidence, n - 1)) * sd / math.sqrt(n)
    return {"n": n, "mean": mean, "sd": sd, "ci_low": mean - half, "ci_high": mean + half,
            "confidence": float(confidence), "method": "paired Student-t interval (scipy.stats.t)"}


def time_verdict(paired: Mapping[str, Any]) -> str:
    """The verdict on a paired difference of times (:func:`paired_difference`, ``a - b``):
    ``"faster"`` if its interval lies below 0 (``a`` takes less time), ``"slower"`` if above 0,
    else ``"no difference shown"``."""
    if paired["ci_high"] < 0.0:
        return "faster"
    if paired["ci_low"] > 0.0:
        return "slower"
    return "no difference shown"


def _paired_section(policies: Mapping[str, Mapping[str, Any]], learned: str) -> dict[str, Any] | None:
    """The learned policy against :data:`TUNED_LAW` (else the classical law of the lowest mean
    mission time) on one set's episodes, paired episode by episode; None with fewer than 2 pairs.
    Every policy of a set flies the same scenarios (seed ``i`` for episode ``i``), checked here."""
    laws = [p for p in policies if p != learned]
    if learned not in policies or not laws:
        return None
    law = TUNED_LAW if TUNED_LAW in laws else min(laws, key=lambda p: policies[p]["mean_mission_time_min"])
    ea, eb = policies[learned]["episodes"], policies[law]["episodes"]
    if [e.get("seed") for e in ea] != [e.get("seed") for e in eb]:
        raise ValueError(f"{learned} and {law} flew different episodes (reset seeds); they cannot be paired")
    if len(ea) < 2:
        return None
    stats = paired_difference([e["mission_time_min"] for e in ea], [e["mission_time_min"] for e in eb],
                              VERDICT_CONFIDENCE)
    return {"learned": learned, "law": law, "metric": "mission_time_min",
            "difference": "learned minus law, min per episode (the same episodes)", "unit": "min", **stats,
            "verdict": time_verdict(stats)}


#: What the optimality gap is (comparison.json's ``optimality_gap``).
GAP_DEFINITION = ("t_policy / t_opt - 1, mean over the episodes that the policy succeeds on and that have a "
                  "time-optimal bound t_opt (agents.optimal's table of the evaluation sets' starts)")


def _time_optimal_section(bounds: Sequence[float | None], source: str) -> dict[str, Any]:
    have = [b for b in bounds if b is not None]
    return {"t_opt_min": list(bounds), "n_bounded": len(have),
            "mean_t_opt_min": float(np.mean(have)) if have else None, "source": source}


def optimality_gap(episodes: Sequence[Mapping[str, Any]], bounds: Sequence[float | None]) -> dict[str, Any]:
    """The mean gap ``t / t_opt - 1`` of a policy's episodes to their bounds (:data:`GAP_DEFINITION`):
    ``{"mean", "n"}``, mean None where no episode both succeeds and has a bound."""
    if len(episodes) != len(bounds):
        raise ValueError(f"{len(episodes)} episodes but {len(bounds)} bounds")
    gaps = [e["mission_time_min"] / b - 1.0 for e, b in zip(episodes, bounds) if e["success"] and b is not None]
    return {"mean": float(np.mean(gaps)) if gaps else None, "n": len(gaps)}


def add_bounds(comp: dict[str, Any], bounds: Mapping[str, Sequence[float | None]], source: str) -> dict[str, Any]:
    """Give the comparison document ``comp``, in place, ``time_optimal`` on each set that ``bounds``
    (set name -> each episode's bound, min, None where unknown) covers, each policy of it its
    ``optimality_gap`` (:func:`optimality_gap`) and, with any, ``optimality_gap_definition``; returns ``comp``."""
    for name, st in comp["sets"].items():
        b = bounds.get(name)
        if b is not None and any(v is not None for v in b):
            st["time_optimal"] = _time_optimal_section(b, source)
            for pol in st["policies"].values():
                pol["optimality_gap"] = optimality_gap(pol["episodes"], b)
    if any("time_optimal" in st for st in comp["sets"].values()):
        comp["optimality_gap_definition"] = GAP_DEFINITION
    return comp


def build_comparison(env_id: str, env_kwargs: Mapping[str, Any], sets: Mapping[str, Mapping[str, Any]],
                     episodes: Mapping[str, Mapping[str, list[dict]]], seed_policy: str = "",
                     skipped: Mapping[str, str] | None = None, learned: str | None = None,
                     bounds: Mapping[str, Sequence[float | None]] | None = None,
                     bounds_source: str = "") -> dict[str, Any]:
    """The ``comparison.json`` document.

    Args:
        env_id, env_kwargs: the eval env.
        sets: set name -> its description (:meth:`agents.evaluation.sets.EvalSet.info`).
        episodes: set name -> policy name -> per-episode metrics.
        seed_policy: which seeds training, tuning and evaluation use.
        skipped: policy name -> why it is not in the comparison.
        learned: the learned policy's name; with it, every set of at least 2 episodes gets
            ``paired``: its mission time minus the tuned law's (:data:`TUNED_LAW`, else the
            classical law of the lowest mean mission time), :func:`paired_difference` plus
            ``learned``, ``law`` and ``verdict`` (:func:`time_verdict`).
        bounds: set name -> each episode's time-optimal bound (min, None where unknown); a set with
            one gets ``time_optimal`` (the bounds, their mean, ``bounds_source``) and each policy
            ``optimality_gap`` (:func:`optimality_gap`).

    Layout: ``sets.<set>`` = the set's description plus ``policies.<policy>`` = :func:`summarize`.
    The top level keeps the randomized set's ``n_episodes``, ``seed``, ``randomize`` and
    ``policies`` (per policy ``success_rate``, ``mean_mission_time_min``, ...); without a randomized
    set, ``policies`` is the first set's (``policies_set`` names it).
    """
    if not sets:
        raise ValueError("build_comparison needs at least one evaluation set")
    out_sets: dict[str, Any] = {}
    for name, info in sets.items():
        out_sets[name] = {**_plain(dict(info)), "policies": {p: summarize(eps) for p, eps in episodes[name].items()}}
        paired = _paired_section(out_sets[name]["policies"], learned) if learned is not None else None
        if paired is not None:
            out_sets[name]["paired"] = paired
    top = "randomized" if "randomized" in out_sets else next(iter(out_sets))
    t = out_sets[top]
    comp = {
        "env_id": env_id,
        "env_kwargs": _plain(env_kwargs),
        "n_episodes": t["n_episodes"],
        "seed": t["seeds"][0],
        "randomize": t["randomize"],
        "mission_time_definition": MISSION_TIME_DEFINITION,
        "seed_policy": seed_policy,
        "policies_set": top,
        "policies": t["policies"],
        "sets": out_sets,
    }
    add_bounds(comp, bounds or {}, bounds_source)
    if skipped:
        comp["policies_skipped"] = dict(skipped)
    return comp


_LABELS = {
    "success_rate": ("success rate", "{:.2f}"),
    "mission_time_min": ("success-weighted mission time [min]", "{:.1f}"),
    "final_mission_function": ("final M", "{:.3g}"),
    "final_abs_theta_deg": ("final abs Theta [deg]", "{:.2f}"),
    "final_abs_phi_deg": ("final abs phi [deg]", "{:.2f}"),
    "final_length_error_km": ("final abs(l - lm) [km]", "{:.3g}"),
    "peak_tension_N": ("peak tension [N]", "{:.1f}"),
    "return": ("return", "{:.2f}"),
}


def _set_table(s: Mapping[str, Any]) -> list[str]:
    pols = s["policies"]
    names = list(pols)
    single = s["n_episodes"] == 1
    bound = s.get("time_optimal")  # a column of its own: how many starts it covers and their mean time

    def row(label: str, cells: list[str], bound_cell: str = "") -> str:
        return f"| {label} | " + " | ".join(cells + ([bound_cell] if bound else [])) + " |"

    head = names + (["time_optimal"] if bound else [])
    lines = ["| metric | " + " | ".join(head) + " |", "|---|" + "---|" * len(head)]
    for m in METRICS:
        label, fmt = _LABELS[m]
        cells = []
        for n in names:
            mu, sd = pols[n][f"mean_{m}"], pols[n][f"std_{m}"]
            cells.append("n/a" if mu is None else (fmt.format(mu) if single else f"{fmt.format(mu)} ± {fmt.format(sd)}"))
        lines.append(row(label, cells))
        if m == "success_rate":
            lines.append(row("successes", [f"{pols[n]['n_successes']}/{pols[n]['n_episodes']}" for n in names],
                             bound and f"{bound['n_bounded']}/{s['n_episodes']} bounded"))
            lines.append(row("mean mission time of successes [min]",
                             ["n/a" if pols[n]["mean_mission_time_successes_min"] is None
                              else f"{pols[n]['mean_mission_time_successes_min']:.1f}" for n in names],
                             bound and f"{bound['mean_t_opt_min']:.1f}"))
            if bound:
                gaps = [pols[n]["optimality_gap"] for n in names]
                lines.append(row("gap to the time-optimal bound",
                                 ["n/a" if g["mean"] is None else f"{100 * g['mean']:+.1f} % ({g['n']})" for g in gaps]))
    ends = []
    for n in names:
        e0 = pols[n]["episodes"][0]
        ends.append(f"{e0['termination_reason'] or 'running'} at {e0['t_end_min']:.1f} min, R={e0['return']:.2f}")
    b0 = bound["t_opt_min"][0] if bound else None
    lines.append(row(f"episode 0 ({'exact case' if pols[names[0]]['episodes'][0].get('paper_case') else 'seed ' + str(s['seeds'][0])})",
                     ends, "n/a" if b0 is None else f"{b0:.1f} min"))
    return lines


def comparison_markdown(comp: Mapping[str, Any]) -> str:
    """``comparison.json`` as Markdown: one table per evaluation set (mean ± std, one column per policy),
    then the verdicts of the paired sections (:func:`verdict_lines`)."""
    lines = [
        f"# Comparison on {comp['env_id']}",
        "",
        f"Eval env kwargs: `{comp.get('env_kwargs', {})}`; deterministic policies. Seeds: {comp.get('seed_policy', '')}",
        "",
    ]
    if comp.get("policies_skipped"):
        lines += [f"Not compared: {', '.join(f'{k} ({v})' for k, v in comp['policies_skipped'].items())}.", ""]
    for name, s in comp["sets"].items():
        lines += [
            f"## {name}: {s['n_episodes']} episode{'s' if s['n_episodes'] != 1 else ''}",
            "",
            f"{s.get('description', '')}; env kwargs `{s.get('env_kwargs', {})}`, reset seeds {s['seeds'][0]}.."
            f"{s['seeds'][1]}, start half-widths `{s.get('randomize', {})}`.",
            "",
            *_set_table(s),
            "",
        ]
    verdicts = verdict_lines(comp)
    if verdicts:
        lines += ["## Verdict", "",
                  "The evaluated policy's mission time minus the law's, paired episode by episode over the same "
                  "episodes of a set (a failure counts max_time_min), with the paired t-interval; faster or slower "
                  "only when the interval excludes 0.", "", *(f"- {v}" for v in verdicts), ""]
    lines += [
        "Mission time is the time of success; an episode that fails or hits the time limit counts as "
        "max_time_min (the success-weighted mission time); the mean of successes leaves those out. Final "
        "values are at the episode's last state.",
    ]
    if comp.get("optimality_gap_definition"):
        lines += ["", f"time_optimal: the minimum mission time of each start, from the bound table; gap = "
                      f"{comp['optimality_gap_definition']}, with the number of such episodes in brackets."]
    return "\n".join(lines) + "\n"


def _verdict_sentence(p: Mapping[str, Any]) -> str:
    law = "the tuned law" if p["law"] == TUNED_LAW else f"{p['law']} (the best classical law here)"
    ci = f"{100 * p['confidence']:g} % CI [{p['ci_low']:.2f}, {p['ci_high']:.2f}]"
    if p["verdict"] == "faster":
        return f"{p['learned']} is faster than {law} by {-p['mean']:.2f} min per mission, {ci}"
    if p["verdict"] == "slower":
        return f"{p['learned']} is slower than {law} by {p['mean']:.2f} min per mission, {ci}"
    return f"{p['learned']} against {law}: no difference shown ({p['mean']:+.2f} min per mission), {ci}"


def verdict_lines(comp: Mapping[str, Any], md_path: Path | str | None = None) -> list[str]:
    """One line per set with a ``paired`` section (:func:`build_comparison`), e.g. ``verdict
    (missions, 40 paired): ppo is faster than the tuned law by 1.23 min per mission, 95 % CI
    [-2.01, -0.45]``; with ``md_path``, each ends ``(see <md_path>)``."""
    see = "" if md_path is None else f" (see {md_path})"
    return [f"verdict ({name}, {s['paired']['n']} paired): {_verdict_sentence(s['paired'])}{see}"
            for name, s in comp["sets"].items() if s.get("paired")]


def write_comparison(out: Path, comp: Mapping[str, Any]) -> str:
    """Write ``comparison.json`` and ``comparison.md`` (atomically); returns the Markdown."""
    write_text(out / "comparison.json", json.dumps(comp, indent=2, allow_nan=False))
    md = comparison_markdown(comp)
    write_text(out / "comparison.md", md)
    return md
