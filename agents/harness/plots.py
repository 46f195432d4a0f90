"""Figures of a run: the learning curve, the paper case's time histories and ground tracks.

Each policy gets its own colour, line style, width and marker (:func:`policy_styles`), drawn
widest first, so that a policy whose curve lies on another's is still visible; the ground-track
figure adds a panel of each subsatellite's offset from the host (km), since at world scale a
100 km tether is invisible. All figures use the Agg canvas (no pyplot state).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["ground_tracks", "learning_curve", "make_plots", "policy_styles", "time_histories"]

_STYLES = (
    dict(color="C0", ls="-", lw=2.8, marker=None, alpha=0.75),
    dict(color="C3", ls="--", lw=1.7, marker="o"),
    dict(color="C2", ls=":", lw=1.5, marker="^"),
    dict(color="C4", ls="-.", lw=1.3, marker="s"),
    dict(color="C1", ls=(0, (5, 1, 1, 1)), lw=1.1, marker="x"),
)


def policy_styles(names: list[str]) -> dict[str, dict[str, Any]]:
    """A distinct plot style per policy name (colour, dash pattern, width, marker, z-order)."""
    out = {}
    for i, n in enumerate(names):
        st = dict(_STYLES[i % len(_STYLES)])
        st["zorder"] = 2 + i  # narrower lines on top
        out[n] = st
    return out


def _figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _plot(ax, x, y, st: Mapping[str, Any], i: int, n_points: int, label: str | None):
    kw = {k: v for k, v in st.items() if k not in ("ls", "marker")}
    marker = st.get("marker")
    # Markers at staggered positions, so coinciding curves show every policy's marks.
    every = (int(i * max(1, n_points // 40)), max(1, n_points // 12)) if marker else None
    return ax.plot(x, y, linestyle=st["ls"], marker=marker, markevery=every, ms=4, mfc="none", label=label, **kw)


def time_histories(results: Mapping[str, Any], path: Path, title: str):
    """``l``, Theta, phi and tension over time, one line per policy; returns the Figure."""
    names = list(results)
    styles = policy_styles(names)
    fig = _figure((7, 9.5))
    axs = fig.subplots(4, 1, sharex=True)
    for key, ax, lab in zip(("l_km", "theta_deg", "phi_deg", "tension_N"), axs, ("l [km]", "Theta [deg]", "phi [deg]", "tension [N]")):
        for i, n in enumerate(names):
            h = results[n].history
            _plot(ax, h["t_min"], h[key], styles[n], i, len(h["t_min"]), n)
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8)
    axs[-1].set_xlabel("t [min]")
    axs[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return fig


def ground_tracks(results: Mapping[str, Any], path: Path, title: str):
    """World map of the host and each policy's subsatellite track, plus a panel of the subsatellite's
    offset from the host (km east/north); returns the Figure."""
    from tether_env.groundtrack_plot import split_at_antimeridian

    names = list(results)
    styles = policy_styles(names)
    fig = _figure((9, 8.5))
    ax, ax2 = fig.subplots(2, 1, gridspec_kw={"height_ratios": [1.1, 1]})
    longest = max(names, key=lambda n: len(results[n].history["t_min"]))
    h = results[longest].history
    lat, lon = split_at_antimeridian(h["host_lat_deg"], h["host_lon_deg"])
    ax.plot(lon, lat, color="0.2", lw=4.0, alpha=0.35, label="host", zorder=1)
    km_per_deg = np.pi * 6371.0 / 180.0
    for i, n in enumerate(names):
        h = results[n].history
        lat, lon = split_at_antimeridian(h["sub_lat_deg"], h["sub_lon_deg"])
        _plot(ax, lon, lat, styles[n], i, len(lat), f"subsatellite ({n})")
        hl, hn = np.asarray(h["host_lat_deg"], float), np.asarray(h["host_lon_deg"], float)
        dlon = (np.asarray(h["sub_lon_deg"], float) - hn + 180.0) % 360.0 - 180.0
        east = dlon * km_per_deg * np.cos(np.radians(hl))
        north = (np.asarray(h["sub_lat_deg"], float) - hl) * km_per_deg
        _plot(ax2, east, north, styles[n], i, len(east), f"{n}")
    ax.set_xlim(-180, 180)
    ax.set_ylim(-90, 90)
    ax.set_xlabel("longitude [deg]")
    ax.set_ylabel("latitude [deg]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    ax2.plot([0], [0], "ks", ms=5, label="host")
    ax2.set_xlabel("subsatellite east of host [km]")
    ax2.set_ylabel("north of host [km]")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return fig


def learning_curve(episodes_csv: Path, comp: Mapping[str, Any], learned: str, path: Path, title: str):
    """Training-episode returns (dots and a moving mean) against the final comparison's means."""
    fig = _figure((7, 4))
    ax = fig.subplots()
    rows = episodes_csv.read_text().splitlines()[1:] if episodes_csv.is_file() else []
    data = np.loadtxt(rows, delimiter=",", ndmin=2) if rows else np.empty((0, 2))
    if data.size:
        ts, r = data[:, 0], data[:, 1]
        order = np.argsort(ts, kind="stable")
        ts, r = ts[order], r[order]
        ax.plot(ts, r, ".", ms=2, alpha=0.3, label="training episodes")
        w = max(1, min(50, len(r) // 10))
        if len(r) >= w:
            ax.plot(ts[w - 1:], np.convolve(r, np.ones(w) / w, mode="valid"), lw=2, label=f"moving mean ({w})")
    styles = policy_styles(list(comp["policies"]))
    for n, pol in comp["policies"].items():
        st = styles[n]
        ax.axhline(pol["mean_return"], color=st["color"], ls=st["ls"], lw=1.5, label=f"{n}, eval mean {pol['mean_return']:.2f}")
    ax.set_xlabel("timesteps")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return fig


def make_plots(results: Mapping[str, Any], comp: Mapping[str, Any], out: Path, env_id: str, learned: str) -> list[Path]:
    """``learning_curve.png`` (if ``episodes.csv`` is there), ``time_histories.png``, ``ground_tracks.png``."""
    written = []
    if (out / "episodes.csv").is_file():
        learning_curve(out / "episodes.csv", comp, learned, out / "learning_curve.png", f"Learning curve, {env_id}")
        written.append(out / "learning_curve.png")
    time_histories(results, out / "time_histories.png", f"{env_id}, paper's case")
    ground_tracks(results, out / "ground_tracks.png", f"Ground tracks, {env_id}, paper's case")
    return written + [out / "time_histories.png", out / "ground_tracks.png"]
