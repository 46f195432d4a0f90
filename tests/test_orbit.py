"""Tests for tether_env.orbit (Markley-Jeletic J2 propagator and ground track).

The accuracy tests compare against a numerically integrated two-body + J2
reference (DOP853, rtol 1e-12).  Measured on the cases below (2026): J2
propagator day-1 max error 10.0-31.0 km, day-3 10.0-43.0 km, day-3/day-1
ratio <= 1.39; naive propagator day-1 73-1800 km, day-3 224-5170 km.
"""

from __future__ import annotations

import math
from datetime import datetime, timedelta, timezone

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tether_env import orbit
from tether_env.orbit import (
    MU_KM3_S2,
    R_EARTH_KM,
    VALIDATION_CASES,
    WGS84_F,
    J2Propagator,
    cartesian_to_elements,
    datetime_to_jd,
    ecef_to_geodetic,
    eci_to_ecef,
    eci_to_lvlh,
    elements_to_cartesian,
    geodetic_to_ecef,
    gmst_rad,
    ground_track,
    lvlh_to_eci,
    solve_kepler,
    two_body_j2_rhs,
)

DAY = 86400.0
# bounds, set with margin over the measured values quoted in the module docstring
DAY1_BOUND_KM = 40.0
DAY3_BOUND_KM = 55.0
GROWTH_BOUND = 1.6  # day-3 max / day-1 max

# (a_km, e, i_deg, raan_deg, argp_deg, nu_deg); argument of latitude u = argp + nu
CASES = VALIDATION_CASES
CASE_IDS = [f"i{c[2]:g}-e{c[1]:g}-u{c[4] + c[5]:g}" for c in CASES]


@pytest.fixture(scope="module")
def reference():
    """All cases integrated together as one ODE system over 3 days (~1 s)."""
    y0 = np.array([np.concatenate(elements_to_cartesian(c[0], c[1], *np.radians(c[2:])))
                   for c in CASES])
    t = np.arange(0.0, 3 * DAY + 1.0, 60.0)
    sol = solve_ivp(two_body_j2_rhs, (0.0, t[-1]), y0.ravel(), method="DOP853",
                    rtol=1e-12, atol=1e-9, t_eval=t)
    assert sol.success
    return t, y0, sol.y.reshape(len(CASES), 6, -1)


def _errors(reference, k, naive=False):
    t, y0, ref = reference
    prop = J2Propagator.from_state(y0[k, :3], y0[k, 3:], naive=naive)
    r, v = prop.propagate(t)
    assert np.isfinite(r).all() and np.isfinite(v).all()
    err = np.linalg.norm(r - ref[k, :3].T, axis=1)
    return err[t <= DAY].max(), err.max()


@pytest.mark.parametrize("k", range(len(CASES)), ids=CASE_IDS)
def test_accuracy_vs_numerical_j2(reference, k):
    d1, d3 = _errors(reference, k)
    assert d1 < DAY1_BOUND_KM, f"day-1 max error {d1:.2f} km"
    assert d3 < DAY3_BOUND_KM, f"day-3 max error {d3:.2f} km"
    assert d3 / d1 < GROWTH_BOUND, f"error grows: day-1 {d1:.2f} km, day-3 {d3:.2f} km"


def test_naive_propagator_fails_the_same_bounds(reference):
    d1, d3 = np.array([_errors(reference, k, naive=True) for k in range(len(CASES))]).T
    assert (d1 > DAY1_BOUND_KM).all(), d1
    assert (d3 > DAY3_BOUND_KM).all(), d3
    assert np.median(d1) > 300.0  # hundreds of km per day in-track
    assert np.median(d3 / d1) > 2.5  # and it keeps growing


def test_initial_state_reproduced():
    r0, v0 = elements_to_cartesian(7100.0, 0.03, 1.1, 2.2, 3.3, 4.4)
    r, v = J2Propagator.from_state(r0, v0).propagate(0.0)
    assert r.shape == (1, 3) and v.shape == (1, 3)
    np.testing.assert_allclose(r[0], r0, atol=1e-8)
    np.testing.assert_allclose(v[0], v0, atol=1e-11)


