"""Tests of the equations of motion, Eqs. (1a)-(1c), and of the fixed-step integrator.

Every check compares ``tether_env.dynamics`` with something computed independently here: the
Cartesian Hill (Clohessy-Wiltshire) equations, an analytic gradient of the libration energy, known
small-oscillation frequencies, or scipy's DOP853.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tether_env.dynamics import (
    DEFAULT_STEP_RATE,
    libration_energy,
    libration_energy_rate,
    radial_accel_free,
    rhs,
    rhs_batch,
    step_hold,
    step_hold_batch,
    substep_count,
    substep_count_batch,
    validate_state,
)
from tether_env.mission import get_scenario, tension_law

RNG_SEED = 20240607


def random_states(n, rng, lam=(0.05, 2.0), dlam=1.0, ang=1.2, rate=1.5, phi_max=1.2):
    """``(6, n)`` random states well inside the domain (|phi| < phi_max rad)."""
    return np.array([
        rng.uniform(*lam, n),
        rng.uniform(-dlam, dlam, n),
        rng.uniform(-ang, ang, n),
        rng.uniform(-rate, rate, n),
        rng.uniform(-phi_max, phi_max, n),
        rng.uniform(-rate, rate, n),
    ])


def free_tension(y):
    """T_hat that makes Lambda'' = 0 (the tension-free radial acceleration of Eq. 1a)."""
    lam, _, th, dth, ph, dphi = y
    return radial_accel_free(lam, dphi, dth, math.cos(th), math.sin(ph), math.cos(ph))


def fixed_length_rhs(_t, y):
    return rhs(y, free_tension(y))


# ---------------------------------------------------------------------------
# Independent Cartesian (Hill / Clohessy-Wiltshire) form.
#
# In the frame of the physics notes, per unit subsatellite mass and in units of Omega, the
# linearised relative motion about a circular orbit is (Lagrangian
# L = |r'|^2/2 + (x y' - y x') + 3x^2/2 - z^2/2: Coriolis, centrifugal + gravity gradient):
#     x'' - 2 y' - 3 x = F_x,   y'' + 2 x' = F_y,   z'' + z = F_z,
# and the tether pulls the subsatellite toward C: F = -T_hat r / |r| (|r| = Lambda).
# ---------------------------------------------------------------------------
def hill_rhs(y, tension_hat):
    x, yy, z, vx, vy, vz = y
    r = math.sqrt(x * x + yy * yy + z * z)
    fx, fy, fz = -tension_hat * x / r, -tension_hat * yy / r, -tension_hat * z / r
    return np.array([vx, vy, vz, 2.0 * vy + 3.0 * x + fx, -2.0 * vx + fy, -z + fz])


def sph_to_cart(s):
    """(Lambda, Lambda', Theta, Theta', phi, phi') -> (x, y, z, x', y', z'); works on (6,) or (6, N)."""
    lam, dlam, th, dth, ph, dphi = s
    ct, st, cp, sp = np.cos(th), np.sin(th), np.cos(ph), np.sin(ph)
    x, y, z = lam * cp * ct, lam * cp * st, lam * sp
    vx = dlam * cp * ct - lam * sp * dphi * ct - lam * cp * st * dth
    vy = dlam * cp * st - lam * sp * dphi * st + lam * cp * ct * dth
    vz = dlam * sp + lam * cp * dphi
    return np.array([x, y, z, vx, vy, vz])


def cart_to_sph(c):
    x, y, z, vx, vy, vz = c
    lam = math.sqrt(x * x + y * y + z * z)
    dlam = (x * vx + y * vy + z * vz) / lam
    th = math.atan2(y, x)
    dth = (x * vy - y * vx) / (x * x + y * y)
    ph = math.asin(z / lam)
    dphi = (vz - dlam * math.sin(ph)) / (lam * math.cos(ph))
    return np.array([lam, dlam, th, dth, ph, dphi])


def sph_accel_to_cart(s, ds):
    """Cartesian acceleration r'' from a spherical state and its derivative (Lambda'', Theta'', phi'')."""
    lam, dlam, th, dth, ph, dphi = s
    ddlam, ddth, ddphi = ds[1], ds[3], ds[5]
    ct, st, cp, sp = math.cos(th), math.sin(th), math.cos(ph), math.sin(ph)
    u = np.array([cp * ct, cp * st, sp])
    u_t = np.array([-cp * st, cp * ct, 0.0])
    u_p = np.array([-sp * ct, -sp * st, cp])
    u_tt = np.array([-cp * ct, -cp * st, 0.0])
    u_tp = np.array([sp * st, -sp * ct, 0.0])
    u_pp = np.array([-cp * ct, -cp * st, -sp])
    du = u_t * dth + u_p * dphi
    ddu = u_t * ddth + u_p * ddphi + u_tt * dth**2 + 2.0 * u_tp * dth * dphi + u_pp * dphi**2
    return ddlam * u + 2.0 * dlam * du + lam * ddu


def test_conversions_round_trip():
    rng = np.random.default_rng(RNG_SEED)
    S = random_states(50, rng, ang=2.5)
    for s in S.T:
        np.testing.assert_allclose(cart_to_sph(sph_to_cart(s)), s, rtol=0, atol=1e-12)


def test_eqs_1abc_match_cartesian_hill_pointwise():
    """At random states and tensions, Eqs. (1a)-(1c) give the same acceleration as the Hill equations.

    Measured: 7.5e-16 relative (rounding)."""
    rng = np.random.default_rng(RNG_SEED + 1)
    S = random_states(300, rng)
    T = rng.uniform(-5.0, 20.0, S.shape[1])
    worst = 0.0
    for s, t_hat in zip(S.T, T):
        a_sph = sph_accel_to_cart(s, rhs(s, t_hat))
        a_cart = hill_rhs(sph_to_cart(s), t_hat)[3:]
        scale = 1.0 + np.abs(a_cart).max()
        worst = max(worst, np.abs(a_sph - a_cart).max() / scale)
    assert worst < 1e-12, worst


def test_eqs_1abc_match_cartesian_hill_trajectory():
    """One trajectory integrated in both forms (DOP853, rtol 1e-12): positions agree to 1e-8.

    Measured: 1.0e-11 in position, 1.5e-11 in velocity over 6 tau (~1 orbit)."""
    s0 = np.array([1.0, 0.1, 0.3, 0.2, 0.25, -0.15])

    def tension(tau):  # an arbitrary tension history, the same in both forms
        return 3.0 + 0.8 * math.sin(2.0 * tau) + 0.3 * math.cos(5.0 * tau)

    tau_end = 6.0
    kw = dict(method="DOP853", rtol=1e-12, atol=1e-14, dense_output=True)
    sph = solve_ivp(lambda t, y: rhs(y, tension(t)), (0, tau_end), s0, **kw)
    cart = solve_ivp(lambda t, y: hill_rhs(y, tension(t)), (0, tau_end), sph_to_cart(s0), **kw)
    tau = np.linspace(0, tau_end, 601)
    p_sph = sph_to_cart(sph.sol(tau))
    p_cart = cart.sol(tau)
    assert np.abs(p_sph[:3] - p_cart[:3]).max() < 1e-8
    assert np.abs(p_sph[3:] - p_cart[3:]).max() < 1e-8
    # The trajectory is not trivial: it moves by O(1).
    assert np.ptp(p_cart[0]) > 0.1 and np.ptp(p_cart[2]) > 0.1


# ---------------------------------------------------------------------------
# Libration energy.
# ---------------------------------------------------------------------------
def grad_W(s):
    """Analytic gradient of W = Theta'^2 c^2 + phi'^2 + 3 sin^2 Theta c^2 + 4 sin^2 phi (c = cos phi)."""
    _, _, th, dth, ph, dphi = s
    sp, cp, st, ct = math.sin(ph), math.cos(ph), math.sin(th), math.cos(th)
    return np.array([
        0.0,
        0.0,
        6.0 * st * ct * cp * cp,
        2.0 * dth * cp * cp,
        -2.0 * sp * cp * (dth * dth + 3.0 * st * st) + 8.0 * sp * cp,
        2.0 * dphi,
    ])


def test_libration_energy_value_and_gradient():
    rng = np.random.default_rng(RNG_SEED + 2)
    S = random_states(100, rng)
    for s in S.T:
        lam, dlam, th, dth, ph, dphi = s
        w = dth**2 * math.cos(ph) ** 2 + dphi**2 + 3 * math.sin(th) ** 2 * math.cos(ph) ** 2 + 4 * math.sin(ph) ** 2
        assert libration_energy(s) == pytest.approx(w, rel=1e-14, abs=1e-14)
        h = 1e-6
        fd = np.array([(libration_energy(s + h * e) - libration_energy(s - h * e)) / (2 * h) for e in np.eye(6)])
        np.testing.assert_allclose(grad_W(s), fd, rtol=0, atol=1e-8)
    np.testing.assert_allclose(libration_energy(S), [libration_energy(s) for s in S.T], rtol=1e-14)


def test_libration_energy_rate_identity_any_tension():
    """dW/dtau = grad W . rhs equals libration_energy_rate for any T_hat (it cannot depend on T)."""
    rng = np.random.default_rng(RNG_SEED + 3)
    S = random_states(400, rng)
    worst = 0.0
    for s in S.T:
        expected = libration_energy_rate(s)
        for t_hat in (-1e3, 0.0, 3.7, 1e4):
            dW = float(grad_W(s) @ np.array(rhs(s, t_hat)))
            worst = max(worst, abs(dW - expected) / (1.0 + abs(expected)))
    assert worst < 1e-12, worst
    np.testing.assert_allclose(libration_energy_rate(S), [libration_energy_rate(s) for s in S.T], rtol=1e-13, atol=1e-15)


def test_libration_energy_conserved_at_fixed_length():
    """With T_hat = radial_accel_free and Lambda' = 0, Lambda stays fixed and W is conserved.

    Measured over 200 tau (~32 orbits): |W/W0 - 1| <= 6e-12 (asserted 1e-8)."""
    s0 = np.array([0.7, 0.0, 0.5, -0.3, 0.35, 0.4])  # large librations, both planes
    W0 = libration_energy(s0)
    sol = solve_ivp(fixed_length_rhs, (0, 200.0), s0, method="DOP853", rtol=1e-12, atol=1e-14, dense_output=True)
    Y = sol.sol(np.linspace(0, 200.0, 4001))
    assert np.abs(Y[0] - s0[0]).max() < 1e-9
    assert np.abs(Y[1]).max() < 1e-9
    W = libration_energy(Y)
    assert np.abs(W / W0 - 1.0).max() < 1e-8
    # The motion is genuinely large and coupled.
    assert np.ptp(Y[2]) > 0.5 and np.ptp(Y[4]) > 0.5


# ---------------------------------------------------------------------------
# Equilibrium and small oscillations at fixed length.
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("lam", [0.01, 1.0, 3.3])
def test_equilibrium_tension_is_3_lambda(lam):
    rest = (lam, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert free_tension(rest) == pytest.approx(3.0 * lam, rel=1e-15)
    assert np.abs(rhs(rest, 3.0 * lam)).max() < 1e-15
    # Any other tension accelerates the length.
    assert rhs(rest, 2.0 * lam)[1] == pytest.approx(lam, rel=1e-14)


def _period_from_zero_crossings(sol, tau_end, idx):
    tau = np.linspace(0, tau_end, 200001)
    q = sol.sol(tau)[idx]
    i = np.flatnonzero((q[:-1] < 0) & (q[1:] >= 0))
    # Linear interpolation of the upward crossings, then a least-squares slope.
    t_cross = tau[i] - q[i] * (tau[i + 1] - tau[i]) / (q[i + 1] - q[i])
    n = np.arange(t_cross.size)
    return np.polyfit(n, t_cross, 1)[0]


@pytest.mark.parametrize(
    "idx, s0, omega",
    [
        (2, [1.0, 0.0, 1e-4, 0.0, 0.0, 0.0], math.sqrt(3.0)),  # in-plane
        (4, [1.0, 0.0, 0.0, 0.0, 1e-4, 0.0], 2.0),  # out-of-plane
        (4, [0.05, 0.0, 0.0, 0.0, 0.0, 1e-4], 2.0),  # out-of-plane, short tether, started by a rate
    ],
)
def test_small_oscillation_frequencies(idx, s0, omega):
    tau_end = 30 * 2 * math.pi / omega  # about 30 periods
    sol = solve_ivp(fixed_length_rhs, (0, tau_end), np.array(s0), method="DOP853", rtol=1e-11, atol=1e-15,
                    dense_output=True)
    period = _period_from_zero_crossings(sol, tau_end, idx)
    measured = 2 * math.pi / period
    assert measured == pytest.approx(omega, rel=1e-3)
    # Measured |omega/expected - 1| <= 2.5e-9; the linear theory holds to O(amplitude^2) = 1e-8.
    assert abs(measured / omega - 1) < 1e-5


# ---------------------------------------------------------------------------
# Coriolis: paying out makes Theta lag (Theta < 0), reeling in makes it lead.
# ---------------------------------------------------------------------------
def _constant_rate(lam0, rate, tau_end):
    s0 = np.array([lam0, rate, 0.0, 0.0, 0.0, 0.0])
    sol = solve_ivp(fixed_length_rhs, (0, tau_end), s0, method="DOP853", rtol=1e-11, atol=1e-14, dense_output=True)
    tau = np.linspace(0, tau_end, 2001)[1:]
    return tau, sol.sol(tau)


def test_constant_rate_payout_lags_and_retrieval_leads():
    # Constant Lambda' (T_hat = radial_accel_free keeps Lambda'' = 0), started at Theta = 0.
    # Started from Theta = 0 the lag oscillates about its quasi-static value and comes back to 0
    # after a full swing (tau ~ 3.7 here), so look at the first swing.
    tau, Y = _constant_rate(0.1, 0.2, 3.0)  # Lambda 0.1 -> 0.7
    np.testing.assert_allclose(Y[1], 0.2, atol=1e-9)
    np.testing.assert_allclose(Y[0], 0.1 + 0.2 * tau, rtol=1e-9)
    assert np.all(Y[2] < 0.0), Y[2].max()
    # Quasi-static lag: -3 Theta ~ 2 Lambda'/Lambda for small angles; the mean lag is of that size.
    assert np.mean(Y[2]) < -0.05
    tau, Y = _constant_rate(0.9, -0.2, 4.0)
    assert np.all(Y[2] > 0.0), Y[2].min()


# ---------------------------------------------------------------------------
# Scalar vs batched forms.
# ---------------------------------------------------------------------------
def test_rhs_batch_matches_scalar():
    rng = np.random.default_rng(RNG_SEED + 4)
    S = random_states(500, rng)
    T = rng.uniform(-10.0, 20.0, S.shape[1])
    B = rhs_batch(S, T)
    Sc = np.array([rhs(s, t) for s, t in zip(S.T, T)]).T
    np.testing.assert_allclose(B, Sc, rtol=1e-12, atol=1e-12)
    # Scalar tension broadcasts.
    np.testing.assert_allclose(rhs_batch(S, 2.5), np.array([rhs(s, 2.5) for s in S.T]).T, rtol=1e-12, atol=1e-12)


def test_step_hold_batch_matches_scalar_with_mixed_substeps():
    rng = np.random.default_rng(RNG_SEED + 5)
    S = random_states(64, rng, lam=(0.01, 1.5), dlam=3.0, phi_max=1.0)
    S[:, :8] = np.array(get_scenario("deploy").initial_state())[:, None]  # the stiff deployment start
    S[0, 1:8] *= np.linspace(1.0, 4.0, 7)  # ... and longer, less stiff versions of it
    T = rng.uniform(0.0, 15.0, S.shape[1])
    dtau = 0.1 * get_scenario("deploy").omega_rad_s * 60.0  # the env's 0.1-min hold
    n_b = substep_count_batch(S, dtau)
    n_s = np.array([substep_count(s, dtau) for s in S.T])
    np.testing.assert_array_equal(n_b, n_s)
    assert n_b.min() == 1 and n_b.max() >= 10 and np.unique(n_b).size >= 4  # really mixed
    out_b = step_hold_batch(S, T, dtau, n_b)
    out_s = np.array([step_hold(s, t, dtau, int(n)) for s, t, n in zip(S.T, T, n_b)]).T
    np.testing.assert_allclose(out_b, out_s, rtol=1e-12, atol=1e-12)


def test_step_hold_is_fourth_order():
    s0 = (0.5, 0.1, 0.2, -0.1, 0.3, 0.2)
    ref = solve_ivp(lambda t, y: rhs(y, 1.7), (0, 1.0), s0, method="DOP853", rtol=1e-13, atol=1e-15).y[:, -1]
    errs = [np.abs(np.array(step_hold(s0, 1.7, 1.0, n)) - ref).max() for n in (10, 20, 40)]
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert all(3.7 < p < 4.3 for p in orders), orders


def test_step_hold_returns_nan_outside_domain():
    out = step_hold((1e-3, -1.0, 0.0, 0.0, 0.0, 0.0), 0.0, 0.1, 1)  # Lambda crosses 0
    assert all(math.isnan(v) or math.isfinite(v) for v in out)
    out = step_hold((0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 0.0, 0.1, 1)  # division by Lambda = 0
    assert all(math.isnan(v) for v in out)


# ---------------------------------------------------------------------------
# The env integrator (fixed-step RK4 hold) vs DOP853 with the same held tension.
# ---------------------------------------------------------------------------
HOLD_MIN = 0.1
T_MAX = 15.0


def _env_deployment():
    """The env's scheme: law at each 0.1-min interval start, clipped to [0, 15], RK4 hold."""
    sc = get_scenario("deploy")
    dtau = HOLD_MIN * sc.omega_rad_s * 60.0
    n_int = int(round(sc.t_end_min / HOLD_MIN))
    y = sc.initial_state()
    states, tensions, counts = [np.array(y)], [], []
    for _ in range(n_int):
        t_hat = min(max(tension_law(y, sc.lam_m, sc.gains), 0.0), T_MAX)
        n = substep_count(y, dtau, DEFAULT_STEP_RATE)
        y = step_hold(y, t_hat, dtau, n)
        states.append(np.array(y))
        tensions.append(t_hat)
        counts.append(n)
    return sc, dtau, np.array(states), np.array(tensions), np.array(counts)


