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
        # Python lists make the per-step lookups cheap.
        self._host = list(zip(self.lat_deg.tolist(), self.lon_deg.tolist(), self.alt_km.tolist()))

    def sub_ecef(self, step, l_km, theta_rad, phi_rad) -> np.ndarray:
        """Earth-fixed subsatellite position(s), km; every argument may be an array of the same shape."""
        cph = np.cos(phi_rad)
        rel = np.stack([l_km * cph * np.cos(theta_rad), l_km * cph * np.sin(theta_rad), l_km * np.sin(phi_rad)], axis=-1)
        ax = self.axes_ecef[step]
        return self.r_ecef[step] + np.einsum("...i,...ij->...j", rel, ax)

    def fill_info(self, info: dict, step: int, l_km: float, theta_rad: float, phi_rad: float) -> None:
        """Add host_* and sub_* ground points for one env at control step ``step``."""
        info["host_lat_deg"], info["host_lon_deg"], info["host_alt_km"] = self._host[step]
        lat, lon, alt = orbit.ecef_to_geodetic(self.sub_ecef(step, l_km, theta_rad, phi_rad))
        info["sub_lat_deg"], info["sub_lon_deg"], info["sub_alt_km"] = float(lat), float(lon), float(alt)

    def batch(self, step: np.ndarray, l_km: np.ndarray, theta_rad: np.ndarray, phi_rad: np.ndarray) -> dict:
        """The same six keys for a batch of envs, as arrays."""
        lat, lon, alt = orbit.ecef_to_geodetic(self.sub_ecef(step, l_km, theta_rad, phi_rad))
        return {
            "host_lat_deg": self.lat_deg[step],
            "host_lon_deg": self.lon_deg[step],
            "host_alt_km": self.alt_km[step],
            "sub_lat_deg": lat,
            "sub_lon_deg": lon,
            "sub_alt_km": alt,
        }
