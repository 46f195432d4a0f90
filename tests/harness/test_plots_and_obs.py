"""Every policy's line is visible in the figures; nothing assumes a 9-entry observation."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.action_map import ResidualMixer
from agents.evaluation.rollout import HISTORY_KEYS, EvalResult
from agents.harness.plots import ground_tracks, policy_styles, time_histories
from agents.learned import LearnedPolicy
from agents.loading import load_policy
from tether_env.envs.core import OBS_DIM, make_params

ROOT = Path(__file__).resolve().parents[2]


def _identical_results(names):
    t = np.linspace(0, 10, 101)
    h = {k: list(np.sin(t + j)) for j, k in enumerate(HISTORY_KEYS)}
    h["t_min"] = list(t)
    return {n: EvalResult([], dict(h)) for n in names}  # the same curve for every policy


def test_coinciding_curves_stay_distinguishable(tmp_path):
    names = ["mission_function", "ppo", "length_rate"]
    st = policy_styles(names)
    looks = {(s["color"], str(s["ls"]), s["marker"]) for s in st.values()}
    assert len(looks) == 3
    widths = [st[n]["lw"] for n in names]
    assert widths == sorted(widths, reverse=True)  # the widest is drawn first, underneath
    fig = time_histories(_identical_results(names), tmp_path / "t.png", "x")
    for ax in fig.axes:
        lines = [ln for ln in ax.get_lines() if ln.get_label() in names]
        assert len({(ln.get_linestyle(), ln.get_marker(), ln.get_color()) for ln in lines}) == 3
        z = [ln.get_zorder() for ln in lines]
        assert z == sorted(z) and len(set(z)) == 3
    fig = ground_tracks(_identical_results(names), tmp_path / "g.png", "x")
    assert len(fig.axes) == 2  # world map + offset-from-host panel
    assert (tmp_path / "g.png").stat().st_size > 0


class _Echo:
    """A stand-in SB3 model: action = first input entry."""

    def __init__(self, n_in):
        from gymnasium import spaces

        self.observation_space = spaces.Box(-1, 1, (n_in,), np.float32)
        self.seen = None

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.seen = obs
        return obs[:, :1], state


def _env_obs(env_id: str, n: int, seed: int = 0, **kw) -> np.ndarray:
    """``n`` real observations (OBS_DIM entries) of one env, a few steps into an episode."""
    env = gym.make(env_id, **kw)
    obs, _ = env.reset(seed=seed)
    rows = []
    for _ in range(n):
        obs, *_ = env.step(np.array([0.0], np.float32))
        rows.append(obs)
    env.close()
    return np.stack(rows)


def test_longer_observations_are_cut_for_the_network_only():
    """A model trained on 9 entries gets the env's first 9 plus the features of the full
    observation; the base law and the tension range read the full observation."""
    p = make_params("retrieve")
    mixer = ResidualMixer(p, 0.2, "residual", features=True, base="length_rate")
    model = _Echo(9 + mixer.N_FEATURES)
    pol = LearnedPolicy(model, None, residual=mixer, obs_dim=9)
    obs = _env_obs("TetherRetrieve-v0", 3)
    assert obs.shape == (3, OBS_DIM) and OBS_DIM > 9
    a, _ = pol.predict(obs)
    assert model.seen.shape == (3, 11)
    np.testing.assert_array_equal(model.seen[:, :9], obs[:, :9])
    np.testing.assert_array_equal(model.seen[:, 9:], mixer.feature_columns(obs))
    np.testing.assert_array_equal(a, mixer.combine(obs, obs[:, :1]))  # _Echo acts with entry 0
    a1, _ = pol.predict(obs[1])
    np.testing.assert_array_equal(a1, a[1])
    with pytest.raises(ValueError, match="at least 9"):
        pol.predict(obs[:, :5])
    with pytest.raises(ValueError, match="last dimension 11"):  # the base law needs the whole observation
        pol.predict(obs[:, :9])


def test_shipped_models_know_their_observation_length():
    from tether_env.envs.core import OBS_DIM

    # The shipped models were trained on the 11-entry observation (ln l0, ln lm included).
    assert load_policy(ROOT / "agents" / "pretrained" / "ppo_TetherDeploy-v0").obs_dim == OBS_DIM
    assert load_policy(ROOT / "agents" / "pretrained" / "ppo_TetherRetrieve-v0").obs_dim == OBS_DIM