@pytest.fixture(scope="module")
def env_run():
    return _env_deployment()


def _dop_hold(y, t_hat, dtau):
    return solve_ivp(lambda t, u: rhs(u, t_hat), (0, dtau), y, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]


def test_env_integrator_local_error_per_hold(env_run):
    """Each 0.1-min RK4 hold vs DOP853 (rtol 1e-12) over the same hold from the same state and tension.

    Measured: max |error| / (1 + |y|) = 3.6e-7 (phi', in the stiff first 0.1-min intervals where phi'
    falls from ~70 and the law is clipped to 0); asserted < 2e-6.
    """
    sc, dtau, Y, T, N = env_run
    assert np.all(np.isfinite(Y))
    worst = 0.0
    for i in range(T.size):
        ref = _dop_hold(Y[i], T[i], dtau)
        worst = max(worst, float(np.max(np.abs(Y[i + 1] - ref) / (1.0 + np.abs(ref)))))
    assert worst < 2e-6, worst


def test_env_integrator_matches_dop853_same_held_tension(env_run):
    """DOP853 interval by interval with the env's held tension sequence, over the whole deployment.

    The comparison is open loop (the tension history is fixed), and at fixed tension the radial motion
    is unstable (Lambda'' ~ 3 Lambda - T: e-folding ~ 1/(sqrt(3) Omega) ~ 8 min), so the ~1e-7 local
    errors grow: measured max relative Lambda difference 2.3e-6 over the first 50 min and 1.0e-2 over
    150 min; max |Theta| difference 8e-5 deg (50 min) and 0.32 deg (150 min); |phi| 0.015 deg.
    """
    sc, dtau, Y, T, N = env_run
    z = Y[0].copy()
    Z = [z]
    for i in range(T.size):
        z = _dop_hold(z, T[i], dtau)
        Z.append(z)
    Z = np.array(Z)
    rel_lam = np.abs(Y[:, 0] - Z[:, 0]) / Z[:, 0]
    d_th = np.degrees(np.abs(Y[:, 2] - Z[:, 2]))
    d_ph = np.degrees(np.abs(Y[:, 4] - Z[:, 4]))
    k50 = int(round(50 / HOLD_MIN)) + 1
    assert rel_lam[:k50].max() < 2e-5 and d_th[:k50].max() < 1e-3 and d_ph[:k50].max() < 1e-3
    assert rel_lam.max() < 5e-2 and d_th.max() < 1.5 and d_ph.max() < 0.1


