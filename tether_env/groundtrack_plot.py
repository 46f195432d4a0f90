"""Ground-track plots (PNG) on a plain latitude/longitude graticule.

No coastlines are drawn: nothing here loads map data, so it works offline and
needs matplotlib only.  (An offline coastline/land source exists on PyPI --
``global-land-mask`` ships a ~2.5 MB land raster -- but it is not a dependency.)
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

__all__ = ["plot_ground_tracks", "split_at_antimeridian"]


def split_at_antimeridian(lat_deg, lon_deg) -> tuple[np.ndarray, np.ndarray]:
    """Insert edge points and NaN breaks where a track crosses lon = +/-180 deg.

    Consecutive points whose longitudes differ by more than 180 deg are taken
    to wrap; the crossing latitude is interpolated so the line reaches the
    map edge on both sides.  Returns (lat_deg, lon_deg) ready for plotting.
    """
    lat = np.asarray(lat_deg, dtype=float).reshape(-1)
    lon = np.asarray(lon_deg, dtype=float).reshape(-1)
    if lat.shape != lon.shape:
        raise ValueError(f"lat_deg and lon_deg must have the same length; got {lat.size}, "
                         f"{lon.size}")
    lon = (lon + 180.0) % 360.0 - 180.0
    if lat.size < 2:
        return lat, lon
    d = np.diff(lon)
    wraps = np.flatnonzero(np.abs(d) > 180.0)
    if wraps.size == 0:
        return lat, lon
    out_lat, out_lon, start = [], [], 0
    for k in wraps:
        edge = 180.0 if d[k] < 0 else -180.0  # eastward wrap goes out at +180
        lon2 = lon[k + 1] + 2.0 * edge  # next point, unwrapped next to lon[k]
        frac = (edge - lon[k]) / (lon2 - lon[k]) if lon2 != lon[k] else 0.0
        lat_x = lat[k] + frac * (lat[k + 1] - lat[k])
        out_lat += [lat[start:k + 1], [lat_x, np.nan, lat_x]]
        out_lon += [lon[start:k + 1], [edge, np.nan, -edge]]
        start = k + 1
    out_lat.append(lat[start:])
    out_lon.append(lon[start:])
    return np.concatenate(out_lat), np.concatenate(out_lon)


_KM_PER_DEG = np.pi * 6371.0 / 180.0  # ground distance per degree on a 6371 km sphere
_DASH_PT = 6.0  # length of one dash of the interleaved line styles, in points


def _ground_offset_km(lat_deg, lon_deg, lat0_deg, lon0_deg) -> tuple[np.ndarray, np.ndarray]:
    """East and north ground offsets (km, local flat-Earth scale) of one track from another,
    over their common length (points are paired by index, i.e. by time step)."""
    n = min(np.size(lat_deg), np.size(lat0_deg))
    lat = np.asarray(lat_deg, dtype=float).reshape(-1)[:n]
    lon = np.asarray(lon_deg, dtype=float).reshape(-1)[:n]
    lat0 = np.asarray(lat0_deg, dtype=float).reshape(-1)[:n]
    lon0 = np.asarray(lon0_deg, dtype=float).reshape(-1)[:n]
    dlon = (lon - lon0 + 180.0) % 360.0 - 180.0
    return dlon * _KM_PER_DEG * np.cos(np.radians(lat0)), (lat - lat0) * _KM_PER_DEG


def _interleaved_dashes(k: int, n: int):
    """Line style of the k-th of n tracks that may lie on top of each other: each is drawn only
    on its own 1/n of every dash period, so coincident lines alternate instead of hiding each other
    (a single line gets gaps through which the line below shows)."""
    if n <= 1:
        return (0.0, (_DASH_PT, 0.7 * _DASH_PT))
    # On while (s + offset) mod (n L) < L, i.e. on [k L, (k+1) L) of each period.
    return (((n - k) % n) * _DASH_PT, (_DASH_PT, (n - 1) * _DASH_PT))


def plot_ground_tracks(tracks: Mapping[str, tuple], path, title: str = "Ground track", *,
                       figsize: tuple[float, float] = (10.0, 5.4), dpi: int = 120,
                       grid_step_deg: float = 30.0, offset_from: str | None = "auto") -> Path:
    """Write a PNG of ground tracks on a lat/lon graticule (equirectangular).

    tracks maps a label to (lat_deg, lon_deg) arrays (e.g. from
    ``J2Propagator.ground_track``); lines are broken at +/-180 deg longitude
    and each track's first point is marked.  Uses the Agg canvas directly, so
    the global pyplot backend is untouched.  Returns the path written.

    Tracks a few km apart coincide at world scale, so none may hide another: the reference track
    (``offset_from``, else the first) is drawn wide and pale underneath, the others thin on top
    with interleaved dashes (each on its own share of every dash period), and each label gives the
    largest ground distance from the reference.

    With ``offset_from`` (a label in tracks), a second panel shows every other track's ground
    offset from that one, in km east and north (local flat-Earth scale, 6371 km sphere): a
    100 km tether is invisible at world scale. ``"auto"`` (the default) picks ``"host"`` when
    there is such a track and another one; None draws the world panel only.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    if not tracks:
        raise ValueError("tracks must contain at least one (lat_deg, lon_deg) track")
    if offset_from == "auto":
        offset_from = "host" if "host" in tracks and len(tracks) > 1 else None
    if offset_from is not None and offset_from not in tracks:
        raise ValueError(f"offset_from must be one of the track labels {list(tracks)}, 'auto' or None, "
                         f"got {offset_from!r}")
    for label, tr in tracks.items():
        if len(tr) < 2:
            raise ValueError(f"track {label!r} must be (lat_deg, lon_deg)")
        if np.size(tr[0]) != np.size(tr[1]):
            raise ValueError(f"track {label!r}: lat_deg and lon_deg must have the same length; got "
                             f"{np.size(tr[0])}, {np.size(tr[1])}")
    ref = offset_from if offset_from is not None else next(iter(tracks))
    others = [label for label in tracks if label != ref]
    colors = {label: f"C{i % 10}" for i, label in enumerate(tracks)}
    sep_km = {}
    for label in others:
        east, north = _ground_offset_km(tracks[label][0], tracks[label][1], tracks[ref][0], tracks[ref][1])
        d = np.hypot(east, north)
        sep_km[label] = float(np.nanmax(d)) if np.isfinite(d).any() else float("nan")

    if offset_from is not None:
        figsize = (figsize[0], figsize[1] * 1.6)
    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(2, 1, 1) if offset_from is not None else fig.add_subplot(1, 1, 1)
    order = [ref] + others  # the reference first: it lies underneath
    handles = []  # legend samples drawn without the interleaving offset, so that each shows a dash
    for k, label in enumerate(order):
        lat, lon = split_at_antimeridian(tracks[label][0], tracks[label][1])
        if lat.size and not np.isfinite(np.nanmax(np.abs(lat))):
            raise ValueError(f"track {label!r} has non-finite values")
        if label == ref:
            style = dict(lw=5.0, alpha=0.4, solid_capstyle="butt", zorder=2)
            text = str(label) if not others else f"{label} (wide, underneath)"
        else:
            style = dict(lw=1.6, linestyle=_interleaved_dashes(k - 1, len(others)), zorder=3)
            text = f"{label} (dashed; at most {sep_km[label]:.3g} km from {ref})"
        ax.plot(lon, lat, color=colors[label], **style)
        handles.append(Line2D([], [], color=colors[label], label=text, lw=style["lw"], alpha=style.get("alpha", 1.0),
                              linestyle="-" if label == ref else (0.0, (4.0, 2.0))))
        first = np.flatnonzero(np.isfinite(lat))
        if first.size:
            ax.plot(lon[first[0]], lat[first[0]], "o", ms=7 if label == ref else 4, color=colors[label],
                    alpha=0.6 if label == ref else 1.0, zorder=4)
    ticks_x = np.arange(-180.0, 180.0 + 1e-9, grid_step_deg)
    ticks_y = np.arange(-90.0, 90.0 + 1e-9, grid_step_deg)
    ax.set_xticks(ticks_x)
    ax.set_yticks(ticks_y)
    ax.grid(True, color="0.8", lw=0.6)
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlim(-180.0, 180.0)
    ax.set_ylim(-90.0, 90.0)
    ax.set_aspect("equal")
    ax.set_xlabel("longitude [deg]")
    ax.set_ylabel("geodetic latitude [deg]")
    ax.set_title(title)
    ax.legend(handles=handles, loc="lower left", fontsize="small", framealpha=0.85)
    if offset_from is not None:
        ax2 = fig.add_subplot(2, 1, 2)
        handles2 = []
        for k, label in enumerate(others):
            east, north = _ground_offset_km(tracks[label][0], tracks[label][1], tracks[ref][0], tracks[ref][1])
            dashed = len(others) > 1  # several offsets can coincide too (same start, same law)
            ax2.plot(east, north, color=colors[label], lw=1.4, zorder=3,
                     linestyle=_interleaved_dashes(k, len(others)) if dashed else "-")
            ax2.plot(east[:1], north[:1], "o", ms=4, color=colors[label], zorder=4)
            handles2.append(Line2D([], [], color=colors[label], lw=1.4, label=f"{label} - {ref}",
                                   linestyle=(0.0, (4.0, 2.0)) if dashed else "-"))
        handles2.append(ax2.plot([0], [0], "s", ms=7, color=colors[ref], zorder=5, label=f"{ref} (origin)")[0])
        ax2.set_aspect("equal", adjustable="datalim")
        ax2.grid(True, color="0.85", lw=0.6)
        ax2.set_xlabel(f"east of {ref} [km]")
        ax2.set_ylabel(f"north of {ref} [km]")
        ax2.set_title(f"ground offset from the {ref}", fontsize="medium")
        ax2.legend(handles=handles2, loc="best", fontsize="small")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, format="png")
    return path
