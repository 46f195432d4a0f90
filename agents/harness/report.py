"""Comparison reports: :func:`summarize` (metrics over episodes), ``comparison.json`` and ``comparison.md``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from agents.harness.config import _plain
from agents.harness.rundir import write_text

__all__ = ["METRICS", "build_comparison", "comparison_markdown", "summarize", "write_comparison"]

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

MISSION_TIME_DEFINITION = "time of success; failures and time-limit truncations count as max_time_min"


def summarize(episodes: list[dict]) -> dict[str, Any]:
    """Mean and std of every metric in :data:`METRICS` over the episodes, plus the episodes.

    Keys: ``n_episodes``, ``success_rate`` (fraction of episodes that succeed, 0..1),
    ``mean_<m>``/``std_<m>`` for each metric (``mean_success_rate`` equals ``success_rate``;
    ``mean_mission_time_min`` in minutes), ``mean_mission_time_successes_min`` and ``episodes``.
    A metric that is None in every episode has mean and std None.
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
    out["mean_mission_time_successes_min"] = float(np.mean(succ)) if succ else None
    out["episodes"] = episodes
    return out


def build_comparison(env_id: str, env_kwargs: Mapping[str, Any], n_episodes: int, seed: int,
                     randomize: Mapping[str, float], episodes_by_policy: Mapping[str, list[dict]]) -> dict[str, Any]:
    """The ``comparison.json`` document."""
    return {
        "env_id": env_id,
        "env_kwargs": _plain(env_kwargs),
        "n_episodes": n_episodes,
        "seed": seed,
        "randomize": dict(randomize),
        "mission_time_definition": MISSION_TIME_DEFINITION,
        "policies": {name: summarize(eps) for name, eps in episodes_by_policy.items()},
    }


_LABELS = {
    "success_rate": ("success rate", "{:.2f}"),
    "mission_time_min": ("mission time [min]", "{:.1f}"),
    "final_mission_function": ("final M", "{:.3g}"),
    "final_abs_theta_deg": ("final abs Theta [deg]", "{:.2f}"),
    "final_abs_phi_deg": ("final abs phi [deg]", "{:.2f}"),
    "final_length_error_km": ("final abs(l - lm) [km]", "{:.3g}"),
    "peak_tension_N": ("peak tension [N]", "{:.1f}"),
    "return": ("return", "{:.2f}"),
}


def comparison_markdown(comp: Mapping[str, Any]) -> str:
    """``comparison.json`` as a Markdown table (mean +- std, one column per policy)."""
    names = list(comp["policies"])
    lines = [
        f"# Comparison on {comp['env_id']}",
        "",
        f"env kwargs: `{comp.get('env_kwargs', {})}`; {comp['n_episodes']} episodes: the paper's exact case "
        f"+ {comp['n_episodes'] - 1} randomized (half-widths `{comp.get('randomize', {})}`, seeds "
        f"{comp.get('seed', '')}..), deterministic policies.",
        "",
        "| metric | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for m in METRICS:
        label, fmt = _LABELS[m]
        cells = []
        for n in names:
            pol = comp["policies"][n]
            mu, sd = pol[f"mean_{m}"], pol[f"std_{m}"]
            cells.append("n/a" if mu is None else f"{fmt.format(mu)} ± {fmt.format(sd)}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    cells = []
    for n in names:
        e0 = comp["policies"][n]["episodes"][0]
        cells.append(f"{e0['termination_reason']} at {e0['t_end_min']:.1f} min, R={e0['return']:.2f}")
    lines.append("| paper case | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Mission time is the time of success; an episode that fails or hits the time limit counts "
        "as max_time_min. Final values are at the episode's last state.",
    ]
    return "\n".join(lines) + "\n"


def write_comparison(out: Path, comp: Mapping[str, Any]) -> str:
    """Write ``comparison.json`` and ``comparison.md`` (atomically); returns the Markdown."""
    write_text(out / "comparison.json", json.dumps(comp, indent=2, allow_nan=False))
    md = comparison_markdown(comp)
    write_text(out / "comparison.md", md)
    return md
