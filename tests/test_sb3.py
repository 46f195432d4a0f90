"""tether_env.sb3: the SB3 VecEnv adapter matches DummyVecEnv + Monitor, trains, and evaluates."""

import warnings

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.callbacks import EvalCallback  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv  # noqa: E402

import tether_env  # noqa: F401,E402
from agents import MissionFunctionPolicy  # noqa: E402
from agents.mission_function import find_task_params  # noqa: E402
from tether_env.envs.tether_vector import INFO_KEYS  # noqa: E402
from tether_env.sb3 import TetherSB3VecEnv, make_vec_env  # noqa: E402

RANDOMIZE = {"l_km": 0.2, "ldot_km_per_min": 1.0, "theta_deg": 5.0, "phi_deg": 5.0, "phidot_deg_per_min": 20.0}
SHORT = dict(max_time_min=2.0, randomize=RANDOMIZE)


def dummy(n, env_id="TetherDeploy-v0", seed=None, **kw):
    venv = DummyVecEnv([lambda: Monitor(gym.make(env_id, **kw)) for _ in range(n)])
    if seed is not None:
        venv.seed(seed)
    return venv


def compare(ad, dv, actions):
    np.testing.assert_allclose(ad.reset(), dv.reset(), rtol=0, atol=1e-7)
    episodes = 0
    for a in actions:
        o1, r1, d1, i1 = ad.step(a)
        o2, r2, d2, i2 = dv.step(a)
        np.testing.assert_allclose(o1, o2, rtol=0, atol=1e-6)
        assert r1.dtype == r2.dtype == np.float32
        np.testing.assert_allclose(r1, r2, rtol=0, atol=1e-6)
        assert np.array_equal(d1, d2)
        for x, y in zip(i1, i2):
            assert set(x) == set(y)
            assert x["TimeLimit.truncated"] == y["TimeLimit.truncated"]
            assert x["termination_reason"] == y["termination_reason"] and x["is_success"] == y["is_success"]
            for k in INFO_KEYS[:9]:
                assert abs(x[k] - y[k]) <= 1e-9 * max(1.0, abs(y[k])), k
            if "terminal_observation" in y:
                episodes += 1
                np.testing.assert_allclose(x["terminal_observation"], y["terminal_observation"], rtol=0, atol=1e-6)
                assert x["episode"]["l"] == y["episode"]["l"]
                assert abs(x["episode"]["r"] - y["episode"]["r"]) <= 2e-6
                assert x["episode"]["t"] >= 0.0
    return episodes


def test_matches_dummy_vec_env_with_monitor():
    n = 4
    ad = make_vec_env("TetherDeploy-v0", n, seed=5, **SHORT)
    dv = dummy(n, seed=5, **SHORT)
    rng = np.random.default_rng(2)
    actions = rng.uniform(-1.0, 1.0, size=(90, n, 1)).astype(np.float32)
    assert compare(ad, dv, actions) >= 4 * n  # several episodes per env, through resets


def test_matches_dummy_vec_env_failures_and_time_limit():
    n = 3
    # max_episode_steps shorter than the task's limit: TimeLimit-style truncation
    ad = make_vec_env("TetherDeploy-v0", n, seed=1, max_episode_steps=40, randomize={"l_km": 0.05})
    dv = DummyVecEnv([lambda: Monitor(gym.make("TetherDeploy-v0", max_episode_steps=40,
                                                 randomize={"l_km": 0.05})) for _ in range(n)])
    dv.seed(1)
    a = np.array([[-1.0], [0.0], [1.0]], dtype=np.float32)
    assert compare(ad, dv, [a] * 100) >= n
    # failures
    ad = make_vec_env("TetherDeploy-v0", n, seed=1)
    dv = dummy(n, seed=1)
    a = np.array([[-1.0], [0.0], [-0.8]], dtype=np.float32)
    assert compare(ad, dv, [a] * 700) >= n


