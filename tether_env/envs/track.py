"""Ground points of the host and the subsatellite, for the envs' info.

The host flies the paper's circular orbit (radius ``r0_km``) with the given inclination, RAAN and
initial argument of latitude, propagated by the Markley-Jeletic J2 propagator
(:mod:`tether_env.orbit`). Its track depends only on time, so it is computed once for every
control step of an episode, vectorized, and reused by every episode. The subsatellite is the host
plus the tether vector ``l (cos phi cos Theta, cos phi sin Theta, sin phi)`` of the dynamics'
orbital frame (X radial, Y along-track, Z orbit normal), turned into Earth-fixed axes.

Approximation: the tether dynamics assume a Keplerian circular orbit while the track includes J2;
the difference in the host's position is of order J2 r0 (a few km), far below what a ground-track
display resolves.
"""

from __future__ import annotations

import math

import numpy as np

from tether_env import orbit


class HostTrack:
    """Precomputed host ground track and Earth-fixed orbital-frame axes at each control step."""

    def __init__(self, params, n_steps: int | None = None):
        p = params
        n = (p.max_steps if n_steps is None else n_steps) + 1
        self.t_s = np.arange(n, dtype=np.float64) * (p.control_interval_min * 60.0)
        prop = orbit.J2Propagator.from_elements(
            p.r0_km, 0.0, p.inclination_deg, p.raan_deg, 0.0, p.arg_lat0_deg, epoch=p.epoch
        )
        r, v = prop.propagate(self.t_s)
        self.lat_deg, self.lon_deg, self.alt_km = orbit.ground_track(r, self.t_s, p.epoch)
        jd0 = orbit.datetime_to_jd(p.epoch)
        gmst = orbit.gmst_rad(jd0 + self.t_s / 86400.0)
        X, Y, Z = orbit._lvlh_axes(r, v)
        self.r_ecef = orbit.eci_to_ecef(r, gmst)
        # (n, 3 axes, 3 components), Earth-fixed.
        self.axes_ecef = np.stack([orbit.eci_to_ecef(A, gmst) for A in (X, Y, Z)], axis=1)
        # Per step: the host's Earth-fixed position and orbital-frame axes as 12 floats
        # (r, X, Y, Z); Python lists make the single env's per-step lookups cheap.
        frame = np.concatenate([self.r_ecef, self.axes_ecef.reshape(n, 9)], axis=1)
        self._frame = [tuple(row) for row in frame.tolist()]
        self._frame_t = np.ascontiguousarray(frame.T)  # (12, n): a batch gathers contiguous rows
        self._host = list(zip(self.lat_deg.tolist(), self.lon_deg.tolist(), self.alt_km.tolist()))

    def sub_ecef(self, step, l_km, theta_rad, phi_rad) -> np.ndarray:
        """Earth-fixed subsatellite position(s), km; every argument may be an array of the same shape."""
        return np.stack(_sub_point(np, self._frame_t[:, step], l_km, theta_rad, phi_rad), axis=-1)

    def fill_info(self, info: dict, step: int, l_km: float, theta_rad: float, phi_rad: float) -> None:
        """Add host_* and sub_* ground points for one env at control step ``step`` (plain floats)."""
        info["host_lat_deg"], info["host_lon_deg"], info["host_alt_km"] = self._host[step]
        x, y, z = _sub_point(math, self._frame[step], l_km, theta_rad, phi_rad)
        _check_radius(x * x + y * y + z * z)
        info["sub_lat_deg"], info["sub_lon_deg"], info["sub_alt_km"] = orbit._geodetic_xyz(math, x, y, z)

    def batch(self, step: np.ndarray, l_km: np.ndarray, theta_rad: np.ndarray, phi_rad: np.ndarray) -> dict:
        """The same six keys for a batch of envs, as arrays."""
        x, y, z = _sub_point(np, np.take(self._frame_t, step, axis=1), l_km, theta_rad, phi_rad)
        _check_radius(np.min(x * x + y * y + z * z, initial=np.inf))
        lat, lon, alt = orbit._geodetic_xyz(np, x, y, z)
        return {
            "host_lat_deg": self.lat_deg[step],
            "host_lon_deg": self.lon_deg[step],
            "host_alt_km": self.alt_km[step],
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
