"""TetherDeploy-v0 / TetherRetrieve-v0: API, determinism, bad input, reward, baseline behaviour."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import tether_env  # noqa: F401  (registers the envs)
from agents import MissionFunctionPolicy
from tether_env import dynamics, mission
from tether_env.envs import core
from tether_env.envs.tether import TetherEnv

IDS = ["TetherDeploy-v0", "TetherRetrieve-v0"]
INFO_KEYS = {
    "t_min", "l_km", "ldot_km_per_min", "theta_deg", "thetadot_deg_per_min", "phi_deg",
    "phidot_deg_per_min", "tension_N", "mission_function", "is_success", "termination_reason",
    "host_lat_deg", "host_lon_deg", "host_alt_km", "sub_lat_deg", "sub_lon_deg", "sub_alt_km",
}


def run_episode(env, policy, seed=0, options=None, max_steps=None):
    obs, info = env.reset(seed=seed, options=options)
    infos, rewards, obs_list = [info], [], [obs]
    n = 0
    while True:
        a, _ = policy.predict(obs)
        obs, r, term, trunc, info = env.step(a)
        obs_list.append(obs)
        infos.append(info)
        rewards.append(r)
        n += 1
        if term or trunc or (max_steps and n >= max_steps):
            return obs_list, rewards, infos, term, trunc


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(env, skip_render_check=True)


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env

    check_env(gym.make(env_id), warn=True)


def test_make_forms_and_registration():
    env = gym.make("tether_env:TetherDeploy-v0")
    assert isinstance(env.unwrapped, TetherEnv)
    # No registered step limit: the env truncates itself at max_time_min (see test_episode_length_*).
    assert env.spec.max_episode_steps is None and env.unwrapped.params.max_steps == 2000
    assert gym.spec("TetherRetrieve-v0").max_episode_steps is None
    assert env.unwrapped.params.scenario == "deploy"
    assert gym.make("TetherRetrieve-v0").unwrapped.params.scenario == "retrieve"
    assert env.action_space == gym.spaces.Box(-1, 1, (1,), np.float32)
    assert env.observation_space.dtype == np.float32


def test_default_reset_is_paper_case():
    env = gym.make("TetherDeploy-v0")
    obs, info = env.reset(seed=123)
    p = env.unwrapped.params
    state = core.state_from_obs(obs, p)
    exact = mission.get_scenario("deploy").initial_state()
    np.testing.assert_allclose(state, exact, rtol=1e-6, atol=1e-6)
    assert info["l_km"] == pytest.approx(1.0)
    assert info["phidot_deg_per_min"] == pytest.approx(286.0)
    assert obs[7] == pytest.approx(math.asinh(exact[5]), rel=1e-6)  # phi' = 70.7 enters as asinh


def test_seeding_deterministic_with_randomization():
    kw = dict(randomize={"l_km": 0.1, "theta_deg": 3.0, "phidot_deg_per_min": 10.0})
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, size=(50, 1)).astype(np.float32)

    def roll(seed):
        env = gym.make("TetherDeploy-v0", **kw)
        out = [env.reset(seed=seed)[0]]
        for a in actions:
            o, r, te, tr, _ = env.step(a)
            out.append(np.append(o, r))
            if te or tr:
                break
        return out

    a, b, c = roll(7), roll(7), roll(8)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_reset_options_override_randomize():
    env = gym.make("TetherDeploy-v0")
    o0, _ = env.reset(seed=1)
    o1, _ = env.reset(seed=1, options={"randomize": {"theta_deg": 5.0}})
    assert o0[3] == 0.0 and o1[3] != 0.0
    with pytest.raises(ValueError, match="unknown randomize key"):
        env.reset(options={"randomize": {"theta": 5.0}})


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(l0_km=100.0), "must differ"),
        (dict(l0_km=-1.0), "l0_km"),
        (dict(lm_km=0.0), "lm_km"),
        (dict(mass_kg=0.0), "mass_kg"),
        (dict(mass_kg=float("nan")), "mass_kg"),
        (dict(a1=-0.6), "a1"),
        (dict(k=0.0), "k"),
        (dict(control_interval_min=0.0), "control_interval_min"),
        (dict(control_interval_min=500.0), "control_interval_min"),
        (dict(max_time_min=-5.0), "max_time_min"),
        (dict(tension_min_N=-1.0), "tension_min_N"),
        (dict(tension_max_N=0.0), "tension_max_N"),
        (dict(tension_min_N=50.0, tension_max_N=40.0), "tension_max_N"),
        (dict(phi0_deg=90.0), "phi0_deg"),
        (dict(phidot0_deg_per_min=float("inf")), "phidot0_deg_per_min"),
        (dict(l_max_km=50.0), "l_max_km"),
        (dict(phi_max_deg=95.0), "phi_max_deg"),
        (dict(randomize={"bogus": 1.0}), "unknown randomize key"),
        (dict(randomize={"l_km": -1.0}), "randomize"),
        (dict(epoch="2026-01-01"), "epoch"),
    ],
)
def test_bad_kwargs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("TetherDeploy-v0", **kwargs)


def test_bad_render_mode():
    with pytest.raises(ValueError, match="render_mode"):
        TetherEnv(render_mode="ascii")


def test_unknown_scenario():
    with pytest.raises(ValueError, match="unknown scenario"):
        TetherEnv(scenario="orbit-raise")


@pytest.mark.parametrize("bad", [np.array([np.nan], np.float32), np.array([np.inf]), np.zeros(2), np.zeros((1, 1))])
def test_bad_actions(bad):
    env = gym.make("TetherDeploy-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


def test_out_of_range_action_is_clipped():
    outs = []
    for a in (1.0, 7.5):
        env = gym.make("TetherRetrieve-v0")
        env.reset(seed=0)
        outs.append(env.step(np.array([a], np.float32)))
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    assert outs[0][4]["tension_N"] == outs[1][4]["tension_N"] == pytest.approx(env.unwrapped.params.tension_max_N)


def test_info_keys_every_step_and_reward_closed_form():
    env = gym.make("TetherDeploy-v0", max_time_min=30.0)
    p = env.unwrapped.params
    pol = MissionFunctionPolicy(env)
    obs_list, rewards, infos, term, trunc = run_episode(env, pol)
    assert trunc and not term
    for info in infos:
        assert INFO_KEYS <= set(info)
        assert all(np.isfinite(info[k]) for k in INFO_KEYS - {"termination_reason", "is_success"})
    assert infos[-1]["termination_reason"] == "time_limit"
    s0 = mission.get_scenario("deploy").initial_state()
    s_last = env.unwrapped.state
    closed = core.potential(s_last, p) - core.potential(s0, p) - p.time_cost_per_min * infos[-1]["t_min"]
    assert sum(rewards) == pytest.approx(closed, rel=1e-9, abs=1e-9)
    # The initial phi'^2 does not swamp the potential: M_r(s0) is tens, not thousands.
    m_r0 = p.m_tol * math.expm1(-core.potential(s0, p))
    assert 20.0 < m_r0 < 40.0
    assert infos[0]["mission_function"] > 2000.0


def test_potential_prefers_mission_state_to_flipped_tether():
    p = gym.make("TetherRetrieve-v0").unwrapped.params
    at_mission = (p.lam_m, 0.0, 0.0, 0.0, 0.0, 0.0)
    flipped = (p.lam_m, 0.0, math.pi, 0.0, 0.0, 0.0)
    small = (p.lam_m, 0.0, math.radians(3.0), 0.0, 0.0, 0.0)
    assert core.potential(at_mission, p) == 0.0
    assert core.potential(flipped, p) < core.potential(small, p) < 0.0
    # Near Theta = 0, W_r matches the paper's W: M_r/M at 3 deg is 1 to O(Theta^2).
    m_r = p.m_tol * math.expm1(-core.potential(small, p))
    assert m_r == pytest.approx(mission.mission_function(small, p.lam_m, p.gains), rel=1e-3)
    batch = np.array([at_mission, flipped, small]).T
    np.testing.assert_allclose(core.potential_batch(batch, p), [core.potential(s, p) for s in batch.T], rtol=1e-14)


def test_failure_penalty_and_finite_obs():
    # Full tension at l = 1 km reels the tether in until it collapses.
    env = gym.make("TetherDeploy-v0", ldot0_km_per_min=0.0, phidot0_deg_per_min=0.0)
    p = env.unwrapped.params
    obs, _ = env.reset(seed=0)
    s0 = env.unwrapped.state
    total, n = 0.0, 0
    while True:
        obs, r, term, trunc, info = env.step(np.ones(1, np.float32))
        total += r
        n += 1
        assert np.all(np.isfinite(obs)) and math.isfinite(r)
        if term or trunc:
            break
    assert term and info["termination_reason"] == "collapse" and not info["is_success"]
    # Phi of the terminal (failed) state is 0: R = -Phi(s0) - c t - failure_penalty.
    closed = -core.potential(s0, p) - p.time_cost_per_min * info["t_min"] - p.failure_penalty
    assert total == pytest.approx(closed, rel=1e-9, abs=1e-9)


def test_baseline_completes_deployment_and_matches_continuous_law():
    """Under the env's zero-order hold (0.1 min) the baseline reaches the box.

    Reference: the continuous law, clipped to the same tension range, by DOP853. Measured:
    |dl| <= 0.98 km, |dTheta| <= 1.02 deg, |dphi| <= 0.28 deg over the episode; asserted with margin.
    """
    env = gym.make("TetherDeploy-v0")
    p = env.unwrapped.params
    obs_list, rewards, infos, term, trunc = run_episode(env, MissionFunctionPolicy(env))
    last = infos[-1]
    assert term and last["is_success"] and last["termination_reason"] == "success"
    assert abs(last["l_km"] - 100.0) < 2.0
    assert sum(rewards) > 5.0

    w = p.omega_rad_s * 60.0
    t = np.array([i["t_min"] for i in infos])

    def f(_, y):
        t_hat = min(max(mission.tension_law(y, p.lam_m, p.gains), p.tension_min_hat), p.tension_max_hat)
        return dynamics.rhs(y, t_hat)

    sol = solve_ivp(f, (0, t[-1] * w), p.initial_state(), method="DOP853", rtol=1e-10, atol=1e-12,
                    dense_output=True, max_step=0.01)
    y = sol.sol(t * w)
    dl = np.abs(y[0] * p.length_scale_km - [i["l_km"] for i in infos])
    dth = np.abs(np.degrees(y[2]) - [i["theta_deg"] for i in infos])
    dph = np.abs(np.degrees(y[4]) - [i["phi_deg"] for i in infos])
    assert dl.max() < 1.5 and dth.max() < 1.5 and dph.max() < 0.5


def test_baseline_retrieval_runs_end_to_end():
    """Honest outcome: the held law loses the retrieval near the end (see docs/findings.md)."""
    env = gym.make("TetherRetrieve-v0")
    _, rewards, infos, term, trunc = run_episode(env, MissionFunctionPolicy(env))
    last = infos[-1]
    assert term or trunc
    assert last["termination_reason"] in core.TERMINATION_REASONS[1:]
    assert all(math.isfinite(r) for r in rewards)
    # It follows the continuous law for most of the way: at 150 min l ~ 7.6 km, Theta ~ 24 deg.
    at150 = next(i for i in infos if i["t_min"] >= 150.0)
    assert at150["l_km"] == pytest.approx(7.64, abs=0.3)
    assert at150["theta_deg"] == pytest.approx(23.8, abs=1.0)


def test_policy_batch_and_wrapped_env():
    env = gym.make("TetherDeploy-v0")
    obs, _ = env.reset(seed=0)
    pol = MissionFunctionPolicy(env)
    a1, state = pol.predict(obs)
    assert a1.shape == (1,) and a1.dtype == np.float32 and state is None
    batch = np.stack([obs, obs, obs])
    ab, _ = pol.predict(batch, None, np.ones(3, bool), True)
    assert ab.shape == (3, 1) and np.all(ab == a1)
    assert env.action_space.contains(a1)
    with pytest.raises(ValueError, match="observation"):
        pol.predict(np.zeros(4))
    with pytest.raises(ValueError, match="l0_km and lm_km must differ"):
        pol.predict(np.zeros(core.OBS_DIM, np.float32))  # ln l0 = ln lm = 0 is no mission: no NaN action
    with pytest.raises(ValueError, match="finite"):
        pol.predict(np.full(core.OBS_DIM, np.nan, np.float32))
    with pytest.raises(ValueError, match="tether"):
        MissionFunctionPolicy(gym.make("Pendulum-v1"))


def test_policy_reproduces_law():
    env = gym.make("TetherRetrieve-v0")
    obs, _ = env.reset(seed=0)
    p = env.unwrapped.params
    pol = MissionFunctionPolicy(env)
    law = mission.tension_law(env.unwrapped.state, p.lam_m, p.gains)
    assert pol.tension_hat(obs) == pytest.approx(law, rel=1e-5)
    a, _ = pol.predict(obs)
    expected = np.clip(2 * (law - p.tension_min_hat) / (p.tension_max_hat - p.tension_min_hat) - 1, -1, 1)
    assert a[0] == pytest.approx(expected, abs=1e-6)


def test_ground_track_in_info():
    env = gym.make("TetherDeploy-v0")
    obs, info = env.reset(seed=0)
    assert -90 <= info["host_lat_deg"] <= 90 and -180 <= info["host_lon_deg"] < 180
    assert info["host_alt_km"] == pytest.approx(6600 - 6378.137, abs=25.0)
    pol = MissionFunctionPolicy(env)
    for _ in range(600):
        obs, *_, info = env.step(pol.predict(obs)[0])
    # The subsatellite hangs ~l above the host (Theta, phi small): altitude difference ~ l.
    assert info["sub_alt_km"] - info["host_alt_km"] == pytest.approx(info["l_km"], rel=0.1)
    assert abs(info["sub_lat_deg"] - info["host_lat_deg"]) < 2.0
    assert abs(info["host_lat_deg"]) <= 28.5 + 0.2  # inclination bounds the latitude


def test_render_rgb_array():
    env = gym.make("TetherDeploy-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 0
    env.close()


def test_render_human_headless(monkeypatch):
    """'human' draws into a pyplot window; on a headless machine (Agg) it must still run."""
    import matplotlib

    matplotlib.use("Agg")
    env = gym.make("TetherDeploy-v0", render_mode="human")
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Agg cannot show a window
        for _ in range(3):
            env.step(np.zeros(1, np.float32))
        assert env.render() is None
    env.close()