def test_scalar_and_array_paths_agree():
    p = J2Propagator.from_elements(6900.0, 0.02, 63.0, 10.0, 20.0, 30.0)
    t = np.array([-500.0, 0.0, 1234.5, 2.0e5])
    r, v = p.propagate(t)
    assert r.shape == (4, 3) and v.shape == (4, 3)
    for k, tk in enumerate(t):
        rs, vs = p.propagate(float(tk))
        np.testing.assert_allclose(rs[0], r[k], atol=1e-9)
        np.testing.assert_allclose(vs[0], v[k], atol=1e-12)
    # large arrays are processed in chunks; result must not depend on it
    tt = np.linspace(0.0, DAY, 100_001)
    rr, _ = p.propagate(tt)
    np.testing.assert_allclose(rr[[0, 50_000, 100_000]], p.propagate(tt[[0, 50_000, 100_000]])[0])


@pytest.mark.parametrize("i_deg", [0.0, 180.0, 90.0, 1e-9])
@pytest.mark.parametrize("e", [0.0, 1e-12, 0.3])
def test_degenerate_orbits_finite(i_deg, e):
    a = 7000.0 if e < 0.1 else 10000.0
    p = J2Propagator.from_elements(a, e, i_deg, 0.0, 0.0, 0.0)
    r, v = p.propagate(np.linspace(0.0, DAY, 97))
    assert np.isfinite(r).all() and np.isfinite(v).all()
    # radius stays within the orbit's range (plus the J2 short-period term)
    rn = np.linalg.norm(r, axis=1)
    assert rn.min() > a * (1 - e) - 25.0 and rn.max() < a * (1 + e) + 25.0
    el = cartesian_to_elements(r, v)
    assert all(np.isfinite(x).all() for x in el)


def test_circular_equatorial_state_exact():
    vc = math.sqrt(MU_KM3_S2 / 7000.0)
    el = cartesian_to_elements([7000.0, 0.0, 0.0], [0.0, vc, 0.0])
    assert el.i_rad == 0.0 and el.raan_rad == 0.0 and el.e < 1e-15
    assert abs((el.u_rad + math.pi) % (2 * math.pi) - math.pi) < 1e-15  # true longitude
    r, v = J2Propagator.from_state([7000.0, 0.0, 0.0], [0.0, vc, 0.0]).propagate([0.0, 3000.0])
    assert np.isfinite(r).all() and np.abs(r[:, 2]).max() == 0.0


def test_element_round_trip():
    rng = np.random.default_rng(1)
    n = 2000
    a = rng.uniform(6600.0, 42000.0, n)
    e = rng.uniform(0.0, 0.9, n)
    e[:20] = 0.0
    i = rng.uniform(0.0, math.pi, n)
    i[20:40] = 0.0
    i[40:50] = math.pi
    om, w, f = (rng.uniform(0.0, 2 * math.pi, n) for _ in range(3))
    r, v = elements_to_cartesian(a, e, i, om, w, f)
    assert r.shape == (n, 3)
    el = cartesian_to_elements(r, v)
    r2, v2 = elements_to_cartesian(*el)
    np.testing.assert_allclose(r2, r, atol=1e-7)
    np.testing.assert_allclose(v2, v, atol=1e-10)
    np.testing.assert_allclose(el.a_km, a, rtol=1e-10)
    np.testing.assert_allclose(el.e, e, atol=1e-10)
    np.testing.assert_allclose(el.i_rad, i, atol=1e-10)

    def wrap(x):
        return (x + math.pi) % (2 * math.pi) - math.pi

    good = (e > 1e-3) & (np.sin(i) > 1e-3)
    for got, want in ((el.raan_rad, om), (el.argp_rad, w), (el.nu_rad, f)):
        assert np.abs(wrap(got - want))[good].max() < 1e-8
    # argument of latitude is well defined whenever the node is
    assert np.abs(wrap(el.u_rad - (w + f)))[np.sin(i) > 1e-3].max() < 1e-9
    # single state -> scalar elements
    el1 = cartesian_to_elements(r[0], v[0])
    assert np.ndim(el1.a_km) == 0


