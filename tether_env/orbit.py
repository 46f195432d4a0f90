"""Fast analytic J2 orbit propagator and ground-track helpers.

The propagator follows F. L. Markley and J. F. Jeletic, "Fast Orbit Propagator
for Graphical Display", J. Guidance, Control, and Dynamics 13(2), 1990: an
extended-time zeroth-order theory that keeps the J2 secular rates and the
mean-to-osculating transformation of the semimajor axis to first order, so the
position error is of order J2 (kilometres in LEO) but does not grow like
J2 * (t - t0).

Accuracy: against a numerically integrated two-body + J2 model (LEO,
a = 6678-6978 km, e <= 0.01, i = 0-97.8 deg) the maximum position error is
10-31 km over one day and <= 43 km over three days (the naive propagator:
hundreds to thousands of km).  Only J2 is modelled: drag, higher harmonics
and luni-solar terms are ignored (drag alone can move a 400 km orbit by
kilometres per day in-track).

Frame
-----
Positions and velocities are in an Earth-centred inertial frame; the
propagator itself does not care which one.  The ground-track functions assume
it is the frame whose x-axis is the direction implied by the IAU-1982 GMST
(the "mean equinox of date" of TEME / true-of-date, as used by SGP4).  The
approximations this implies, and their size on the ground:

* UT1 is taken equal to UTC: |UT1 - UTC| < 0.9 s, i.e. < 0.42 km in longitude
  at the equator.
* The equation of the equinoxes is ignored (GMST, not GAST): < 1.2 s of time,
  i.e. < 0.55 km in longitude at the equator.
* Polar motion is ignored: < 0.5 arcsec, i.e. < 15 m.
* If the state is given in J2000/GCRF rather than of date, precession is not
  applied: about 50 arcsec per year since 2000, i.e. ~1.5 km per year on the
  ground (~40 km in 2026).  Rotate such states to the frame of date first.

Formulas were checked against the standard first-order J2 secular rates and
Brouwer's short-period term in a; the OCR of the paper garbles Eq. (9)
(it means [2 - (5/2) sin^2 i]) and Eq. (11), whose last term is
(3/2)(a/r)^3 sin^2 i cos 2(f + omega), not cos^2(f + omega).

Units: km, s, rad unless a name says ``_deg``.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone
from typing import NamedTuple

import numpy as np

__all__ = [
    "MU_KM3_S2",
    "R_EARTH_KM",
    "A_MAX_KM",
    "R_GEODETIC_MAX_KM",
    "J2",
    "WGS84_F",
    "OMEGA_EARTH_RAD_S",
    "Elements",
    "cartesian_to_elements",
    "elements_to_cartesian",
    "solve_kepler",
    "J2Propagator",
    "gmst_rad",
    "datetime_to_jd",
    "eci_to_ecef",
    "ecef_to_geodetic",
    "geodetic_to_ecef",
    "ground_track",
    "lvlh_to_eci",
    "eci_to_lvlh",
]

MU_KM3_S2 = 398600.4418
R_EARTH_KM = 6378.137
J2 = 1.08262668e-3
WGS84_F = 1.0 / 298.257223563
OMEGA_EARTH_RAD_S = 7.292115e-5  # WGS-84 nominal rotation rate
#: Largest semimajor axis accepted, km: the Earth's Hill sphere (~1.5e6 km); beyond it an orbit
#: about the Earth alone means nothing (and a**3 overflows long before 1e300).
A_MAX_KM = 1.5e6
#: Farthest point ecef_to_geodetic accepts, km (Vermeille's p, q would overflow near 1e150).
R_GEODETIC_MAX_KM = 1e9

_TWO_PI = 2.0 * math.pi
_CHUNK = 32768
_JD_UNIX_EPOCH = 2440587.5
_UNIX_EPOCH = datetime(1970, 1, 1, tzinfo=timezone.utc)


# ---------------------------------------------------------------------------
# input checking
# ---------------------------------------------------------------------------

def _finite(name: str, x: np.ndarray) -> None:
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be finite; got non-finite values in {name}")


def _real_array(name: str, x) -> np.ndarray:
    """x as a float array; ValueError unless it holds real numbers (no str, bytes, bool, complex, None)."""
    a = x if isinstance(x, np.ndarray) else np.asarray(x)
    if a.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be real numbers (int or float); got {x!r:.80} of dtype {a.dtype}")
    return a.astype(float, copy=False)


def _real_scalar(name: str, x) -> float:
    """x as a finite float; ValueError for anything but a finite real number."""
    if isinstance(x, np.ndarray) and x.ndim == 0:
        x = x[()]
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a finite real number (int or float); got {x!r}")
    v = float(x)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite; got {x!r}")
    return v


def _vec3(name: str, x, single: bool = False) -> np.ndarray:
    a = _real_array(name, x)
    if a.ndim == 0 or a.shape[-1] != 3 or (single and a.ndim != 1):
        want = "shape (3,)" if single else "shape (3,) or (..., 3)"
        raise ValueError(f"{name} must have {want}; got shape {a.shape}")
    _finite(name, a)
    return a


def _check_orbit(a_km, e, r_earth_km: float) -> None:
    a_km = np.asarray(a_km)
    e = np.asarray(e)
    if np.any(e < 0.0) or np.any(e >= 1.0):
        raise ValueError(
            f"eccentricity must satisfy 0 <= e < 1 (elliptical orbit); got e = {np.ravel(e)[:4]}"
        )
    if np.any(a_km <= 0.0) or np.any(a_km > A_MAX_KM):
        raise ValueError(f"semimajor axis must be positive and at most {A_MAX_KM:g} km (the Earth's Hill "
                         f"sphere); got a_km = {np.ravel(a_km)[:4]}")
    rp = a_km * (1.0 - e)
    if np.any(rp < r_earth_km):
        raise ValueError(
            f"perigee radius a(1-e) = {np.ravel(rp)[:4]} km is below the Earth's radius "
            f"{r_earth_km} km; need a(1-e) >= R"
        )


# ---------------------------------------------------------------------------
# elements <-> Cartesian
# ---------------------------------------------------------------------------

class Elements(NamedTuple):
    """Osculating Keplerian elements (arrays or floats; angles in rad).

    For circular orbits argp_rad = 0 and nu_rad is the argument of latitude;
    for equatorial orbits raan_rad = 0 and argp_rad is measured from the x-axis
    (so argp + nu is the true longitude).
    """

    a_km: np.ndarray
    e: np.ndarray
    i_rad: np.ndarray
    raan_rad: np.ndarray
    argp_rad: np.ndarray
    nu_rad: np.ndarray

    @property
    def u_rad(self) -> np.ndarray:
        """Argument of latitude omega + f, wrapped to [0, 2 pi)."""
        return np.mod(self.argp_rad + self.nu_rad, _TWO_PI)


def cartesian_to_elements(r_km, v_km_s, mu: float = MU_KM3_S2) -> Elements:
    """Osculating elements from inertial position [km] and velocity [km/s].

    Vectorized over (..., 3).  Robust near circular and near equatorial
    orbits: u = omega + f is computed directly from the position, so it stays
    well defined when omega is not.  Raises ValueError for non-finite input,
    zero angular momentum or non-elliptical (e >= 1) states.
    """
    r = _vec3("r_km", r_km)
    v = _vec3("v_km_s", v_km_s)
    r, v = np.broadcast_arrays(r, v)
    rmag = np.linalg.norm(r, axis=-1)
    if np.any(rmag == 0.0):
        raise ValueError("r_km must be non-zero")
    h = np.cross(r, v)
    hmag = np.linalg.norm(h, axis=-1)
    if np.any(hmag <= 1e-12 * rmag * np.linalg.norm(v, axis=-1)):
        raise ValueError("r_km and v_km_s are parallel (zero angular momentum); not an orbit")
    v2 = np.einsum("...i,...i->...", v, v)
    energy = 0.5 * v2 - mu / rmag
    if np.any(energy >= 0.0):
        raise ValueError("state is not elliptical (specific energy >= 0, e >= 1); need e < 1")
    a = -mu / (2.0 * energy)
    hxy = np.hypot(h[..., 0], h[..., 1])
    i = np.arctan2(hxy, h[..., 2])
    # node unit vector n and in-plane normal m = h_hat x n; node := x-axis if equatorial
    eq = hxy <= 1e-15 * hmag
    hxy_safe = np.where(eq, 1.0, hxy)
    cO = np.where(eq, 1.0, -h[..., 1] / hxy_safe)
    sO = np.where(eq, 0.0, h[..., 0] / hxy_safe)
    raan = np.mod(np.arctan2(sO, cO), _TWO_PI)
    hh = h / hmag[..., None]
    n_vec = np.stack([cO, sO, np.zeros_like(cO)], axis=-1)
    m_vec = np.cross(hh, n_vec)
    u = np.arctan2(np.einsum("...i,...i->...", r, m_vec), np.einsum("...i,...i->...", r, n_vec))
    e_vec = np.cross(v, h) / mu - r / rmag[..., None]
    ex = np.einsum("...i,...i->...", e_vec, n_vec)
    ey = np.einsum("...i,...i->...", e_vec, m_vec)
    e = np.hypot(ex, ey)
    argp = np.where(e > 0.0, np.arctan2(ey, ex), 0.0)
    argp = np.mod(argp, _TWO_PI)
    nu = np.mod(u - argp, _TWO_PI)
    return Elements(a, e, i, raan, argp, nu)


def elements_to_cartesian(a_km, e, i_rad, raan_rad, argp_rad, nu_rad,
                          mu: float = MU_KM3_S2) -> tuple[np.ndarray, np.ndarray]:
    """Inertial position [km] and velocity [km/s] from Keplerian elements.

    Inputs broadcast together; outputs have shape broadcast_shape + (3,).
    Requires 0 <= e < 1 and a > 0 (ValueError otherwise).
    """
    names = ("a_km", "e", "i_rad", "raan_rad", "argp_rad", "nu_rad")
    a, e, i, om, w, f = np.broadcast_arrays(*(_real_array(n, x) for n, x in
                                              zip(names, (a_km, e, i_rad, raan_rad, argp_rad, nu_rad))))
    for name, x in zip(names, (a, e, i, om, w, f), strict=True):
        _finite(name, x)
    _check_orbit(a, e, 0.0)
    p = a * (1.0 - e * e)
    cf, sf = np.cos(f), np.sin(f)
    cw, sw = np.cos(w), np.sin(w)
    cu, su = cw * cf - sw * sf, sw * cf + cw * sf
    r = p / (1.0 + e * cf)
    return _perifocal_out(r, np.sqrt(mu / p), cu, su, e * cw, e * sw,
                          np.cos(om), np.sin(om), np.cos(i), np.sin(i))


def _perifocal_out(r, vp, cu, su, ecw, esw, cO, sO, ci, si):
    """Position/velocity from r, sqrt(mu/p), u, e*cos(w), e*sin(w) and angles."""
    pos = np.empty(np.shape(r) + (3,))
    vel = np.empty_like(pos)
    pos[..., 0] = r * (cO * cu - sO * su * ci)
    pos[..., 1] = r * (sO * cu + cO * su * ci)
    pos[..., 2] = r * (su * si)
    A = su + esw
    B = cu + ecw
    vel[..., 0] = -vp * (cO * A + sO * B * ci)
    vel[..., 1] = -vp * (sO * A - cO * B * ci)
    vel[..., 2] = vp * (B * si)
    return pos, vel


# ---------------------------------------------------------------------------
# Kepler's equation
# ---------------------------------------------------------------------------

def _kepler(M, e, tol: float = 1e-14, max_iter: int = 60):
    """Solve E - e sin E = M; returns (E, sin E, cos E).  M any real, 0 <= e < 1."""
    M = np.asarray(M, dtype=float)
    e = np.asarray(e, dtype=float)
    Mr = np.mod(M + math.pi, _TWO_PI) - math.pi  # [-pi, pi)
    emax = float(np.max(e)) if e.size else 0.0
    if emax < 0.3:
        E = Mr + e * np.sin(Mr) / (1.0 - e * np.cos(Mr))  # 2nd-order starter
    else:
        E = Mr + 0.85 * e * np.sign(Mr)  # Danby's starter, safe for all e < 1
    for _ in range(max_iter):
        s, c = np.sin(E), np.cos(E)
        d = (E - e * s - Mr) / (1.0 - e * c)
        E = E - d
        if np.max(np.abs(d), initial=0.0) < tol:
            # refresh sin/cos to first order in the (tiny) last step
            s, c = s - c * d, c + s * d
            return E + (M - Mr), s, c
    raise RuntimeError("Kepler solver did not converge")  # pragma: no cover


def _kepler_sc(M, e):
    """(sin E, cos E) for array M and scalar e."""
    return _kepler(M, e)[1:]


def _kepler_scalar(M: float, e: float) -> tuple[float, float]:
    """(sin E, cos E) for float M and e, pure Python (same iteration as _kepler)."""
    Mr = math.fmod(M, _TWO_PI)
    if Mr >= math.pi:
        Mr -= _TWO_PI
    elif Mr < -math.pi:
        Mr += _TWO_PI
    if e < 0.3:
        E = Mr + e * math.sin(Mr) / (1.0 - e * math.cos(Mr))
    else:
        E = Mr + math.copysign(0.85 * e, Mr)
    for _ in range(60):
        s, c = math.sin(E), math.cos(E)
        d = (E - e * s - Mr) / (1.0 - e * c)
        E -= d
        if abs(d) < 1e-14:
            return s - c * d, c + s * d
    raise RuntimeError("Kepler solver did not converge")  # pragma: no cover


def solve_kepler(M_rad, e) -> np.ndarray:
    """Eccentric anomaly E [rad] with E - e sin E = M, vectorized.

    Newton's method with a series starter (small e) or Danby's starter
    (large e); converged to |dE| < 1e-14.  Valid for any real M and 0 <= e < 1.
    The result differs from M by less than pi (same revolution as M).
    """
    M = _real_array("M_rad", M_rad)
    e = _real_array("e", e)
    _finite("M_rad", M)
    _finite("e", e)
    if np.any(e < 0.0) or np.any(e >= 1.0):
        raise ValueError(f"eccentricity must satisfy 0 <= e < 1; got e = {np.ravel(e)[:4]}")
    return _kepler(M, e)[0]


# ---------------------------------------------------------------------------
# the propagator
# ---------------------------------------------------------------------------

class J2Propagator:
    """Markley-Jeletic fast analytic J2 propagator (zeroth-order extended-time theory).

    Build with :meth:`from_state` or :meth:`from_elements`; then
    :meth:`propagate` gives the inertial state at seconds since epoch.  With
    ``naive=True`` the osculating elements are used as mean ones (osculating a
    for the mean motion, secular J2 rates, constant a): this drifts hundreds of
    km per day in-track and exists for validation only.
    """

    def __init__(self, a_km: float, e: float, i_rad: float, raan_rad: float,
                 argp_rad: float, nu_rad: float, epoch: datetime | None = None, *,
                 mu: float = MU_KM3_S2, r_earth_km: float = R_EARTH_KM, j2: float = J2,
                 naive: bool = False):
        vals = dict(a_km=a_km, e=e, i_rad=i_rad, raan_rad=raan_rad, argp_rad=argp_rad,
                    nu_rad=nu_rad, mu=mu, r_earth_km=r_earth_km, j2=j2)
        for name, x in vals.items():
            if np.ndim(x) != 0:
                raise ValueError(f"{name} must be a scalar; got shape {np.shape(x)}")
            vals[name] = _real_scalar(name, x)
        a_km, e, i_rad, raan_rad, argp_rad, nu_rad = (vals[k] for k in list(vals)[:6])
        mu, r_earth_km, j2 = vals["mu"], vals["r_earth_km"], vals["j2"]
        if j2 < 0.0:
            raise ValueError(f"j2 must be >= 0 (the Earth is oblate; 0 gives two-body motion); got {j2}")
        if not 0.0 <= i_rad <= math.pi:
            raise ValueError(f"inclination must be in [0, 180] deg; got {math.degrees(i_rad)} deg")
        if mu <= 0.0 or r_earth_km <= 0.0:
            raise ValueError(f"mu and r_earth_km must be positive; got {mu}, {r_earth_km}")
        _check_orbit(a_km, e, r_earth_km)
        if epoch is not None and not isinstance(epoch, datetime):
            raise ValueError(f"epoch must be a datetime or None; got {type(epoch).__name__}")
        a0, e, i = float(a_km), float(e), float(i_rad)
        self.epoch = epoch
        self.mu, self.r_earth_km, self.j2 = float(mu), float(r_earth_km), float(j2)
        self.naive = bool(naive)
        self.osculating0 = Elements(a0, e, i, float(raan_rad), float(argp_rad), float(nu_rad))
        self._jd0 = datetime_to_jd(epoch) if epoch is not None else None

        eta = math.sqrt(1.0 - e * e)
        si, ci = math.sin(i), math.cos(i)
        s2 = si * si
        # mean anomaly at epoch from the true anomaly
        f0 = float(nu_rad)
        E0 = math.atan2(eta * math.sin(f0), e + math.cos(f0))
        M0 = E0 - e * math.sin(E0)
        k = self.j2 * self.r_earth_km ** 2
        if naive:
            a_bar = a_hat = a0
            n_bar = math.sqrt(mu / a0 ** 3)
        else:
            # invert Eq. (11) at t0 for a_bar (fixed point; the bracket depends on e, f, u only)
            aor = (1.0 + e * math.cos(f0)) / (eta * eta)  # a/r
            u0 = float(argp_rad) + f0
            bracket = ((1.0 - 1.5 * s2) * (aor ** 3 - eta ** -3)
                       + 1.5 * aor ** 3 * s2 * math.cos(2.0 * u0))
            a_bar = a0
            for _ in range(4):
                a_bar = a0 - k / a_bar * bracket
            p_bar = a_bar * eta * eta
            a_hat = a_bar * (1.0 - k / p_bar ** 2 * eta * (1.0 - 1.5 * s2))  # Eq. (6)
            n_bar = math.sqrt(mu / a_hat ** 3)  # Eq. (7)
        p_hat = a_hat * eta * eta  # Eq. (8)
        g = 1.5 * k / p_hat ** 2 * n_bar
        self.a_bar_km, self.a_hat_km, self.n_bar_rad_s = a_bar, a_hat, n_bar
        self.argp_dot_rad_s = g * (2.0 - 2.5 * s2)  # Eq. (9)
        self.raan_dot_rad_s = -g * ci  # Eq. (10)
        self._M0, self._w0, self._O0 = M0, float(argp_rad), float(raan_rad)
        self._e, self._eta, self._si, self._ci = e, eta, si, ci
        # short-period a, Eq. (11): a = a_bar + c1 [(a/r)^3 - eta^-3] + c2 (a/r)^3 cos 2u
        self._c1 = 0.0 if naive else k / a_bar * (1.0 - 1.5 * s2)
        self._c2 = 0.0 if naive else k / a_bar * 1.5 * s2
        self._c0 = a_bar - self._c1 * eta ** -3

    # -- constructors -------------------------------------------------------
    @classmethod
    def from_state(cls, r_km, v_km_s, epoch: datetime | None = None, *,
                   mu: float = MU_KM3_S2, r_earth_km: float = R_EARTH_KM, j2: float = J2,
                   naive: bool = False) -> "J2Propagator":
        """From an inertial position [km] and velocity [km/s], each shape (3,)."""
        r = _vec3("r_km", r_km, single=True)
        v = _vec3("v_km_s", v_km_s, single=True)
        el = cartesian_to_elements(r, v, mu=mu)
        return cls(float(el.a_km), float(el.e), float(el.i_rad), float(el.raan_rad),
                   float(el.argp_rad), float(el.nu_rad), epoch, mu=mu,
                   r_earth_km=r_earth_km, j2=j2, naive=naive)

    @classmethod
    def from_elements(cls, a_km: float, e: float, i_deg: float, raan_deg: float,
                      argp_deg: float, true_anomaly_deg: float, epoch: datetime | None = None,
                      *, mu: float = MU_KM3_S2, r_earth_km: float = R_EARTH_KM, j2: float = J2,
                      naive: bool = False) -> "J2Propagator":
        """From osculating elements at epoch (a in km, angles in degrees)."""
        for name, x in (("i_deg", i_deg), ("raan_deg", raan_deg), ("argp_deg", argp_deg),
                        ("true_anomaly_deg", true_anomaly_deg)):
            if np.ndim(x) != 0:
                raise ValueError(f"{name} must be a finite scalar; got {x!r}")
            _real_scalar(name, x)
        return cls(a_km, e, math.radians(i_deg), math.radians(raan_deg), math.radians(argp_deg),
                   math.radians(true_anomaly_deg), epoch, mu=mu, r_earth_km=r_earth_km,
                   j2=j2, naive=naive)

    # -- propagation --------------------------------------------------------
    def propagate(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """Inertial (r_km, v_km_s), each shape (N, 3), at t_s seconds since epoch.

        t_s is a scalar (N = 1) or a 1-D array of N times (any order, may be
        negative).  A scalar takes a pure-Python path (a few microseconds).
        """
        if isinstance(t_s, (float, int)) and not isinstance(t_s, bool):
            t = float(t_s)
            if not math.isfinite(t):
                raise ValueError(f"t_s must be finite; got {t_s}")
            x, y, z, vx, vy, vz = self._core(t, math.sin, math.cos, math.sqrt, _kepler_scalar)
            return np.array([[x, y, z]]), np.array([[vx, vy, vz]])
        t = _real_array("t_s", t_s)
        if t.ndim > 1:
            raise ValueError(f"t_s must be a scalar or 1-D array; got shape {t.shape}")
        t = t.reshape(-1)
        if not np.isfinite(t).all():
            raise ValueError("t_s must be finite; got non-finite times")
        r = np.empty((t.size, 3))
        v = np.empty((t.size, 3))
        for k in range(0, t.size, _CHUNK):  # chunks keep temporaries in cache
            c = self._core(t[k:k + _CHUNK], np.sin, np.cos, np.sqrt, _kepler_sc)
            for j in range(3):
                r[k:k + _CHUNK, j] = c[j]
                v[k:k + _CHUNK, j] = c[j + 3]
        return r, v

    def _core(self, t, sin, cos, sqrt, kepler):
        """Components (x, y, z, vx, vy, vz) at times t (float or array)."""
        e, eta = self._e, self._eta
        M = self._M0 + self.n_bar_rad_s * t  # Eq. (3)
        w = self._w0 + self.argp_dot_rad_s * t  # Eq. (9)
        om = self._O0 + self.raan_dot_rad_s * t  # Eq. (10)
        sE, cE = kepler(M, e)
        dn = 1.0 - e * cE  # r/a
        cf = (cE - e) / dn
        sf = (eta * sE) / dn
        cw, sw = cos(w), sin(w)
        cu = cw * cf - sw * sf
        su = sw * cf + cw * sf
        a = self._c0 + (self._c1 + self._c2 * (cu * cu - su * su)) / (dn * dn * dn)  # Eq. (11)
        r = a * dn
        vp = sqrt(self.mu / a) / eta
        cO, sO = cos(om), sin(om)
        ci, si = self._ci, self._si
        A = su + e * sw
        B = cu + e * cw
        return (r * (cO * cu - sO * su * ci), r * (sO * cu + cO * su * ci), r * (su * si),
                -vp * (cO * A + sO * B * ci), -vp * (sO * A - cO * B * ci), vp * (B * si))

    def ground_track(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lat_deg geodetic WGS-84, lon_deg in [-180, 180), alt_km), each shape (N,).

        Requires the propagator to have an epoch (a datetime).
        """
        if self._jd0 is None:
            raise ValueError("ground_track needs an epoch; construct the propagator with "
                             "epoch=datetime(...)")
        r, _ = self.propagate(t_s)
        return _ground_track_jd(r, _real_array("t_s", t_s).reshape(-1), self._jd0)

    def __repr__(self) -> str:
        o = self.osculating0
        return (f"J2Propagator(a_km={o.a_km:.3f}, e={o.e:.6f}, i_deg={math.degrees(o.i_rad):.4f}, "
                f"naive={self.naive}, epoch={self.epoch!r})")


