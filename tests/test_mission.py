"""Tests of the mission function and tension law (Eqs. 3-7), units, scenarios and the reproduction.

The central check is Eq. (7): along a trajectory of Eqs. (1a)-(1c) under the law of Eqs. (5)-(6),
dM/dtau = -2 k Lambda Lambda'^2 M. It holds only if the equations of motion, M and the tension law
are all right, so it is tested along both paper cases, pointwise with an analytic gradient of M
and integrated over the whole run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tether_env import reproduce
from tether_env.dynamics import rhs
from tether_env.mission import (
    SCENARIOS,
    Gains,
    Scenario,
    get_scenario,
    mission_function,
    mission_function_batch,
    orbit_rate_rad_s,
    physical_to_state,
    state_to_physical,
    tension_hat_to_N,
    tension_law,
    tension_law_batch,
    tension_N_to_hat,
)

RNG_SEED = 777


def random_states(n, rng):
    return np.array([
        rng.uniform(0.02, 2.0, n), rng.uniform(-1.5, 1.5, n), rng.uniform(-1.2, 1.2, n),
        rng.uniform(-1.5, 1.5, n), rng.uniform(-1.2, 1.2, n), rng.uniform(-1.5, 1.5, n),
    ])


def grad_M(s, lam_m, g: Gains):
    """Analytic gradient of M = 1/2 [a1 Lambda'^2 + a2 (Lambda - Lambda_m)^2 + b1 W]."""
    lam, dlam, th, dth, ph, dphi = s
    sp, cp, st, ct = math.sin(ph), math.cos(ph), math.sin(th), math.cos(th)
    return np.array([
        g.a2 * (lam - lam_m),
        g.a1 * dlam,
        0.5 * g.b1 * 6.0 * st * ct * cp * cp,
        0.5 * g.b1 * 2.0 * dth * cp * cp,
        0.5 * g.b1 * (-2.0 * sp * cp * (dth * dth + 3.0 * st * st) + 8.0 * sp * cp),
        0.5 * g.b1 * 2.0 * dphi,
    ])


# ---------------------------------------------------------------------------
# Mission function and tension law.
# ---------------------------------------------------------------------------
def test_mission_function_value_and_gradient():
    rng = np.random.default_rng(RNG_SEED)
    g = Gains(a1=0.6, a2=50.0, b1=1.0, k=40.0)
    lam_m = 1.01
    S = random_states(100, rng)
    for s in S.T:
        lam, dlam, th, dth, ph, dphi = s
        W = dth**2 * math.cos(ph) ** 2 + dphi**2 + 3 * math.sin(th) ** 2 * math.cos(ph) ** 2 + 4 * math.sin(ph) ** 2
        M = 0.5 * (g.a1 * dlam**2 + g.a2 * (lam - lam_m) ** 2 + g.b1 * W)
        assert mission_function(s, lam_m, g) == pytest.approx(M, rel=1e-14)
        h = 1e-6
        fd = np.array([(mission_function(s + h * e, lam_m, g) - mission_function(s - h * e, lam_m, g)) / (2 * h)
                       for e in np.eye(6)])
        np.testing.assert_allclose(grad_M(s, lam_m, g), fd, rtol=1e-8, atol=1e-7)
    np.testing.assert_allclose(mission_function_batch(S, lam_m, g), [mission_function(s, lam_m, g) for s in S.T],
                               rtol=1e-14)


@pytest.mark.parametrize("name", ["deploy", "retrieve"])
def test_eq7_pointwise_random_states(name):
    """grad M . rhs(state, law(state)) = -2 k Lambda Lambda'^2 M at random states, to rounding."""
    sc = get_scenario(name)
    rng = np.random.default_rng(RNG_SEED + 1)
    S = random_states(500, rng)
    worst = 0.0
    for s in S.T:
        dM = grad_M(s, sc.lam_m, sc.gains) @ np.array(rhs(s, tension_law(s, sc.lam_m, sc.gains)))
        expected = -2.0 * sc.gains.k * s[0] * s[1] ** 2 * mission_function(s, sc.lam_m, sc.gains)
        worst = max(worst, abs(dM - expected) / abs(expected))
    assert worst < 1e-9, worst


@pytest.fixture(scope="module")
def paper_runs():
    """The two paper cases, law applied continuously, DOP853 rtol 1e-10 (reproduce.integrate)."""
    return {name: reproduce.integrate(get_scenario(name)) for name in ("deploy", "retrieve")}


@pytest.mark.parametrize("name", ["deploy", "retrieve"])
def test_eq7_along_integrated_paper_trajectories(paper_runs, name):
    """dM/dtau from the chain rule (analytic grad M . rhs) vs -2 k Lambda Lambda'^2 M along the run.

    The chain-rule sum cancels heavily (at the deployment start its terms are ~1e6 and the result
    ~1e4; where Lambda' ~ 0 the result vanishes), so the error is judged against the size of the
    terms S = sum |dM/dy_i y_i'|. Measured: |lhs - formula| <= 9e-16 S everywhere (asserted 1e-12 S),
    and where |formula| > 1e-3 S (~85% of the points) the relative error is <= 1.6e-13 (asserted 1e-6).
    (A central-difference gradient of mission_function instead of the analytic one only reaches
    ~4e-6 relative on the deployment and 1e-2 on the retrieval's near-zero-Lambda' stretches; the
    analytic gradient is checked against such differences in test_mission_function_value_and_gradient.)
    """
    sol = paper_runs[name]
    sc = sol.scenario
    t = np.unique(np.concatenate([np.linspace(0, 1, 1001), np.linspace(0, sc.t_end_min, 3001)]))
    Y = sol.states(t)
    M = mission_function_batch(Y, sc.lam_m, sc.gains)
    T = tension_law_batch(Y, sc.lam_m, sc.gains)
    terms = np.array([grad_M(Y[:, i], sc.lam_m, sc.gains) * np.array(rhs(Y[:, i], T[i])) for i in range(t.size)])
    lhs = terms.sum(axis=1)
    scale = np.abs(terms).sum(axis=1)
    formula = -2.0 * sc.gains.k * Y[0] * Y[1] ** 2 * M
    err = np.abs(lhs - formula)
    assert np.all(err <= 1e-12 * scale + 1e-300), (err / (scale + 1e-300)).max()
    big = np.abs(formula) > 1e-3 * scale
    assert big.sum() > 0.75 * t.size
    rel = err[big] / np.abs(formula[big])
    assert rel.max() < 1e-6, rel.max()
    # M only decreases.
    assert np.all(np.diff(M) <= 1e-12 * M[:-1])


@pytest.mark.parametrize("name", ["deploy", "retrieve"])
def test_eq7_integrated_form(name):
    """M(tau) = M(0) exp(-2 k int Lambda Lambda'^2 dtau), with the integral carried as an extra state."""
    sc = get_scenario(name)
    k = sc.gains.k

    def f(_t, u):
        y = u[:6]
        return (*rhs(y, tension_law(y, sc.lam_m, sc.gains)), y[0] * y[1] ** 2)

    tau_end = sc.t_end_min * sc.omega_rad_s * 60.0
    u0 = np.r_[sc.initial_state(), 0.0]
    sol = solve_ivp(f, (0, tau_end), u0, method="DOP853", rtol=1e-10, atol=1e-12, dense_output=True)
    U = sol.sol(np.linspace(0, tau_end, 2001))
    M = mission_function_batch(U[:6], sc.lam_m, sc.gains)
    M_pred = mission_function(sc.initial_state(), sc.lam_m, sc.gains) * np.exp(-2 * k * U[6])
    assert np.abs(M / M_pred - 1).max() < 1e-6
    assert M[-1] < 0.2 * M[0]  # something actually happened


def test_equilibrium_tension_at_mission_state():
    """At rest at Lambda = Lambda_m, Theta = phi = 0 the law asks for exactly 3 Lambda_m."""
    for sc in SCENARIOS.values():
        rest = (sc.lam_m, 0.0, 0.0, 0.0, 0.0, 0.0)
        assert tension_law(rest, sc.lam_m, sc.gains) == pytest.approx(3.0 * sc.lam_m, rel=1e-14)
        assert mission_function(rest, sc.lam_m, sc.gains) == 0.0
        assert np.abs(rhs(rest, tension_law(rest, sc.lam_m, sc.gains))).max() < 1e-14


def test_tension_law_batch_matches_scalar():
    rng = np.random.default_rng(RNG_SEED + 2)
    S = random_states(300, rng)
    g = Gains(0.6, 10.0, 3.0, 20.0)
    np.testing.assert_allclose(tension_law_batch(S, 0.3, g), [tension_law(s, 0.3, g) for s in S.T], rtol=1e-12,
                               atol=1e-12)
    lam_m = rng.uniform(0.1, 2.0, S.shape[1])  # per-tether mission lengths
    np.testing.assert_allclose(tension_law_batch(S, lam_m, g), [tension_law(s, lm, g) for s, lm in zip(S.T, lam_m)],
                               rtol=1e-12, atol=1e-12)


def test_deployment_law_starts_with_huge_negative_tension():
    sc = get_scenario("deploy")
    t0 = tension_law(sc.initial_state(), sc.lam_m, sc.gains)
    assert t0 == pytest.approx(-1.64e6, rel=0.01)


# ---------------------------------------------------------------------------
# Coriolis lag in the paper's deployment.
# ---------------------------------------------------------------------------
def test_continuous_deployment_lags_for_20_minutes(paper_runs):
    sol = paper_runs["deploy"]
    Y = sol.states(np.linspace(0.01, 20.0, 2000))
    assert np.all(Y[2] < 0.0)
    assert np.all(Y[1] > 0.0)  # paying out all along
    assert np.degrees(Y[2]).min() < -40.0


# ---------------------------------------------------------------------------
# Units and scenarios.
# ---------------------------------------------------------------------------
def test_orbit_rate_paper_value():
    w_deg_min = math.degrees(orbit_rate_rad_s(6600.0)) * 60.0
    assert abs(w_deg_min - 4.048) < 1e-3
    assert get_scenario("deploy").omega_rad_s == orbit_rate_rad_s(6600.0)


def test_physical_state_round_trip():
    rng = np.random.default_rng(RNG_SEED + 3)
    w = orbit_rate_rad_s()
    for _ in range(50):
        phys = (rng.uniform(0.1, 200), rng.uniform(-20, 20), rng.uniform(-80, 80), rng.uniform(-300, 300),
                rng.uniform(-80, 80), rng.uniform(-300, 300))
        L = rng.uniform(1, 150)
        s = physical_to_state(*phys, L, w)
        np.testing.assert_allclose(state_to_physical(s, L, w), phys, rtol=1e-13, atol=1e-12)
        back = physical_to_state(*state_to_physical(s, L, w), L, w)
        np.testing.assert_allclose(back, s, rtol=1e-13, atol=1e-15)
    # Batched form.
    S = random_states(20, rng)
    P = state_to_physical(S, 99.0, w)
    np.testing.assert_allclose(np.array([physical_to_state(*p, 99.0, w) for p in np.array(P).T]).T, S, rtol=1e-13,
                               atol=1e-15)


def test_physical_to_state_known_values():
    sc = get_scenario("deploy")
    w_min = sc.omega_rad_s * 60.0
    s = sc.initial_state()
    assert s[0] == pytest.approx(1.0 / 99.0)
    assert s[1] == pytest.approx(15.6 / (99.0 * w_min))
    assert s[5] == pytest.approx(math.radians(286.0) / w_min)
    assert s[5] == pytest.approx(286.0 / 4.048, rel=1e-4)  # phi'_0 ~ 70.65 Omega
    assert sc.length_scale_km == 99.0 and sc.lam_m == pytest.approx(100.0 / 99.0)
    r = get_scenario("retrieve")
    assert r.initial_state()[5] == pytest.approx(math.radians(5.73e-3) / (r.omega_rad_s * 60.0))
    assert r.initial_state()[2] == 0.0 and r.initial_state()[3] == 0.0


def test_tension_units_round_trip():
    w = orbit_rate_rad_s()
    for t_hat in (-3.0, 0.0, 1.0, 3.03, 1e6):
        t_N = tension_hat_to_N(t_hat, 100.0, 99.0, w)
        assert tension_N_to_hat(t_N, 100.0, 99.0, w) == pytest.approx(t_hat, rel=1e-14, abs=1e-300)
    # T = T_hat m Omega^2 |l0 - lm| with the length in metres: ~13.7 N per unit T_hat for 100 kg, 99 km.
    assert tension_hat_to_N(1.0, 100.0, 99.0, w) == pytest.approx(100.0 * w**2 * 99e3, rel=1e-14)
    assert tension_hat_to_N(1.0, 100.0, 99.0, w) == pytest.approx(13.73, rel=1e-3)
    np.testing.assert_allclose(tension_N_to_hat(tension_hat_to_N(np.arange(5.0), 7.0, 3.0, w), 7.0, 3.0, w),
                               np.arange(5.0), rtol=1e-14)


def _gains():
    return Gains(0.6, 50.0, 1.0, 40.0)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Scenario("x", l0_km=5.0, lm_km=5.0, gains=_gains()), "must differ"),
        (lambda: Scenario("x", l0_km=0.0, lm_km=5.0, gains=_gains()), "l0_km must be a positive"),
        (lambda: Scenario("x", l0_km=-1.0, lm_km=5.0, gains=_gains()), "l0_km must be a positive"),
        (lambda: Scenario("x", l0_km=1.0, lm_km=0.0, gains=_gains()), "lm_km must be a positive"),
        (lambda: Scenario("x", l0_km=1.0, lm_km=math.nan, gains=_gains()), "lm_km must be a positive"),
        (lambda: Scenario("x", l0_km=1.0, lm_km=5.0, gains=_gains(), phi0_deg=90.0), "phi0_deg"),
        (lambda: Scenario("x", l0_km=1.0, lm_km=5.0, gains=_gains(), ldot0_km_per_min=math.inf), "finite"),
        (lambda: Scenario("x", l0_km=1.0, lm_km=5.0, gains=_gains(), r0_km=0.0), "r0_km"),
        (lambda: get_scenario("deployment"), "unknown scenario 'deployment'"),
        (lambda: get_scenario(None), "unknown scenario"),
        (lambda: Gains(0.0, 1.0, 1.0, 1.0), "gain a1 must be a positive"),
        (lambda: Gains(0.6, -1.0, 1.0, 1.0), "gain a2 must be a positive"),
        (lambda: Gains(0.6, 1.0, 0.0, 1.0), "gain b1 must be a positive"),
        (lambda: Gains(0.6, 1.0, 1.0, math.nan), "gain k must be a positive"),
        (lambda: tension_hat_to_N(1.0, 0.0, 99.0, 1e-3), "mass_kg must be a positive"),
        (lambda: tension_hat_to_N(1.0, -5.0, 99.0, 1e-3), "mass_kg must be a positive"),
        (lambda: tension_N_to_hat(1.0, 100.0, 0.0, 1e-3), "length_scale_km must be a positive"),
        (lambda: physical_to_state(1, 0, 0, 0, 0, 0, -1.0, 1e-3), "length_scale_km must be a positive"),
        (lambda: physical_to_state(1, 0, 0, 0, 0, 0, 1.0, 0.0), "omega_rad_s must be a positive"),
        (lambda: orbit_rate_rad_s(-6600.0), "orbit radius"),
    ],
)
def test_bad_input_raises_value_error(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_scenarios_are_the_paper_cases():
    d, r = get_scenario("deploy"), get_scenario("retrieve")
    assert (d.l0_km, d.lm_km, d.ldot0_km_per_min, d.phidot0_deg_per_min) == (1.0, 100.0, 15.6, 286.0)
    assert d.gains == Gains(0.6, 50.0, 1.0, 40.0)
    assert (r.l0_km, r.lm_km, r.phidot0_deg_per_min) == (100.0, 1.0, 5.73e-3)
    assert r.gains == Gains(0.6, 10.0, 3.0, 20.0)


# ---------------------------------------------------------------------------
# The reproduction module.
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def repro_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    assert reproduce.main(["--out", str(out), "--no-plots", "--quiet"]) == 0
    return out


@pytest.mark.parametrize("name, t_end, rows", [("deploy", 150.0, 301), ("retrieve", 250.0, 501)])
def test_reproduce_csv_layout(repro_dir, name, t_end, rows):
    path = repro_dir / f"{name}.csv"
    header = path.read_text().splitlines()[0]
    assert header == ",".join(reproduce.CSV_COLUMNS)
    assert header == ("t_min,l_km,ldot_km_per_min,theta_deg,thetadot_deg_per_min,phi_deg,phidot_deg_per_min,"
                      "mission_function,tension_hat")
    d = reproduce.read_csv(str(path))
    assert d["t_min"].size == rows
    assert d["t_min"][0] == 0.0 and d["t_min"][-1] == t_end
    np.testing.assert_allclose(np.diff(d["t_min"]), 0.5, atol=1e-12)
    assert all(np.all(np.isfinite(v)) for v in d.values())
    assert np.all(d["mission_function"] > 0)


def test_reproduce_report_written(repro_dir):
    text = (repro_dir / "report.md").read_text()
    for needle in ("| Quantity | Paper |", "accomplished", "170 min", "0.365", "-2 k Lambda Lambda'^2 M", "Clipping"):
        assert needle in text, needle
    assert "nan" not in text.lower().replace("nanoseconds", "")


def test_reproduce_csv_values_are_the_paper_runs(repro_dir):
    """Regression against the figures the lead measured independently (continuous law, DOP853)."""
    d = reproduce.read_csv(str(repro_dir / "deploy.csv"))
    at = lambda t: int(round(t / 0.5))  # noqa: E731
    assert d["l_km"][at(50)] == pytest.approx(53.0, abs=0.1)
    assert d["l_km"][at(100)] == pytest.approx(101.6, abs=0.05)
    assert d["l_km"][at(150)] == pytest.approx(100.11, abs=0.01)
    assert d["theta_deg"][at(150)] == pytest.approx(-4.4, abs=0.05)
    assert d["phi_deg"][at(150)] == pytest.approx(1.8, abs=0.05)
    assert d["tension_hat"][0] == pytest.approx(-1.64e6, rel=0.01)  # not clipped
    r = reproduce.read_csv(str(repro_dir / "retrieve.csv"))
    assert r["l_km"][at(170)] == pytest.approx(3.5, abs=0.02)
    assert r["theta_deg"][at(170)] == pytest.approx(24.0, abs=0.05)
    assert r["phi_deg"][at(170)] == pytest.approx(-1.23, abs=0.01)
    assert np.ptp(r["mission_function"][at(170):]) < 1e-3  # M stalls at ~0.752
    assert r["mission_function"][-1] == pytest.approx(0.752, abs=1e-3)


def _cartesian_closed_loop(sc: Scenario, t_min):
    """Independent integration: Hill equations in Cartesian form, the law evaluated on the converted
    spherical state, DOP853 rtol 1e-12. Returns spherical states at ``t_min``."""
    from tests.test_dynamics import cart_to_sph, hill_rhs, sph_to_cart

    def f(_t, c):
        return hill_rhs(c, tension_law(cart_to_sph(c), sc.lam_m, sc.gains))

    w = sc.omega_rad_s * 60.0
    tau = np.asarray(t_min) * w
    sol = solve_ivp(f, (0, tau[-1]), sph_to_cart(np.array(sc.initial_state())), method="DOP853", rtol=1e-12,
                    atol=1e-14, dense_output=True)
    C = sol.sol(tau)
    return np.array([cart_to_sph(c) for c in C.T]).T


@pytest.mark.parametrize("name", ["deploy", "retrieve"])
def test_reproduce_agrees_with_independent_integrations(repro_dir, name):
    """Every CSV row vs (a) the same equations at rtol 1e-12 and (b) the Cartesian Hill form at rtol 1e-12.

    Requirement: within 0.5 km in l and 0.5 deg in Theta and phi. Measured max differences of the
    CSV values (10 significant digits, so rounding dominates): deploy 4.9e-8 km, 5.0e-9 deg (Theta),
    4.7e-9 deg (phi); retrieve 5.0e-9 km, 5.0e-9 deg; the unrounded rtol-1e-10 arrays differ from both
    references by <= 1.3e-9 km and 6e-11 deg. Asserted at 1e-5 km / 1e-5 deg (and the 0.5 requirement).
    """
    sc = get_scenario(name)
    d = reproduce.read_csv(str(repro_dir / f"{name}.csv"))
    t = d["t_min"]
    ref_a = reproduce.simulate_continuous(sc, t, rtol=1e-12, atol=1e-14)
    Yb = _cartesian_closed_loop(sc, t)
    l_b, _, th_b, _, ph_b, _ = state_to_physical(Yb, sc.length_scale_km, sc.omega_rad_s)
    for l_ref, th_ref, ph_ref in ((ref_a.l_km, ref_a.theta_deg, ref_a.phi_deg), (l_b, th_b, ph_b)):
        dl = np.abs(d["l_km"] - l_ref).max()
        dth = np.abs(d["theta_deg"] - th_ref).max()
        dph = np.abs(d["phi_deg"] - ph_ref).max()
        print(f"{name}: max |dl| = {dl:.2e} km, |dTheta| = {dth:.2e} deg, |dphi| = {dph:.2e} deg")
        assert dl < 0.5 and dth < 0.5 and dph < 0.5
        assert dl < 1e-5 and dth < 1e-5 and dph < 1e-5


def test_simulate_continuous_and_metrics_fast_path():
    sc = get_scenario("deploy").with_(t_end_min=20.0)
    tr = reproduce.simulate_continuous(sc, reproduce.time_grid(20.0))
    assert tr.state.shape == (6, 41) and tr.t_min[-1] == 20.0
    assert set(tr.columns()) == set(reproduce.CSV_COLUMNS)
    trc = reproduce.simulate_continuous(sc, reproduce.time_grid(20.0), clip=True)
    assert np.all(trc.tension_hat >= 0) and trc.tension_law_hat[0] < 0
    sol = reproduce.integrate(sc)
    # The continuous law asks for T < 0 only during the first ~0.08 s.
    iv = reproduce.negative_tension_intervals(sol, 0.0, 1.0)
    assert len(iv) == 1 and iv[0][0] == 0.0 and 0.5 / 60 > iv[0][1] > 0.01 / 60
    # l first reaches 20 km between the 5- and 10-min values.
    t20 = reproduce.crossing_time(sol, lambda y: y[0] * sc.length_scale_km, 20.0, +1)
    assert 5.0 < t20 < 10.0
    assert sol.states([t20])[0, 0] * sc.length_scale_km == pytest.approx(20.0, abs=1e-6)
    with pytest.raises(ValueError):
        reproduce.simulate_continuous(sc, [])
    with pytest.raises(ValueError):
        reproduce.time_grid(10.2, 0.5)


def test_plot_case_writes_png(tmp_path):
    sc = get_scenario("retrieve").with_(t_end_min=10.0)
    tr = reproduce.simulate_continuous(sc, np.linspace(0, 10, 21))
    path = tmp_path / "r.png"
    reproduce.plot_case(str(path), tr, tr)
    assert path.stat().st_size > 10_000 and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_reproduce_help_and_bad_args(capsys):
    with pytest.raises(SystemExit) as e:
        reproduce.main(["--help"])
    assert e.value.code == 0 and "--out" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        reproduce.main(["--out", "x", "--mass-kg", "0"])
    assert e.value.code == 2
