"""ResidualMixer on per-row missions, and the residual bases (mission_function, length_rate, rate_tracking)."""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
import types

import gymnasium as gym
import numpy as np
import pytest

import tether_env  # noqa: F401
from agents.action_map import ResidualMixer, base_law
from agents.learned import LearnedPolicy
from agents.mission_function import TensionLawPolicy, find_task_params
from agents.rate_tracking import tuned_law_record
from tether_env.envs.core import make_params

RANGES = {
    "TetherDeploy-v0": ("deploy", dict(l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0))),
    "TetherRetrieve-v0": ("retrieve", dict(l0_range_km=(20.0, 150.0), lm_range_km=(0.5, 5.0))),
}


def _mission_obs(env_id: str, n: int = 5, steps: int = 3):
    """Observations of ``n`` envs of one vector env, each flying its own drawn mission, and the missions."""
    _, kw = RANGES[env_id]
    venv = gym.make_vec(env_id, num_envs=n, **kw)
    obs, _ = venv.reset(seed=7)
    for _ in range(steps):
        obs, _, _, _, info = venv.step(np.zeros((n, 1), np.float32))
    missions = [(m.l0_km, m.lm_km) for m in venv.unwrapped.mission_params]
    venv.close()
    assert len(set(missions)) == n
    return obs, missions


@pytest.mark.parametrize("env_id", sorted(RANGES))
@pytest.mark.parametrize("mode, base, features", [
    ("residual", "mission_function", True), ("residual", "length_rate", False), ("equilibrium", "mission_function", True),
    ("plain", "mission_function", True),
])
def test_mixer_reads_each_rows_mission(env_id, mode, base, features):
    """A batch of rows of different missions maps each row as a mixer built for that mission alone."""
    scenario, kw = RANGES[env_id]
    obs, missions = _mission_obs(env_id)
    fam = make_params(scenario, **kw)
    mixer = ResidualMixer(fam, 0.3, mode, features, base)
    a = np.linspace(-0.9, 0.9, len(obs)).astype(np.float32)[:, None]
    batch_act = mixer.combine(obs, a)
    batch_feat = mixer.augment(obs)
    assert batch_act.shape == (len(obs), 1) and np.isfinite(batch_act).all()
    for i, (l0, lm) in enumerate(missions):
        # Row alone on the family: the same float32 mission entries, the same numbers.
        np.testing.assert_array_equal(mixer.combine(obs[i], a[i]), batch_act[i])
        np.testing.assert_array_equal(mixer.augment(obs[i]), batch_feat[i])
        # A mixer made for this one mission (its exact lengths; the observation carries ln l as float32).
        own = ResidualMixer(make_params(scenario, l0_km=l0, lm_km=lm), 0.3, mode, features, base)
        np.testing.assert_allclose(own.combine(obs[i:i + 1], a[i:i + 1]), batch_act[i:i + 1], rtol=2e-5, atol=2e-6)
        np.testing.assert_allclose(own.augment(obs[i:i + 1]), batch_feat[i:i + 1], rtol=2e-5, atol=2e-6)


def test_mixer_uses_the_rows_tension_range():
    """Mapping the law's tension with the nominal mission's range (what a mixer that ignores the
    row's mission does) gives other actions than the row's own range, which the mixer uses."""
    from tether_env.envs.core import tension_hat_to_action

    scenario, kw = RANGES["TetherDeploy-v0"]
    obs, missions = _mission_obs("TetherDeploy-v0", n=4)
    fam = make_params(scenario, **kw)
    mixer = ResidualMixer(fam, 0.5, "residual", base="length_rate")  # unsaturated on some rows here
    a = np.full((len(obs), 1), 0.5)
    got = mixer.combine(obs, a)[:, 0]
    t_hat = mixer.base.tension_hat(obs) + 0.5 * 3.0 * obs[:, 0].astype(np.float64) * fam.lam_ref * 0.5
    nominal = tension_hat_to_action(t_hat, fam)
    assert np.abs(got - nominal).max() > 1e-3
    for i, (l0, lm) in enumerate(missions):
        own = make_params(scenario, l0_km=l0, lm_km=lm)
        t_i = mixer.base.tension_hat(obs[i]) + 0.5 * 3.0 * float(obs[i, 0]) * own.lam_ref * 0.5
        assert got[i] == pytest.approx(float(tension_hat_to_action(t_i, own)), rel=1e-5, abs=1e-6)