# ---------------------------------------------------------------------------
# time, Earth rotation, geodetic coordinates
# ---------------------------------------------------------------------------

def gmst_rad(jd_ut1) -> np.ndarray:
    """Greenwich mean sidereal time [rad, in [0, 2 pi)] from a UT1 Julian date.

    IAU-1982 expression (Vallado, Eq. 3-47), the one SGP4's ``gstime`` uses.
    Vectorized; a scalar input gives a 0-d array (use float()).
    """
    jd = _real_array("jd_ut1", jd_ut1)
    _finite("jd_ut1", jd)
    return _gmst(jd)


def _gmst(jd: np.ndarray) -> np.ndarray:
    tut1 = (jd - 2451545.0) / 36525.0
    sec = (-6.2e-6 * tut1 * tut1 * tut1 + 0.093104 * tut1 * tut1
           + (876600.0 * 3600 + 8640184.812866) * tut1 + 67310.54841)
    g = np.fmod(sec * (math.pi / 180.0) / 240.0, _TWO_PI)
    return np.where(g < 0.0, g + _TWO_PI, g)


def datetime_to_jd(dt: datetime) -> float:
    """Julian date (UTC) of a datetime; naive datetimes are taken as UTC."""
    if not isinstance(dt, datetime):
        raise ValueError(f"dt must be a datetime; got {type(dt).__name__}")
    if dt.tzinfo is None or dt.tzinfo.utcoffset(dt) is None:
        dt = dt.replace(tzinfo=timezone.utc)
    d = dt - _UNIX_EPOCH
    return _JD_UNIX_EPOCH + d.days + (d.seconds + d.microseconds * 1e-6) / 86400.0


