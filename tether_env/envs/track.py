"""Ground points of the host and the subsatellite, for the envs' info.

The host flies the paper's circular orbit (radius ``r0_km``) with the given inclination, RAAN and
initial argument of latitude, propagated by the Markley-Jeletic J2 propagator
(:mod:`tether_env.orbit`). Its track depends only on the control step, so it is computed
vectorized in chunks of ``CHUNK_STEPS`` steps, kept in a small cache shared by the episodes
(at most ``CACHE_CHUNKS`` chunks: memory does not grow with the episode length), and each value is
the same as a whole-episode precomputation would give. The subsatellite is the host
plus the tether vector ``l (cos phi cos Theta, cos phi sin Theta, sin phi)`` of the dynamics'
orbital frame (X radial, Y along-track, Z orbit normal), turned into Earth-fixed axes.

Approximation: the tether dynamics assume a Keplerian circular orbit while the track includes J2;
the difference in the host's position is of order J2 r0 (a few km), far below what a ground-track
display resolves.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np

from tether_env import orbit

#: Control steps per chunk of the host track, and chunks kept (about 1 KB per step).
CHUNK_STEPS = 512
CACHE_CHUNKS = 8


class _Chunk:
    """The host track at steps ``[c * CHUNK_STEPS, (c + 1) * CHUNK_STEPS)``."""

    __slots__ = ("frame", "frame_t", "host", "lat_deg", "lon_deg", "alt_km")

    def __init__(self, prop: orbit.J2Propagator, jd0: float, epoch, dt_s: float, c: int):
        k0 = c * CHUNK_STEPS
        # Integer-valued floats times dt_s: exactly the times of a whole-episode np.arange(n) * dt_s.
        t_s = np.arange(k0, k0 + CHUNK_STEPS, dtype=np.float64) * dt_s
        r, v = prop.propagate(t_s)
        self.lat_deg, self.lon_deg, self.alt_km = orbit.ground_track(r, t_s, epoch)
        gmst = orbit.gmst_rad(jd0 + t_s / 86400.0)
        X, Y, Z = orbit._lvlh_axes(r, v)
        r_ecef = orbit.eci_to_ecef(r, gmst)
        axes_ecef = np.stack([orbit.eci_to_ecef(A, gmst) for A in (X, Y, Z)], axis=1)  # (n, 3 axes, 3)
        # Per step: the host's Earth-fixed position and orbital-frame axes as 12 floats
        # (r, X, Y, Z); Python lists make the single env's per-step lookups cheap.
        frame = np.concatenate([r_ecef, axes_ecef.reshape(CHUNK_STEPS, 9)], axis=1)
        self.frame = [tuple(row) for row in frame.tolist()]
        self.frame_t = np.ascontiguousarray(frame.T)  # (12, n): a batch gathers contiguous rows
        self.host = list(zip(self.lat_deg.tolist(), self.lon_deg.tolist(), self.alt_km.tolist()))


class HostTrack:
    """Host ground track and Earth-fixed orbital-frame axes at any control step ``k >= 0``
    (time ``k * control_interval_min``), computed in cached chunks."""

    def __init__(self, params):
        p = params
        self._dt_s = p.control_interval_min * 60.0
        self._prop = orbit.J2Propagator.from_elements(
            p.r0_km, 0.0, p.inclination_deg, p.raan_deg, 0.0, p.arg_lat0_deg, epoch=p.epoch
        )
        self._epoch = p.epoch
        self._jd0 = orbit.datetime_to_jd(p.epoch)
        self._chunks: OrderedDict[int, _Chunk] = OrderedDict()
        self._last_c = -1
        self._last: _Chunk | None = None

    def _chunk(self, c: int) -> _Chunk:
        ch = self._chunks.get(c)
        if ch is None:
            if c < 0:
                raise ValueError(f"control step must be >= 0, got chunk {c}")
            ch = _Chunk(self._prop, self._jd0, self._epoch, self._dt_s, c)
            self._chunks[c] = ch
            if len(self._chunks) > CACHE_CHUNKS:
                self._chunks.popitem(last=False)  # least recently used
        else:
            self._chunks.move_to_end(c)
        self._last_c, self._last = c, ch
        return ch

    def _gather(self, step: np.ndarray):
        """(frame (12, n), lat, lon, alt) of the host at integer steps ``step`` (n,)."""
        step = np.asarray(step, dtype=np.int64)
        c, j = np.divmod(step, CHUNK_STEPS)
        if c.size == 0 or c.min() == c.max():
            ch = self._chunk(int(c[0])) if c.size else self._chunk(0)
            return ch.frame_t[:, j], ch.lat_deg[j], ch.lon_deg[j], ch.alt_km[j]
        frame = np.empty((12, step.size))
        host = np.empty((3, step.size))
        for cc in np.unique(c).tolist():  # envs of a batch may be in different chunks
            m = c == cc
            ch = self._chunk(cc)
            jm = j[m]
            frame[:, m] = ch.frame_t[:, jm]
            host[0, m], host[1, m], host[2, m] = ch.lat_deg[jm], ch.lon_deg[jm], ch.alt_km[jm]
        return frame, host[0], host[1], host[2]

    def host_point(self, step) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lat_deg, lon_deg, alt_km) of the host at control steps ``step`` (int array)."""
        return self._gather(np.atleast_1d(step))[1:]

    def sub_ecef(self, step, l_km, theta_rad, phi_rad) -> np.ndarray:
        """Earth-fixed subsatellite position(s), km; every argument may be an array of the same shape."""
        frame = self._gather(np.atleast_1d(step).reshape(-1))[0]
        shape = np.shape(step)
        x, y, z = _sub_point(np, frame.reshape((12,) + shape), l_km, theta_rad, phi_rad)
        return np.stack([x, y, z], axis=-1)

    def fill_info(self, info: dict, step: int, l_km: float, theta_rad: float, phi_rad: float) -> None:
        """Add host_* and sub_* ground points for one env at control step ``step`` (plain floats)."""
        c, j = divmod(step, CHUNK_STEPS)
        ch = self._last if c == self._last_c else self._chunk(c)
        info["host_lat_deg"], info["host_lon_deg"], info["host_alt_km"] = ch.host[j]
        x, y, z = _sub_point(math, ch.frame[j], l_km, theta_rad, phi_rad)
        _check_radius(x * x + y * y + z * z)
        info["sub_lat_deg"], info["sub_lon_deg"], info["sub_alt_km"] = orbit._geodetic_xyz(math, x, y, z)

    def batch(self, step: np.ndarray, l_km: np.ndarray, theta_rad: np.ndarray, phi_rad: np.ndarray) -> dict:
        """The same six keys for a batch of envs, as arrays."""
        frame, host_lat, host_lon, host_alt = self._gather(step)
        x, y, z = _sub_point(np, frame, l_km, theta_rad, phi_rad)
        _check_radius(np.min(x * x + y * y + z * z, initial=np.inf))
        lat, lon, alt = orbit._geodetic_xyz(np, x, y, z)
        return {
            "host_lat_deg": host_lat,
            "host_lon_deg": host_lon,
            "host_alt_km": host_alt,
            "sub_lat_deg": lat,
            "sub_lon_deg": lon,
            "sub_alt_km": alt,
        }


def _sub_point(xp, frame, l_km, theta_rad, phi_rad):
    """Earth-fixed (x, y, z) of the subsatellite: host r + l (cos phi cos Theta X + cos phi sin Theta Y
    + sin phi Z). ``frame`` is the 12 components (r, X, Y, Z); xp is math (floats) or numpy."""
    rx, ry, rz, xx, xy, xz, yx, yy, yz, zx, zy, zz = frame
    lc = l_km * xp.cos(phi_rad)
    a = lc * xp.cos(theta_rad)
    b = lc * xp.sin(theta_rad)
    c = l_km * xp.sin(phi_rad)
    return rx + a * xx + b * yx + c * zx, ry + a * xy + b * yy + c * zy, rz + a * xz + b * yz + c * zz


def _check_radius(r2_km2) -> None:
    # ecef_to_geodetic's domain (Vermeille's formula is valid outside the ellipsoid's evolute).
    if r2_km2 < (0.015 * orbit.R_EARTH_KM) ** 2:
        raise ValueError("the subsatellite must stay more than ~100 km from the Earth's centre for its ground point")