@pytest.mark.parametrize("e", [0.0, 1e-6, 0.001, 0.1, 0.5, 0.9, 0.97, 0.99])
def test_kepler_solver(e):
    M = np.concatenate([np.linspace(-20.0, 20.0, 20001), [0.0, math.pi, -math.pi, 1e-12]])
    E = solve_kepler(M, e)
    assert np.abs(E - e * np.sin(E) - M).max() < 2e-14 * max(1.0, np.abs(M).max())
    assert np.abs(E - M).max() <= math.pi
    # against bisection on the reduced anomaly (monotone, bracketed by [-pi, pi])
    Mr = np.mod(M + math.pi, 2 * math.pi) - math.pi
    lo, hi = np.full_like(Mr, -math.pi), np.full_like(Mr, math.pi)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        up = mid - e * np.sin(mid) > Mr
        hi = np.where(up, mid, hi)
        lo = np.where(up, lo, mid)
    np.testing.assert_allclose(E - (M - Mr), 0.5 * (lo + hi), atol=1e-13)


def test_kepler_bad_e():
    with pytest.raises(ValueError, match="eccentricity"):
        solve_kepler(1.0, 1.0)
    with pytest.raises(ValueError, match="eccentricity"):
        solve_kepler(1.0, -0.1)


def test_gmst_matches_sgp4():
    from sgp4.propagation import gstime

    jd = np.concatenate([np.linspace(2433282.5, 2488069.5, 5001) + 0.3217,
                         [2451545.0, 2460310.5]])
    ours = gmst_rad(jd)
    ref = np.array([gstime(x) for x in jd])
    d = (ours - ref + math.pi) % (2 * math.pi) - math.pi
    assert np.abs(d).max() < 1e-12
    assert ((ours >= 0) & (ours < 2 * math.pi)).all()


def test_datetime_to_jd():
    from sgp4.api import jday

    jd, fr = jday(2024, 3, 20, 3, 6, 30.25)
    assert abs(datetime_to_jd(datetime(2024, 3, 20, 3, 6, 30, 250000)) - (jd + fr)) < 1e-9
    aware = datetime(2024, 3, 20, 5, 6, 30, 250000, tzinfo=timezone(timedelta(hours=2)))
    assert abs(datetime_to_jd(aware) - (jd + fr)) < 1e-9
    assert datetime_to_jd(datetime(2000, 1, 1, 12)) == 2451545.0
    with pytest.raises(ValueError, match="datetime"):
        datetime_to_jd(2451545.0)


@np.errstate(divide="ignore", invalid="ignore")
def _geodetic_iterative(r):
    """Independent inverse: fixed-point iteration on latitude (Bowring start)."""
    a = R_EARTH_KM
    e2 = WGS84_F * (2 - WGS84_F)
    x, y, z = np.moveaxis(np.asarray(r, float), -1, 0)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1 - e2))
    for _ in range(50):
        N = a / np.sqrt(1 - e2 * np.sin(lat) ** 2)
        # h from whichever coordinate is better conditioned
        h = np.where(np.abs(np.cos(lat)) > 0.5, p / np.cos(lat) - N,
                     z / np.sin(lat) - N * (1 - e2))
        lat = np.arctan2(z, p * (1 - e2 * N / (N + h)))
    N = a / np.sqrt(1 - e2 * np.sin(lat) ** 2)
    h = np.where(np.abs(np.cos(lat)) > 0.5, p / np.cos(lat) - N, z / np.sin(lat) - N * (1 - e2))
    return np.degrees(lat), np.degrees(np.arctan2(y, x)), h


def test_geodetic_known_points():
    b = R_EARTH_KM * (1 - WGS84_F)
    lat, lon, h = ecef_to_geodetic([[R_EARTH_KM, 0, 0], [0, 0, b + 1.0], [0, 0, -b - 500.0],
                                    [0, -R_EARTH_KM - 400.0, 0], [-7000.0, 0.0, 0.0]])
    np.testing.assert_allclose(lat, [0, 90, -90, 0, 0], atol=1e-12)
    np.testing.assert_allclose(lon, [0, 0, 0, -90, -180], atol=1e-12)
    np.testing.assert_allclose(h, [0, 1.0, 500.0, 400.0, 7000.0 - R_EARTH_KM], atol=1e-9)
    assert (lon >= -180).all() and (lon < 180).all()
    # a known point: forward with the standard formula, written out here
    la, lo, hh = math.radians(37.5), math.radians(-122.25), 0.123
    e2 = WGS84_F * (2 - WGS84_F)
    N = R_EARTH_KM / math.sqrt(1 - e2 * math.sin(la) ** 2)
    r = [(N + hh) * math.cos(la) * math.cos(lo), (N + hh) * math.cos(la) * math.sin(lo),
         (N * (1 - e2) + hh) * math.sin(la)]
    np.testing.assert_allclose(geodetic_to_ecef(37.5, -122.25, 0.123), r, atol=1e-9)
    lat, lon, h = ecef_to_geodetic(r)
    assert abs(lat - 37.5) < 1e-9 and abs(lon + 122.25) < 1e-9 and abs(h - hh) < 1e-6