def test_env_integrator_closed_loop_matches_dop853(env_run):
    """Same scheme with DOP853 holds (each run evaluates the law on its own state): the feedback keeps
    the runs together. Measured over 150 min: relative Lambda 8.7e-4, Theta 0.061 deg, phi 0.0087 deg."""
    sc, dtau, Y, T, N = env_run
    z = Y[0].copy()
    Z = [z]
    for _ in range(T.size):
        t_hat = min(max(tension_law(z, sc.lam_m, sc.gains), 0.0), T_MAX)
        z = _dop_hold(z, t_hat, dtau)
        Z.append(z)
    Z = np.array(Z)
    assert (np.abs(Y[:, 0] - Z[:, 0]) / Z[:, 0]).max() < 5e-3
    assert np.degrees(np.abs(Y[:, 2] - Z[:, 2])).max() < 0.3
    assert np.degrees(np.abs(Y[:, 4] - Z[:, 4])).max() < 0.05
    # The sampled deployment still arrives: l within 2 km of 100 km at 150 min.
    assert abs(Y[-1, 0] * sc.length_scale_km - sc.lm_km) < 2.0


# ---------------------------------------------------------------------------
# Input validation.
# ---------------------------------------------------------------------------
def test_validate_state_accepts_and_returns_floats():
    out = validate_state(np.array([1.0, 0, 0.1, 0, -0.2, 0]))
    assert out == (1.0, 0.0, 0.1, 0.0, -0.2, 0.0) and all(type(v) is float for v in out)


@pytest.mark.parametrize(
    "state, match",
    [
        ((1.0, 0, 0, 0, math.pi / 2, 0), r"\|phi\| must be < 90 deg"),
        ((1.0, 0, 0, 0, -math.radians(90.0), 0), r"\|phi\| must be < 90 deg"),
        ((1.0, 0, 0, 0, 2.0, 0), r"\|phi\| must be < 90 deg"),
        ((1.0, math.nan, 0, 0, 0, 0), "must be finite"),
        ((1.0, 0, math.inf, 0, 0, 0), "must be finite"),
        ((0.0, 0, 0, 0, 0, 0), "Lambda must be > 0"),
        ((-1.0, 0, 0, 0, 0, 0), "Lambda must be > 0"),
        ((1.0, 0, 0, 0, 0), "must have 6 entries"),
    ],
)
def test_validate_state_rejects(state, match):
    with pytest.raises(ValueError, match=match):
        validate_state(state)
