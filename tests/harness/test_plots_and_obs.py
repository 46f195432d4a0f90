"""Every policy's line is visible in the figures; nothing assumes a 9-entry observation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.harness.evaluation import EvalResult, HISTORY_KEYS
from agents.harness.plots import ground_tracks, policy_styles, time_histories
from agents.learned import LearnedPolicy, ResidualMixer, load_learned_policy
from tether_env.envs.core import make_params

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


def test_longer_observations_are_cut_to_what_the_model_knows():
    p = make_params("retrieve")
    mixer = ResidualMixer(p, 0.2, "residual", features=True, base="length_rate")
    model = _Echo(9 + mixer.N_FEATURES)
    pol = LearnedPolicy(model, None, residual=mixer, obs_dim=9)
    obs9 = np.random.default_rng(0).uniform(0.1, 0.5, (3, 9)).astype(np.float32)
    obs11 = np.concatenate([obs9, np.ones((3, 2), np.float32)], axis=1)  # an env with two more entries
    a9, _ = pol.predict(obs9)
    a11, _ = pol.predict(obs11)
    np.testing.assert_array_equal(a9, a11)
    assert model.seen.shape == (3, 11)
    with pytest.raises(ValueError, match="at least 9"):
        pol.predict(obs9[:, :5])


def test_shipped_models_know_their_observation_length():
    assert load_learned_policy(ROOT / "models" / "ppo_TetherDeploy-v0").obs_dim == 9
    assert load_learned_policy(ROOT / "models" / "ppo_TetherRetrieve-v0").obs_dim == 9
