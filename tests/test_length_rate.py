"""The classical length-rate reference law (agents/length_rate.py)."""

import math

import gymnasium as gym
import numpy as np
import pytest

import tether_env  # noqa: F401
from agents.length_rate import LengthRatePolicy
from tether_env.envs import core


def run(env_id, seed=0, options=None, **kw):
    env = gym.make(env_id)
    obs, info = env.reset(seed=seed, options=options)
    pol = LengthRatePolicy(env, **kw)
    rows = []  # (Theta deg, steady lead angle 1/2 asin(-4/3 Lambda'/Lambda) deg)
    while True:
        obs, r, term, trunc, info = env.step(pol.predict(obs)[0])
        lam, dlam = env.unwrapped.state[:2]
        rows.append((info["theta_deg"], 0.5 * math.degrees(math.asin(min(1.0, max(-1.0, -4.0 / 3.0 * dlam / lam))))))
        if term or trunc:
            return info, np.array(rows)


def test_completes_the_paper_retrieval():
    """Where the held mission-function law collapses, reeling at a constant log-rate succeeds."""
    info, rows = run("TetherRetrieve-v0")
    assert info["termination_reason"] == "success"
    assert abs(info["l_km"] - 1.0) <= 0.5 and abs(info["theta_deg"]) <= 5.0
    # While reeling in at Lambda'/Lambda = -c, Eq. (1b) has the steady lead angle
    # sin(2 Theta) = 4c/3; Theta librates about it (measured means 11.9 vs 11.8 deg, 20-160 min).
    theta, lead = rows[200:1600].T
    assert theta.mean() == pytest.approx(lead.mean(), abs=1.5)
    assert theta.mean() > 5.0  # it leads (Theta > 0) while the tether shortens


def test_out_of_plane_damping_is_what_saves_a_disturbed_retrieval():
    """phi0 = 3 deg grows about as 1/l while reeling in; the rate modulation removes it."""
    opts = {"randomize": {"phi_deg": 3.0}}
    with_damping, _ = run("TetherRetrieve-v0", seed=3, options=opts)
    without, _ = run("TetherRetrieve-v0", seed=3, options=opts, phi_damping=0.0)
    assert with_damping["termination_reason"] == "success"
    assert without["termination_reason"] != "success"


def test_out_of_plane_energy_rate():
    """The law's premise: for small phi, Eq. (1c) gives d/dtau (phi'^2/2 + 2 phi^2) = -2 (Lambda'/Lambda) phi'^2."""
    from tether_env import dynamics

    rng = np.random.default_rng(0)
    for _ in range(20):
        lam, dlam = rng.uniform(0.05, 1.0), rng.uniform(-0.3, 0.3)
        ph, dph = rng.uniform(-1e-4, 1e-4), rng.uniform(-2e-4, 2e-4)
        d = dynamics.rhs((lam, dlam, 0.0, 0.0, ph, dph), 3.0 * lam)
        e_rate = dph * d[5] + 4.0 * ph * dph
        assert e_rate == pytest.approx(-2.0 * dlam / lam * dph * dph, rel=1e-6, abs=1e-16)


def test_deploys_too():
    info, _ = run("TetherDeploy-v0")
    assert info["termination_reason"] == "success"


def test_law_and_batch():
    env = gym.make("TetherRetrieve-v0")
    obs, _ = env.reset(seed=0)
    p = env.unwrapped.params
    pol = LengthRatePolicy(env, rate_per_rad=0.2, taper=3.0, k_d=4.0, phi_damping=0.0)
    lam = p.lam_ref * obs[0]
    expected = 3 * lam + 4.0 * (obs[2] - 0.2 * lam * max(-1.0, math.log(p.lam_m / lam) / math.log(3.0)))
    assert pol.tension_hat(obs) == pytest.approx(expected, rel=1e-6)
    a, _ = pol.predict(np.stack([obs, obs]))
    assert a.shape == (2, 1) and a.dtype == np.float32
    assert a[0, 0] == pytest.approx(core.tension_hat_to_action(expected, p), abs=1e-6)


@pytest.mark.parametrize("kw", [dict(rate_per_rad=0.0), dict(taper=1.0), dict(k_d=float("nan")), dict(phi_damping=-1.0)])
def test_bad_arguments(kw):
    with pytest.raises(ValueError):
        LengthRatePolicy(gym.make("TetherRetrieve-v0"), **kw)