def test_learned_policy_on_a_batch_of_missions():
    """LearnedPolicy with a residual map acts on rows of different missions like per-row calls."""
    class Zero:
        observation_space = gym.spaces.Box(-1, 1, (11 + 2,), np.float32)

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.full((len(obs), 1), 0.25, np.float32), state

    scenario, kw = RANGES["TetherRetrieve-v0"]
    obs, _ = _mission_obs("TetherRetrieve-v0", n=4)
    fam = make_params(scenario, **kw)
    pol = LearnedPolicy(Zero(), None, residual=ResidualMixer(fam, 0.2, "residual", True, "length_rate"), obs_dim=11)
    a, _ = pol.predict(obs)
    for i in range(len(obs)):
        np.testing.assert_array_equal(pol.predict(obs[i])[0], a[i])


def test_unknown_base_is_refused():
    with pytest.raises(ValueError, match="residual_base must be one of .*rate_tracking"):
        ResidualMixer(make_params("deploy"), 0.1, "residual", base="pid")


class _FakeRateTracking(TensionLawPolicy):
    """A stand-in for agents.rate_tracking.RateTrackingPolicy: T_hat = 3 Lambda + (Lambda' - 0.1 Lambda)."""

    def __init__(self, env):
        self.params = find_task_params(env)

    def law(self, state, mission):
        return 3.0 * state[0] + (state[1] - 0.1 * state[0])


def test_rate_tracking_base_is_imported_by_name(monkeypatch):
    """residual_base: rate_tracking builds agents.rate_tracking.RateTrackingPolicy(params), lazily."""
    fake = types.ModuleType("agents.rate_tracking")
    fake.RateTrackingPolicy = _FakeRateTracking
    monkeypatch.setitem(sys.modules, "agents.rate_tracking", fake)
    p = make_params("retrieve")
    mixer = ResidualMixer.from_config(p, {"residual_scale": 0.2, "residual_base": "rate_tracking"})
    assert isinstance(mixer.base, _FakeRateTracking) and mixer.base_name == "rate_tracking"
    obs, _ = gym.make("TetherRetrieve-v0").reset(seed=0)
    a = mixer.combine(obs[None], np.zeros((1, 1)))
    np.testing.assert_array_equal(a, mixer.base.predict(obs[None])[0])  # zero residual: the base's action


def test_rate_tracking_base_missing_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "agents.rate_tracking", None)  # import fails as if absent
    with pytest.raises((ValueError, ImportError), match="rate_tracking"):
        base_law("rate_tracking", make_params("deploy"))


@pytest.mark.skipif(importlib.util.find_spec("agents.rate_tracking") is None, reason="agents.rate_tracking not on this branch")
@pytest.mark.parametrize("env_id", sorted(RANGES))
def test_rate_tracking_base_real(env_id):
    scenario, kw = RANGES[env_id]
    obs, _ = _mission_obs(env_id, n=3)
    mixer = ResidualMixer(make_params(scenario, **kw), 0.2, "residual", True, "rate_tracking")
    from agents.rate_tracking import RateTrackingPolicy

    assert isinstance(mixer.base, RateTrackingPolicy)
    np.testing.assert_array_equal(mixer.combine(obs, np.zeros((3, 1))), mixer.base.predict(obs)[0])