def test_geodetic_round_trip_and_independent():
    rng = np.random.default_rng(7)
    n = 20000
    lat = np.degrees(np.arcsin(rng.uniform(-1, 1, n)))
    lat[:4] = [90.0, -90.0, 0.0, 89.9999999]
    lon = rng.uniform(-180, 180, n)
    h = rng.uniform(-10.0, 36000.0, n)
    r = geodetic_to_ecef(lat, lon, h)
    la, lo, hh = ecef_to_geodetic(r)
    np.testing.assert_allclose(la, lat, atol=1e-9)
    dlon = (lo - lon + 180) % 360 - 180
    assert np.abs(dlon[np.abs(lat) < 89.999]).max() < 1e-9
    np.testing.assert_allclose(hh, h, atol=1e-6)  # 1 mm
    li, loi, hi = _geodetic_iterative(r)
    np.testing.assert_allclose(la, li, atol=1e-9)
    np.testing.assert_allclose(hh, hi, atol=1e-6)


def test_eci_to_ecef():
    r = np.array([[7000.0, 0.0, 10.0], [0.0, 7000.0, -5.0]])
    np.testing.assert_allclose(eci_to_ecef(r, 0.0), r)
    np.testing.assert_allclose(eci_to_ecef(r, math.pi / 2),
                               [[0.0, -7000.0, 10.0], [7000.0, 0.0, -5.0]], atol=1e-9)
    out = eci_to_ecef(r, np.array([0.0, math.pi / 2]))
    np.testing.assert_allclose(out, [[7000.0, 0.0, 10.0], [7000.0, 0.0, -5.0]], atol=1e-9)


def test_ground_track():
    epoch = datetime(2024, 6, 1, 0, 0, 0)
    p = J2Propagator.from_elements(6778.0, 0.001, 51.6, 40.0, 60.0, 0.0, epoch=epoch)
    t = np.arange(0.0, 6000.0, 10.0)
    lat, lon, alt = p.ground_track(t)
    assert lat.shape == lon.shape == alt.shape == t.shape
    assert np.abs(lat).max() <= 51.6 + 0.3 and np.abs(lat).max() > 51.0
    assert (lon >= -180).all() and (lon < 180).all()
    assert 300.0 < alt.min() and alt.max() < 430.0
    # plain function on the same positions, and on a batch of host+sub positions
    r, _ = p.propagate(t)
    np.testing.assert_allclose(ground_track(r, t, epoch)[0], lat)
    batch = np.stack([r, r + 1.0], axis=1)  # (N, 2, 3)
    la2, lo2, al2 = ground_track(batch, t[:, None], epoch)
    assert la2.shape == (t.size, 2)
    np.testing.assert_allclose(la2[:, 0], lat)
    # one time for two positions
    la3, _, _ = ground_track(batch[5], t[5], epoch)
    np.testing.assert_allclose(la3, la2[5])
    # the node regresses westwards by Earth rotation: successive equator crossings
    # (ascending) are ~ 360 * T / sidereal day apart in longitude
    lat1, lon1, _ = p.ground_track(float(t[3]))
    assert lat1.shape == (1,) and abs(lat1[0] - lat[3]) < 1e-9
    # scalar and aware epochs
    aware = epoch.replace(tzinfo=timezone.utc)
    np.testing.assert_allclose(ground_track(r, t, aware)[1], lon)


def test_ground_track_subsatellite_point_vs_sgp4_frame():
    """GMST rotation matches sgp4's convention: at the TEME x-axis, lon = -GMST."""
    from sgp4.propagation import gstime

    epoch = datetime(2025, 2, 3, 4, 5, 6)
    jd = datetime_to_jd(epoch)
    lat, lon, _ = ground_track([7000.0, 0.0, 0.0], 0.0, epoch)
    want = (-math.degrees(gstime(jd)) + 180.0) % 360.0 - 180.0
    assert abs(lat) < 1e-12 and abs(lon - want) < 1e-9