def eci_to_ecef(r_km, gmst_rad) -> np.ndarray:
    """Rotate inertial vectors (..., 3) about z by the Earth rotation angle [rad]."""
    r = _vec3("r_km", r_km)
    th = _real_array("gmst_rad", gmst_rad)
    _finite("gmst_rad", th)
    return _eci_to_ecef(r, th)


def _eci_to_ecef(r: np.ndarray, th: np.ndarray) -> np.ndarray:
    c, s = np.cos(th), np.sin(th)
    out = np.empty(np.broadcast_shapes(r.shape, th.shape + (3,)))
    x, y = r[..., 0], r[..., 1]
    out[..., 0] = c * x + s * y
    out[..., 1] = c * y - s * x
    out[..., 2] = r[..., 2]
    return out


def ecef_to_geodetic(r_ecef_km, a_km: float = R_EARTH_KM,
                     f: float = WGS84_F) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat_deg, lon_deg in [-180, 180), alt_km) on the WGS-84 ellipsoid.

    Vermeille's closed form (J. Geodesy 76, 2002), exact to rounding (well
    below 1 mm).  Valid outside the ellipsoid's evolute (radius ~43 km); points
    closer than ~100 km to the Earth's centre, or farther than
    ``R_GEODETIC_MAX_KM`` (1e9 km), raise ValueError.
    """
    return _geodetic(_vec3("r_ecef_km", r_ecef_km), a_km, f)


def _geodetic(r: np.ndarray, a_km: float = R_EARTH_KM, f: float = WGS84_F):
    X, Y, Z = r[..., 0], r[..., 1], r[..., 2]
    with np.errstate(over="ignore"):  # a huge point gives inf, refused below
        r2 = X * X + Y * Y + Z * Z
    if (r2 < (0.015 * a_km) ** 2).any():
        raise ValueError("ecef_to_geodetic needs points more than ~100 km from the Earth's centre")
    if (r2 > R_GEODETIC_MAX_KM ** 2).any():
        raise ValueError(f"ecef_to_geodetic needs points at most {R_GEODETIC_MAX_KM:g} km from the Earth's "
                         f"centre; got a point with a component of {float(np.abs(r).max()):.3g} km")
    return _geodetic_xyz(np, X, Y, Z, a_km, f)


def _geodetic_xyz(xp, X, Y, Z, a_km: float = R_EARTH_KM, f: float = WGS84_F):
    """Vermeille's formula of :func:`ecef_to_geodetic` on components, without input checks.

    ``xp`` is :mod:`math` (X, Y, Z floats: a fast scalar path) or :mod:`numpy` (arrays).
    The caller guarantees finite points more than ~100 km from the Earth's centre.
    """
    cbrt = getattr(xp, "cbrt", None) or (lambda x: x ** (1.0 / 3.0))  # math.cbrt is 3.11+; x > 0 here
    atan2 = getattr(xp, "atan2", None) or xp.arctan2  # np.atan2 is numpy 2+
    e2 = f * (2.0 - f)
    rho2 = X * X + Y * Y
    p = rho2 / a_km ** 2
    q = (1.0 - e2) * Z * Z / a_km ** 2
    rr = (p + q - e2 * e2) / 6.0
    s = e2 * e2 * p * q / (4.0 * rr ** 3)
    t = cbrt(1.0 + s + xp.sqrt(s * (2.0 + s)))
    u = rr * (1.0 + t + 1.0 / t)
    v = xp.sqrt(u * u + e2 * e2 * q)
    w = e2 * (u + v - q) / (2.0 * v)
    k = xp.sqrt(u + v + w * w) - w
    rho = xp.sqrt(rho2)
    D = k * rho / (k + e2)
    dz = xp.hypot(D, Z)
    lat = 2.0 * atan2(Z, D + dz)
    alt = (k + e2 - 1.0) / k * dz
    lon = xp.degrees(atan2(Y, X))
    lon = lon - 360.0 * (lon >= 180.0)  # atan2 gives (-180, 180]
    return xp.degrees(lat), lon, alt


def geodetic_to_ecef(lat_deg, lon_deg, alt_km, a_km: float = R_EARTH_KM,
                     f: float = WGS84_F) -> np.ndarray:
    """Earth-fixed position (..., 3) [km] of geodetic WGS-84 coordinates."""
    lat = np.radians(_real_array("lat_deg", lat_deg))
    lon = np.radians(_real_array("lon_deg", lon_deg))
    h = _real_array("alt_km", alt_km)
    e2 = f * (2.0 - f)
    sl, cl = np.sin(lat), np.cos(lat)
    N = a_km / np.sqrt(1.0 - e2 * sl * sl)
    return np.stack(np.broadcast_arrays((N + h) * cl * np.cos(lon), (N + h) * cl * np.sin(lon),
                                        (N * (1.0 - e2) + h) * sl), axis=-1)


def _ground_track_jd(r_eci_km, t_s, jd0: float):
    th = _gmst(jd0 + np.asarray(t_s, dtype=float) / 86400.0)
    return _geodetic(_eci_to_ecef(r_eci_km, th))


def ground_track(r_eci_km, t_s, epoch: datetime) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat_deg, lon_deg, alt_km) of inertial positions (..., 3) at t_s seconds after epoch.

    t_s broadcasts against r_eci_km.shape[:-1] (e.g. one time for a batch of
    host and subsatellite positions).  UT1 = UTC is assumed (see module doc).
    """
    if not isinstance(epoch, datetime):
        raise ValueError(f"epoch must be a datetime; got {type(epoch).__name__}")
    r = _vec3("r_eci_km", r_eci_km)
    t = _real_array("t_s", t_s)
    _finite("t_s", t)
    return _ground_track_jd(r, t, datetime_to_jd(epoch))