def test_law_units_let_the_residual_cut_full_braking():
    # At the deployment's start the law asks for far more than the ceiling: a 3-Lambda residual cannot
    # lower the applied tension, a residual in units of the law's applied tension can. (Short missions
    # from below 2 km: the schedule's entry from 2 km coasts at first, and a long mission's hold
    # curve lets the burst run.)
    import gymnasium as gym

    from agents.action_map import ResidualMixer

    env = gym.make_vec("TetherDeploy-v0", num_envs=3, l0_range_km=(0.5, 1.9), lm_range_km=(20.0, 40.0))
    obs, _ = env.reset(seed=0)
    eq = ResidualMixer(env, 0.8, "residual", False, "rate_tracking", "equilibrium")
    law = ResidualMixer(env, 0.8, "residual", False, "rate_tracking", "law")
    cut = -np.ones(3)
    assert (eq.combine(obs, cut) == 1.0).all() and (law.combine(obs, np.zeros(3)) == 1.0).all()
    np.testing.assert_allclose(law.combine(obs, cut)[:, 0], -0.6, atol=1e-6)  # 0.2 of the ceiling
    with pytest.raises(ValueError, match="residual_units"):
        ResidualMixer(env, 0.8, "residual", False, "rate_tracking", "newtons")


@pytest.mark.parametrize("env_id", sorted(RANGES))
def test_residual_finish_hands_the_finish_to_the_law(env_id):
    """With residual_finish = g the residual is off, row by row, once l is within g of lm or past it
    (retrieving l < g lm, deploying l > lm / g); elsewhere it acts as without the gate."""
    from tether_env.envs.core import mission_params_from_obs

    scenario, kw = RANGES[env_id]
    env = gym.make_vec(env_id, num_envs=6, **kw)
    obs, _ = env.reset(seed=3)
    params = env.unwrapped.mission_params[0]
    mp = mission_params_from_obs(obs, params)
    retrieving = scenario == "retrieve"
    # Put rows 0-2 in the finish (0.3, 0.9 and 1.4 of lm retrieving; 3.3, 1.1, 0.7 deploying), 3-5 not.
    ratio = np.array([0.3, 0.9, 1.4, 1.6, 3.0, 10.0]) if retrieving else 1.0 / np.array([0.3, 0.9, 1.4, 1.6, 3.0, 10.0])
    obs = obs.copy()
    obs[:, 0] = (ratio * mp.lam_m / mp.lam_ref).astype(np.float32)
    gated = ResidualMixer(params, 0.5, "residual", False, "length_rate", finish=1.5)
    plain = ResidualMixer(params, 0.5, "residual", False, "length_rate")
    push = np.full(6, 0.7)
    law = plain.combine(obs, np.zeros(6))
    np.testing.assert_array_equal(gated.combine(obs, push)[:3], law[:3])
    np.testing.assert_array_equal(gated.combine(obs, push)[3:], plain.combine(obs, push)[3:])
    assert (plain.combine(obs, push)[:3] != law[:3]).all()  # the gate, not a saturated law, made them equal
    env.close()


def test_residual_finish_refuses_bad_values():
    from agents.harness.config import ActionMapConfig, RunConfig, UsageError

    p = make_params("retrieve")
    for bad in (0.5, float("nan"), float("inf"), True, "1.5"):
        with pytest.raises(ValueError, match="residual_finish must be a finite length ratio >= 1"):
            ResidualMixer(p, 0.5, "residual", finish=bad)
        with pytest.raises(UsageError, match="residual_finish must be a finite length ratio >= 1"):
            ActionMapConfig(residual_scale=0.5, residual_finish=bad)
    with pytest.raises(ValueError, match="needs a residual policy"):
        ResidualMixer(p, 0.5, "equilibrium", finish=1.5)
    with pytest.raises(UsageError, match="needs residual_scale"):
        ActionMapConfig(equilibrium_scale=0.5, residual_finish=1.5)
    am = ActionMapConfig(residual_scale=0.5, residual_base="rate_tracking", residual_finish=2)
    assert am.as_flat()["residual_finish"] == 2.0 and "residual_finish" not in ActionMapConfig(residual_scale=0.5).as_flat()
    cfg = RunConfig(algo="ppo", env_id="TetherRetrieve-v0", action_map=am)
    # the run records the tuned law's gains it trains on; the rest of the action map is as given
    assert cfg.action_map.residual_base_gains == tuned_law_record("retrieve")
    assert cfg.action_map == dataclasses.replace(am, residual_base_gains=tuned_law_record("retrieve"))
    assert RunConfig.from_dict(cfg.to_dict()).action_map == cfg.action_map