def test_vec_env_api():
    ad = make_vec_env("TetherRetrieve-v0", 3, seed=0)
    assert isinstance(ad, VecEnv) and isinstance(ad, TetherSB3VecEnv) and ad.num_envs == 3
    assert ad.max_episode_steps is None and ad.params.scenario == "retrieve"
    assert ad.get_attr("tether_params")[0] is ad.params
    assert find_task_params(ad) is ad.params
    assert ad.get_attr("render_mode") == [None] * 3
    assert ad.has_attr("tether_params") and not ad.has_attr("no_such_thing")
    assert ad.env_is_wrapped(Monitor) == [True] * 3
    assert ad.env_is_wrapped(gym.wrappers.TimeLimit, indices=[0]) == [False]  # no registered step limit
    assert make_vec_env("TetherRetrieve-v0", 1, max_episode_steps=5).env_is_wrapped(gym.wrappers.TimeLimit) == [True]
    assert ad.env_is_wrapped(gym.wrappers.RecordEpisodeStatistics) == [False] * 3
    assert ad.seed(10) == [10, 11, 12]
    obs = ad.reset()
    assert obs.shape == (3, 11) and obs.dtype == np.float32
    assert set(ad.reset_infos[0]) == set(INFO_KEYS)
    rngs = ad.get_attr("np_random")
    assert all(isinstance(r, np.random.Generator) for r in rngs) and len({id(r) for r in rngs}) == 3
    ad.set_attr("np_random", np.random.default_rng(0), indices=[1])
    with pytest.raises(ValueError, match="frozen"):
        ad.set_attr("mass_kg", 5.0)
    [(o, info)] = ad.env_method("reset", indices=[2])
    assert o.shape == (11,) and info["t_min"] == 0.0
    assert ad.env_method("get_wrapper_attr", "tether_params", indices=0) == [ad.params]
    with pytest.raises(ValueError, match="env_method"):
        ad.env_method("no_such_method")
    with pytest.raises(ValueError, match="actions"):
        ad.step(np.full((3, 1), np.nan))
    with pytest.raises(ValueError, match="actions"):
        ad.step(np.zeros((2, 1)))
    with pytest.raises(ValueError, match="not a tether env"):
        make_vec_env("CartPole-v1", 2)
    with pytest.raises(ValueError, match="unknown env id"):
        make_vec_env("NoSuchEnv-v0", 2)
    ad.close()


def test_ppo_learns_a_few_hundred_steps():
    venv = make_vec_env("TetherDeploy-v0", 4, seed=0, **SHORT)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=512)
    assert model.num_timesteps >= 512
    assert len(model.ep_info_buffer) > 0 and all(np.isfinite(e["r"]) for e in model.ep_info_buffer)
    assert len(model.ep_success_buffer) > 0


def test_eval_callback_and_evaluate_policy(tmp_path):
    venv = make_vec_env("TetherDeploy-v0", 2, seed=0, **SHORT)
    eval_env = make_vec_env("TetherDeploy-v0", 2, seed=100, **SHORT)
    cb = EvalCallback(eval_env, eval_freq=64, n_eval_episodes=4, deterministic=True, log_path=str(tmp_path), verbose=0)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu", verbose=0)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*Monitor.*")  # the adapter counts as Monitor-wrapped
        model.learn(total_timesteps=256, callback=cb)
    assert len(cb.evaluations_results) == 2 and all(len(r) == 4 for r in cb.evaluations_results)
    assert (tmp_path / "evaluations.npz").exists()
    assert np.isfinite(cb.last_mean_reward) and cb.evaluations_successes
    # the baseline scores the same on the adapter as on DummyVecEnv + Monitor
    policy = MissionFunctionPolicy(eval_env)
    ad = make_vec_env("TetherDeploy-v0", 2, seed=3, **SHORT)
    dv = dummy(2, seed=3, **SHORT)
    r1, l1 = evaluate_policy(policy, ad, n_eval_episodes=4, return_episode_rewards=True)
    r2, l2 = evaluate_policy(policy, dv, n_eval_episodes=4, return_episode_rewards=True)
    assert l1 == l2 and np.allclose(r1, r2, atol=2e-6)


def test_make_vec_env_takes_env_kwargs_like_sb3():
    from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env

    a = make_vec_env("TetherDeploy-v0", 2, seed=4, env_kwargs=SHORT)  # SB3's spelling
    b = make_vec_env("TetherDeploy-v0", 2, seed=4, **SHORT)  # and the keyword form
    c = sb3_make_vec_env("TetherDeploy-v0", 2, seed=4, env_kwargs=SHORT)
    assert a.params == b.params and a.params.max_time_min == 2.0 and a.params.randomize["l_km"] == 0.2
    oa = a.reset()
    np.testing.assert_array_equal(oa, b.reset())
    np.testing.assert_allclose(oa, c.reset(), rtol=0, atol=1e-7)
    assert make_vec_env("TetherRetrieve-v0", 1, env_kwargs={}).params.scenario == "retrieve"
    with pytest.raises(ValueError, match="not both"):
        make_vec_env("TetherDeploy-v0", 2, env_kwargs={"l0_km": 2.0}, max_time_min=2.0)
    with pytest.raises(ValueError, match="env_kwargs must be a dict"):
        make_vec_env("TetherDeploy-v0", 2, env_kwargs=[("l0_km", 2.0)])
    with pytest.raises(ValueError, match="wrapper_class"):
        make_vec_env("TetherDeploy-v0", 2, wrapper_class=Monitor)
    with pytest.raises(ValueError, match="l0_km"):
        make_vec_env("TetherDeploy-v0", 2, env_kwargs={"l0_km": -1.0})