# ---------------------------------------------------------------------------
# host orbital (LVLH-type) frame
# ---------------------------------------------------------------------------

def _lvlh_axes(r_host_km, v_host_km_s):
    r = _vec3("r_host_km", r_host_km)
    v = _vec3("v_host_km_s", v_host_km_s)
    rn = np.linalg.norm(r, axis=-1, keepdims=True)
    h = np.cross(r, v)
    hn = np.linalg.norm(h, axis=-1, keepdims=True)
    if np.any(rn == 0.0) or np.any(hn <= 1e-12 * rn * np.linalg.norm(v, axis=-1, keepdims=True)):
        raise ValueError("host r and v must be non-zero and not parallel")
    X = r / rn
    Z = h / hn
    return X, np.cross(Z, X), Z


def lvlh_to_eci(r_host_km, v_host_km_s, rel_xyz_km) -> np.ndarray:
    """Inertial components of vectors given in the host's orbital frame.

    X along r_host (radially outward), Z along r x v (orbit normal),
    Y = Z x X (along-track, roughly along v).  Shapes broadcast over (..., 3).
    The subsatellite sits at r_host + lvlh_to_eci(r_host, v_host, rel).
    """
    X, Y, Z = _lvlh_axes(r_host_km, v_host_km_s)
    d = _vec3("rel_xyz_km", rel_xyz_km)
    return d[..., 0:1] * X + d[..., 1:2] * Y + d[..., 2:3] * Z


