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


def plot_ground_tracks(tracks: Mapping[str, tuple], path, title: str = "Ground track", *,
                       figsize: tuple[float, float] = (10.0, 5.4), dpi: int = 120,
                       grid_step_deg: float = 30.0, offset_from: str | None = None) -> Path:
    """Write a PNG of ground tracks on a lat/lon graticule (equirectangular).

    tracks maps a label to (lat_deg, lon_deg) arrays (e.g. from
    ``J2Propagator.ground_track``); lines are broken at +/-180 deg longitude
    and each track's first point is marked.  Uses the Agg canvas directly, so
    the global pyplot backend is untouched.  Returns the path written.

    With ``offset_from`` (a label in tracks), a second panel shows every other track's ground
    offset from that one, in km east and north (local flat-Earth scale, 6371 km sphere): a
    100 km tether is invisible at world scale.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not tracks:
        raise ValueError("tracks must contain at least one (lat_deg, lon_deg) track")
    if offset_from is not None and offset_from not in tracks:
        raise ValueError(f"offset_from must be one of the track labels {list(tracks)}, got {offset_from!r}")
    if offset_from is not None:
        figsize = (figsize[0], figsize[1] * 1.6)
    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(2, 1, 1) if offset_from is not None else fig.add_subplot(1, 1, 1)
    for label, tr in tracks.items():
        if len(tr) < 2:
            raise ValueError(f"track {label!r} must be (lat_deg, lon_deg)")
        lat, lon = split_at_antimeridian(tr[0], tr[1])
        if lat.size and not np.isfinite(np.nanmax(np.abs(lat))):
            raise ValueError(f"track {label!r} has non-finite values")
        (line,) = ax.plot(lon, lat, lw=1.2, label=str(label))
        first = np.flatnonzero(np.isfinite(lat))
        if first.size:
            ax.plot(lon[first[0]], lat[first[0]], "o", ms=5, color=line.get_color())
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
    ax.legend(loc="lower left", fontsize="small", framealpha=0.85)
    if offset_from is not None:
        ax2 = fig.add_subplot(2, 1, 2)
        lat0 = np.asarray(tracks[offset_from][0], dtype=float)
        lon0 = np.asarray(tracks[offset_from][1], dtype=float)
        km_per_deg = np.pi * 6371.0 / 180.0
        for label, (lat, lon) in tracks.items():
            if label == offset_from:
                continue
            dlon = (np.asarray(lon, dtype=float) - lon0 + 180.0) % 360.0 - 180.0
            east = dlon * km_per_deg * np.cos(np.radians(lat0))
            north = (np.asarray(lat, dtype=float) - lat0) * km_per_deg
            (line,) = ax2.plot(east, north, lw=1.0, label=f"{label} - {offset_from}")
            ax2.plot(east[:1], north[:1], "o", ms=4, color=line.get_color())
        ax2.plot([0], [0], "ks", ms=5)
        ax2.set_aspect("equal", adjustable="datalim")
        ax2.grid(True, color="0.85", lw=0.6)
        ax2.set_xlabel(f"east of {offset_from} [km]")
        ax2.set_ylabel(f"north of {offset_from} [km]")
        ax2.legend(loc="best", fontsize="small")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, format="png")
    return path