def test_ground_track_needs_epoch():
    p = J2Propagator.from_elements(6778.0, 0.001, 51.6, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="epoch"):
        p.ground_track([0.0, 10.0])
    with pytest.raises(ValueError, match="epoch"):
        ground_track(np.array([[7000.0, 0, 0]]), 0.0, None)


def test_lvlh_to_eci():
    vc = math.sqrt(MU_KM3_S2 / 7000.0)
    r, v = np.array([7000.0, 0, 0]), np.array([0, vc, 0.1])
    out = lvlh_to_eci(r, v, np.eye(3))
    X = np.array([1.0, 0, 0])
    Z = np.cross(r, v) / np.linalg.norm(np.cross(r, v))
    np.testing.assert_allclose(out, [X, np.cross(Z, X), Z], atol=1e-15)
    assert out[1] @ v > 0  # Y roughly along velocity
    # vectorized, orthonormal, inverse
    rng = np.random.default_rng(3)
    rr, vv = elements_to_cartesian(6900.0, 0.01, 1.0, 2.0, 3.0, rng.uniform(0, 6, 50))
    d = rng.normal(size=(50, 3))
    de = lvlh_to_eci(rr, vv, d)
    np.testing.assert_allclose(np.linalg.norm(de, axis=1), np.linalg.norm(d, axis=1))
    np.testing.assert_allclose(eci_to_lvlh(rr, vv, de), d, atol=1e-12)
    # radial offset moves the subsatellite outward
    sub = rr + lvlh_to_eci(rr, vv, [0.1, 0.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(sub, axis=1) - np.linalg.norm(rr, axis=1), 0.1)
    with pytest.raises(ValueError):
        lvlh_to_eci(r, r, [1.0, 0, 0])
    with pytest.raises(ValueError, match="shape"):
        lvlh_to_eci(r, v, [1.0, 0])


@pytest.mark.parametrize("kwargs, match", [
    (dict(e=1.0), "eccentricity"),
    (dict(e=-0.01), "eccentricity"),
    (dict(a_km=6000.0), "perigee"),
    (dict(a_km=7000.0, e=0.1), "perigee"),
    (dict(a_km=-7000.0), "positive|perigee"),
    (dict(i_deg=181.0), "inclination"),
    (dict(raan_deg=float("nan")), "finite"),
    (dict(a_km=float("inf")), "finite"),
    (dict(e=[0.1, 0.2]), "scalar"),
])
def test_bad_elements_raise(kwargs, match):
    args = dict(a_km=7000.0, e=0.001, i_deg=51.6, raan_deg=0.0, argp_deg=0.0,
                true_anomaly_deg=0.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        J2Propagator.from_elements(**args)


def test_bad_states_raise():
    vc = math.sqrt(MU_KM3_S2 / 7000.0)
    with pytest.raises(ValueError, match="finite"):
        J2Propagator.from_state([7000.0, np.nan, 0.0], [0.0, vc, 0.0])
    with pytest.raises(ValueError, match="shape"):
        J2Propagator.from_state([7000.0, 0.0], [0.0, vc, 0.0])
    with pytest.raises(ValueError, match="shape"):
        J2Propagator.from_state([[7000.0, 0.0, 0.0]] * 2, [[0.0, vc, 0.0]] * 2)
    with pytest.raises(ValueError, match="e >= 1|elliptical"):
        J2Propagator.from_state([7000.0, 0.0, 0.0], [0.0, 1.5 * vc, 0.0])
    with pytest.raises(ValueError, match="perigee"):
        J2Propagator.from_state([7000.0, 0.0, 0.0], [0.0, 0.8 * vc, 0.0])
    with pytest.raises(ValueError, match="parallel"):
        J2Propagator.from_state([7000.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="epoch"):
        J2Propagator.from_state([7000.0, 0.0, 0.0], [0.0, vc, 0.0], epoch="2024-01-01")
    p = J2Propagator.from_state([7000.0, 0.0, 0.0], [0.0, vc, 0.0])
    with pytest.raises(ValueError, match="finite"):
        p.propagate([0.0, np.nan])
    with pytest.raises(ValueError, match="finite"):
        p.propagate(float("inf"))
    with pytest.raises(ValueError, match="1-D"):
        p.propagate(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="eccentricity"):
        elements_to_cartesian(7000.0, 1.2, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="100 km"):
        ecef_to_geodetic([1.0, 2.0, 3.0])


def test_overridable_constants():
    # with j2=0 both methods are exact two-body propagation
    r0, v0 = elements_to_cartesian(7000.0, 0.05, 0.8, 0.1, 0.2, 0.3)
    for naive in (False, True):
        p = J2Propagator.from_state(r0, v0, j2=0.0, naive=naive)
        assert p.argp_dot_rad_s == 0.0 and p.raan_dot_rad_s == 0.0
        period = 2 * math.pi * math.sqrt(7000.0 ** 3 / MU_KM3_S2)
        r, _ = p.propagate(np.array([0.0, 3 * period]))
        np.testing.assert_allclose(r[1], r0, atol=1e-7)
    p = J2Propagator.from_elements(7000.0, 0.01, 30.0, 0.0, 0.0, 0.0, mu=1.0e5, r_earth_km=6000.0)
    assert p.mu == 1.0e5 and p.r_earth_km == 6000.0
    assert p.n_bar_rad_s == pytest.approx(math.sqrt(1.0e5 / 7000.0 ** 3), rel=1e-2)
    assert orbit.J2 == pytest.approx(1.08262668e-3)


def test_ground_track_plot(tmp_path):
    from tether_env.groundtrack_plot import plot_ground_tracks, split_at_antimeridian

    lat, lon = split_at_antimeridian([0.0, 1.0, 2.0, 3.0], [170.0, 178.0, -178.0, -170.0])
    np.testing.assert_allclose(lon, [170, 178, 180, np.nan, -180, -178, -170])
    np.testing.assert_allclose(lat, [0, 1, 1.5, np.nan, 1.5, 2, 3])
    lat, lon = split_at_antimeridian([0.0, 1.0], [-179.0, 179.0])  # westward wrap
    np.testing.assert_allclose(lon, [-179, -180, np.nan, 180, 179])
    p = J2Propagator.from_elements(6778.0, 0.001, 51.6, 40.0, 60.0, 0.0,
                                   epoch=datetime(2024, 6, 1))
    la, lo, _ = p.ground_track(np.arange(0.0, 11000.0, 30.0))
    out = plot_ground_tracks({"host": (la, lo), "sub": (la - 0.5, lo)}, tmp_path / "gt.png",
                             title="test")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError):
        plot_ground_tracks({}, tmp_path / "x.png")


def test_ground_track_plot_shows_coincident_lines(tmp_path):
    """Two identical tracks: both colours must reach the picture (the first version drew the
    subsatellite exactly over the host, so the host's line was invisible)."""
    import matplotlib.image as mpimg

    from tether_env.groundtrack_plot import _interleaved_dashes, plot_ground_tracks

    lon = np.linspace(-170.0, 170.0, 400)
    lat = np.full_like(lon, 45.0)
    for offset_from in (None, "host"):
        out = plot_ground_tracks({"host": (lat, lon), "sub": (lat, lon)}, tmp_path / "same.png",
                                 offset_from=offset_from)
        img = (mpimg.imread(out)[..., :3] * 255.0).astype(float)
        top = img[: int(0.45 * img.shape[0] * (0.62 if offset_from else 1.0))]  # above the legend
        host_pale = 255.0 - 0.4 * (255.0 - np.array([31.0, 119.0, 180.0]))  # C0 at alpha 0.4 on white
        sub = np.array([255.0, 127.0, 14.0])  # C1

        def count(rgb):
            return int((np.abs(top - rgb).max(axis=-1) < 12.0).sum())

        assert count(host_pale) > 200 and count(sub) > 200
    # Interleaved dashes: n coincident lines are 'on' on disjoint shares covering each period.
    for n in (2, 3, 4):
        ons = []
        for k in range(n):
            off, (on, gap) = _interleaved_dashes(k, n)
            period = on + gap
            assert period == pytest.approx(n * on)
            start = (-off) % period  # the path length where line k turns on
            ons.append(round(start / on))
        assert sorted(ons) == list(range(n))
    with pytest.raises(ValueError, match="same length"):
        plot_ground_tracks({"host": (lat, lon[:-1])}, tmp_path / "bad.png")
