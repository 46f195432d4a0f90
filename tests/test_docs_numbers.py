"""The docs' measured claims about the baseline that a short run can check.

The held retrieval at 0.01 min (30000 steps) is checked by hand; see docs/findings.md.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import tether_env  # noqa: F401
from agents import MissionFunctionPolicy
from tether_env import dynamics, mission
from tether_env.envs import core


def test_reward_mission_function_at_the_deployment_start():
    p = core.make_params("deploy")
    s0 = p.initial_state()
    assert core._reward_mission(np, *s0, p) == pytest.approx(28.49, abs=0.01)  # M_r(s0) = 28.49
    assert mission.mission_function(s0, p.lam_m, p.gains) == pytest.approx(2523, rel=1e-3)


def test_deployment_tension_chatter_window_and_peaks():
    env = gym.make("TetherDeploy-v0")
    obs, _ = env.reset(seed=0)
    pol = MissionFunctionPolicy(env)
    t, T = [], []
    while True:
        obs, _, term, trunc, info = env.step(pol.predict(obs)[0])
        t.append(info["t_min"])
        T.append(info["tension_N"])
        if term or trunc:
            break
    t, T = np.array(t), np.array(T)
    t_max_N = env.unwrapped.params.tension_max_N
    # The start: 0 N to 0.3 min, the maximum 0.4-2.4 min.
    assert np.all(T[t <= 0.3] == 0.0) and np.all(T[(t >= 0.4) & (t <= 2.4)] == pytest.approx(t_max_N))
    d = np.diff(T)
    alt = np.flatnonzero((d[:-1] * d[1:] < 0) & (np.abs(d[:-1]) > 1.0) & (np.abs(d[1:]) > 1.0)) + 1
    assert 3.5 <= t[alt[0]] <= 4.5 and 62.0 <= t[alt[-1]] <= 63.5  # step-to-step chatter ~4-63 min
    w = (t > 3.5) & (t < 63.5)
    assert T[w].max() == pytest.approx(100.0, abs=3.0) and T[w].min() == 0.0
    assert np.abs(np.diff(T[t > 64.0])).max() < 2.0  # smooth afterwards


def test_continuous_retrieval_law_overshoots_and_never_enters_the_box():
    p = core.make_params("retrieve")
    w = p.omega_rad_s * 60.0

    def f(_, y):
        t_hat = min(max(mission.tension_law(y, p.lam_m, p.gains), p.tension_min_hat), p.tension_max_hat)
        return dynamics.rhs(y, t_hat)

    sol = solve_ivp(f, (0, 300 * w), p.initial_state(), method="DOP853", rtol=1e-9, atol=1e-11, dense_output=True)
    t = np.arange(0.0, 300.0, 0.05)
    y = sol.sol(t * w)
    l_km = y[0] * p.length_scale_km
    assert l_km.min() == pytest.approx(0.21, abs=0.01) and t[l_km.argmin()] == pytest.approx(250.6, abs=0.5)
    near = (l_km >= 0.5) & (l_km <= 1.5)
    theta_deg = np.abs(np.degrees(np.remainder(y[2][near] + np.pi, 2 * np.pi) - np.pi))
    assert theta_deg.min() > 20.0  # the box needs |Theta| <= 5 deg: never entered