def eci_to_lvlh(r_host_km, v_host_km_s, vec_eci_km) -> np.ndarray:
    """Inverse of :func:`lvlh_to_eci`: components of inertial vectors in the host frame."""
    X, Y, Z = _lvlh_axes(r_host_km, v_host_km_s)
    d = _vec3("vec_eci_km", vec_eci_km)
    return np.stack([np.einsum("...i,...i->...", d, A) for A in (X, Y, Z)], axis=-1)


# ---------------------------------------------------------------------------
# validation reference (used by tests/test_orbit.py and benchmarks/bench_orbit.py)
# ---------------------------------------------------------------------------

#: (a_km, e, i_deg, raan_deg, argp_deg, true_anomaly_deg) of the validation orbits: i = 28.5, 51.6,
#: 97.8 deg; e = 0.001, 0.01; argument of latitude u = argp + nu = 0, 45, 90, 135 deg; then a
#: circular equatorial, a polar and a circular polar orbit.
VALIDATION_CASES = [
    (a, e, inc, 40.0, 60.0, u - 60.0)
    for inc, a in ((28.5, 6678.0), (51.6, 6778.0), (97.8, 6978.0))
    for e in (0.001, 0.01)
    for u in (0.0, 45.0, 90.0, 135.0)
] + [
    (6778.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    (6778.0, 0.001, 90.0, 10.0, 0.0, 30.0),
    (6878.0, 0.0, 90.0, 200.0, 0.0, 300.0),
]


def two_body_j2_rhs(t_s, y, mu: float = MU_KM3_S2, r_earth_km: float = R_EARTH_KM, j2: float = J2):
    """Two-body + J2 acceleration for scipy's solve_ivp; y stacks K states (x, y, z, vx, vy, vz).

    The numerical reference the propagator is validated against (integrate with DOP853,
    rtol 1e-12).
    """
    s = y.reshape(-1, 6)
    r = s[:, :3]
    r2 = np.einsum("ij,ij->i", r, r)
    rn = np.sqrt(r2)
    z2 = r[:, 2] ** 2 / r2
    kep = -mu / (rn * r2)
    fj = -1.5 * j2 * mu * r_earth_km ** 2 / (r2 * r2 * rn)
    out = np.empty_like(s)
    out[:, :3] = s[:, 3:]
    out[:, 3] = r[:, 0] * (kep + fj * (1.0 - 5.0 * z2))
    out[:, 4] = r[:, 1] * (kep + fj * (1.0 - 5.0 * z2))
    out[:, 5] = r[:, 2] * (kep + fj * (3.0 - 5.0 * z2))
    return out.ravel()
