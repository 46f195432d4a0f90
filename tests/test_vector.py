"""TetherVectorEnv: make_vec, NEXT_STEP autoreset, equivalence with N single envs, infos, bad input."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode

import tether_env  # noqa: F401  (registers the envs)
from agents import MissionFunctionPolicy
from agents.mission_function import find_task_params
from tether_env.envs.tether_vector import INFO_KEYS, TetherVectorEnv

RANDOMIZE = {
    "l_km": 0.2, "ldot_km_per_min": 1.0, "theta_deg": 5.0, "thetadot_deg_per_min": 5.0,
    "phi_deg": 5.0, "phidot_deg_per_min": 20.0,
}
SHORT = dict(max_time_min=2.0, randomize=RANDOMIZE)  # 20-step episodes: many autoresets


def sync_env(n, env_id="TetherDeploy-v0", **kw):
    return gym.vector.SyncVectorEnv([lambda: gym.make(env_id, **kw) for _ in range(n)])


def assert_infos_close(vi, si, atol=1e-9):
    assert set(vi) == set(si)
    for k in si:
        x, y = vi[k], si[k]
        if k.startswith("_"):
            assert x.dtype == np.bool_ and np.array_equal(x, y), k
        elif y.dtype == object:
            assert x.dtype == object and list(x) == list(y), (k, x, y)
        else:
            assert x.dtype == y.dtype, (k, x.dtype, y.dtype)
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=atol, err_msg=k)


def run_pair(venv, senv, actions, seed):
    """Step both with the same actions; compare everything; return the reasons seen."""
    o1, i1 = venv.reset(seed=seed)
    o2, i2 = senv.reset(seed=seed)
    np.testing.assert_allclose(o1, o2, rtol=0, atol=1e-10)
    assert_infos_close(i1, i2)
    reasons = set()
    for a in actions:
        o1, r1, te1, tr1, i1 = venv.step(a)
        o2, r2, te2, tr2, i2 = senv.step(a)
        assert o1.dtype == np.float32 and np.isfinite(o1).all()
        np.testing.assert_allclose(o1, o2, rtol=0, atol=1e-6)  # float32 observations
        np.testing.assert_allclose(r1, r2, rtol=0, atol=1e-10)
        assert np.array_equal(te1, te2) and np.array_equal(tr1, tr2)
        assert_infos_close(i1, i2)
        states = np.array([e.unwrapped.state for e in senv.envs]).T
        np.testing.assert_allclose(venv.batch.state, states, rtol=1e-10, atol=1e-12)
        reasons |= set(i1["termination_reason"][te1 | tr1])
    return reasons


def test_make_vec_returns_vector_env():
    env = gym.make_vec("TetherDeploy-v0", num_envs=3)
    assert isinstance(env, TetherVectorEnv)
    assert env.num_envs == 3 and env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert env.max_episode_steps is None and env.params.scenario == "deploy"
    assert env.observation_space.shape == (3, 11) and env.action_space.shape == (3, 1)
    assert env.single_observation_space == gym.make("TetherDeploy-v0").observation_space
    assert env.spec.id == "TetherDeploy-v0"
    assert find_task_params(env) is env.tether_params
    ret = gym.make_vec("TetherRetrieve-v0", num_envs=2, lm_km=2.0, max_episode_steps=None)
    assert ret.params.scenario == "retrieve" and ret.params.lm_km == 2.0 and ret.max_episode_steps is None
    with pytest.raises(ValueError, match="num_envs"):
        TetherVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="l0_km"):
        gym.make_vec("TetherDeploy-v0", num_envs=2, l0_km=-1.0)
    with pytest.raises(ValueError, match="max_episode_steps"):
        TetherVectorEnv(num_envs=2, max_episode_steps=0)


def test_vector_api_checks():
    """The checks Gymnasium applies to envs, in their vector form."""
    env = gym.make_vec("TetherDeploy-v0", num_envs=4, **SHORT)
    obs, info = env.reset(seed=7)
    assert env.observation_space.contains(obs)
    # reset determinism (seed) and that seed=None continues rather than reseeds
    obs2, info2 = env.reset(seed=7)
    assert data_equivalence(obs, obs2, exact=True) and data_equivalence(info, info2, exact=True)
    obs3, _ = env.reset()
    assert not np.array_equal(obs3, obs)
    env.action_space.seed(0)
    for _ in range(60):
        a = env.action_space.sample()
        out = env.step(a)
        obs, rew, term, trunc, info = out
        assert env.observation_space.contains(obs)
        assert rew.shape == (4,) and rew.dtype == np.float64
        assert term.dtype == np.bool_ and trunc.dtype == np.bool_
        # returned data are not the env's buffers
        obs[:] = 0.0
        assert not np.array_equal(env.batch.obs, obs)
    # the Gymnasium vector wrappers accept it
    wrapped = gym.wrappers.vector.RecordEpisodeStatistics(gym.make_vec("TetherDeploy-v0", num_envs=2, **SHORT))
    wrapped.reset(seed=0)
    for _ in range(20):
        _, _, term, trunc, info = wrapped.step(np.zeros((2, 1), np.float32))
    assert trunc.all() and "episode" in info and info["_episode"].all() and (info["episode"]["l"] == 20).all()


def test_equivalence_with_single_envs_through_resets():
    n = 5
    venv = gym.make_vec("TetherDeploy-v0", num_envs=n, **SHORT)
    senv = sync_env(n, **SHORT)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.3, 1.3, size=(150, n, 1)).astype(np.float32)  # some clipped
    reasons = run_pair(venv, senv, actions, seed=11)
    assert "time_limit" in reasons
    # reset(seed=None) after a seeded run continues each env's generator like the single envs
    run_pair(venv, senv, actions[:30], seed=None)


@pytest.mark.parametrize("env_id", ["TetherDeploy-v0", "TetherRetrieve-v0"])
def test_equivalence_with_failures(env_id):
    # constant actions: full tension collapses/fails, zero tension overruns, 0 goes non-finite
    n = 4
    venv = gym.make_vec(env_id, num_envs=n, randomize={"l_km": 0.05})
    senv = sync_env(n, env_id, randomize={"l_km": 0.05})
    a = np.array([[-1.0], [0.0], [1.0], [-0.6]], dtype=np.float32)
    reasons = run_pair(venv, senv, [a] * 700, seed=3)
    failures = reasons & {"collapse", "overrun", "phi_limit", "non_finite"}
    assert len(failures) >= (2 if env_id == "TetherDeploy-v0" else 1), reasons


def test_next_step_autoreset_semantics():
    n = 3
    env = gym.make_vec("TetherDeploy-v0", num_envs=n, max_time_min=1.0, randomize=RANDOMIZE)
    env.reset(seed=1)
    a = np.zeros((n, 1), np.float32)
    for _ in range(9):
        _, _, term, trunc, _ = env.step(a)
        assert not (term | trunc).any()
    obs, rew, term, trunc, info = env.step(a)  # step 10: the time limit
    assert trunc.all() and not term.any() and (info["termination_reason"] == "time_limit").all()
    final_t = info["t_min"].copy()
    obs, rew, term, trunc, info = env.step(np.full((n, 1), 5.0))  # ignored: these envs reset
    assert (rew == 0.0).all() and not term.any() and not trunc.any()
    assert (info["t_min"] == 0.0).all() and (info["tension_N"] == 0.0).all() and (obs[:, 8] == 0.0).all()
    assert np.allclose(final_t, 1.0)
    # the reset obs is what a single env gives at its second reset with the same seed
    single = gym.make("TetherDeploy-v0", max_time_min=1.0, randomize=RANDOMIZE)
    single.reset(seed=1 + 2)
    o_single, _ = single.reset()
    np.testing.assert_allclose(obs[2], o_single, atol=1e-7)
    obs, rew, term, trunc, info = env.step(a)
    assert (info["t_min"] > 0.0).all()


def test_infos_and_masks():
    env = gym.make_vec("TetherDeploy-v0", num_envs=4)
    _, info = env.reset(seed=0)
    assert set(info) == set(INFO_KEYS) | {"_" + k for k in INFO_KEYS}
    for k in INFO_KEYS:
        assert info[k].shape == (4,) and info["_" + k].dtype == np.bool_ and info["_" + k].all()
    assert info["termination_reason"].dtype == object and list(info["termination_reason"]) == [""] * 4
    assert info["is_success"].dtype == np.bool_
    _, _, _, _, info = env.step(np.zeros((4, 1)))
    assert np.isfinite(info["sub_lat_deg"]).all() and (np.abs(info["host_lat_deg"]) <= 28.6).all()
    assert (info["tension_N"] > 0).all() and np.allclose(info["l_km"], info["l_km"][0])
    # partial reset: only the masked envs restart; masks mark them
    mask = np.array([True, False, True, False])
    _, info = env.reset(seed=5, options={"reset_mask": mask})
    assert np.array_equal(info["_t_min"], mask) and (info["t_min"][mask] == 0).all()
    assert (info["t_min"][~mask] > 0).all()
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.zeros(4, bool)})


def test_reset_options_and_seeds():
    env = gym.make_vec("TetherDeploy-v0", num_envs=3, randomize=RANDOMIZE)
    o_a, _ = env.reset(seed=[4, 5, 6])
    o_b, _ = env.reset(seed=4)
    np.testing.assert_array_equal(o_a, o_b)
    o, info = env.reset(seed=0, options={"randomize": {"l_km": 0.0, "ldot_km_per_min": 0.0, "theta_deg": 0.0,
                                                      "thetadot_deg_per_min": 0.0, "phi_deg": 0.0,
                                                      "phidot_deg_per_min": 0.0}})
    assert np.allclose(info["l_km"], 1.0)
    with pytest.raises(ValueError, match="randomize"):
        env.reset(options={"randomize": {"bogus": 1.0}})
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=[1, 2])


@pytest.mark.parametrize(
    "bad", [np.full((3, 1), np.nan), np.array([[0.0], [np.inf], [0.0]]), np.zeros((3, 2)), np.zeros(4),
            np.zeros((1, 3)), "a", None],
)
def test_bad_actions_raise(bad):
    env = gym.make_vec("TetherDeploy-v0", num_envs=3)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        env.step(bad)


def test_actions_clipped_and_flat_shape_ok():
    e1 = gym.make_vec("TetherDeploy-v0", num_envs=2)
    e2 = gym.make_vec("TetherDeploy-v0", num_envs=2)
    e1.reset(seed=0)
    e2.reset(seed=0)
    o1, r1, *_ = e1.step(np.array([[7.0], [-3.0]]))
    o2, r2, *_ = e2.step(np.array([1.0, -1.0], dtype=np.float32))
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        gym.make_vec("TetherDeploy-v0", num_envs=2).step(np.zeros((2, 1)))


def test_baseline_policy_batched_succeeds():
    env = gym.make_vec("TetherDeploy-v0", num_envs=3, randomize={"l_km": 0.1})
    policy = MissionFunctionPolicy(env)
    obs, _ = env.reset(seed=0)
    ended = np.zeros(3, bool)
    reasons = np.empty(3, dtype=object)
    for _ in range(2000):
        a, _ = policy.predict(obs)
        obs, _, term, trunc, info = env.step(a)
        new = (term | trunc) & ~ended
        reasons[new] = info["termination_reason"][new]
        ended |= term | trunc
        if ended.all():
            break
    assert list(reasons) == ["success"] * 3


def test_render_rgb_array():
    env = gym.make_vec("TetherDeploy-v0", num_envs=2, render_mode="rgb_array")
    env.reset(seed=0)
    frames = env.render()
    assert len(frames) == 2 and frames[0].ndim == 3 and frames[0].shape[2] == 3
    env.close()
    assert math.isfinite(float(frames[1].mean()))


def test_the_batch_of_missions_follows_the_resets_and_the_row_subsets():
    """TetherBatch updates its MissionBatch once per reset (the envs' own TaskParams, gathered) and
    takes a subset of rows once per set of rows; both follow the missions through autoresets."""
    from tether_env.envs import core
    from tether_env.envs.tether_vector import TetherBatch

    ranges = dict(l0_range_km=(20.0, 150.0), lm_range_km=(0.5, 5.0))
    venv = gym.make_vec("TetherRetrieve-v0", num_envs=6, max_time_min=1.0, **ranges)
    b = venv.unwrapped.batch
    venv.reset(seed=2)
    fam = venv.tether_params

    def check():
        want = core.MissionBatch(fam, b.mission_list)
        for k in core.MISSION_FIELDS:
            np.testing.assert_array_equal(getattr(b.mp, k), getattr(want, k), err_msg=k)
        # ... which is the vectorized build of the same lengths, bit for bit
        vec = core.MissionBatch.from_lengths(fam, want.l0_km, want.lm_km)
        for k in core.MISSION_FIELDS:
            np.testing.assert_array_equal(getattr(vec, k), getattr(want, k), err_msg=k)

    check()
    idx = np.array([1, 4])
    sub = b._params(idx)
    assert b._params(idx.copy()) is sub  # the same rows: the same taken batch
    np.testing.assert_array_equal(sub.lam_m, b.mp.lam_m[idx])
    for _ in range(12):  # 10-step episodes: every env autoresets to a new mission
        venv.step(np.zeros((6, 1)))
    check()
    again = b._params(idx)
    assert again is not sub and np.array_equal(again.lam_m, b.mp.lam_m[idx])
    assert not np.array_equal(again.lam_m, sub.lam_m)
    # a batch whose envs all fly the family's own mission keeps its scalar TaskParams
    paper = TetherBatch(core.make_params("retrieve"), 3)
    paper.seed_envs([0, 1, 2], [0, 1, 2])
    paper.reset_envs(np.arange(3))
    assert isinstance(paper.mp, core.TaskParams) and paper._params(np.array([0, 2])) is paper.mp


@pytest.mark.parametrize("env_id", ["TetherDeploy-v0", "TetherRetrieve-v0"])
def test_a_batch_maps_float32_actions_as_the_env_does_on_one_mission_or_many(env_id):
    """TetherBatch.step maps its actions in float64 as TetherEnv.step does, both on the family's own
    scalar mission and on a MissionBatch: float32 actions give the single env's states bit for bit."""
    from tether_env.envs import core
    from tether_env.envs.tether_vector import TetherBatch

    sc = "deploy" if env_id == "TetherDeploy-v0" else "retrieve"
    p = core.make_params(sc, randomize=RANDOMIZE)
    rng = np.random.default_rng(3)
    actions = rng.uniform(-1, 1, (25, 3)).astype(np.float32)
    other = {"l0_km": p.l0_km * 1.5, "lm_km": p.lm_km}
    for missions in (None, [None, other, None]):
        b = TetherBatch(p, 3)
        b.seed_envs([0, 1, 2], [10, 11, 12])
        b.reset_envs(np.arange(3), missions=missions)
        assert isinstance(b.mp, core.TaskParams) == (missions is None)
        envs = [gym.make(env_id, randomize=RANDOMIZE) for _ in range(3)]
        for i, env in enumerate(envs):
            env.reset(seed=10 + i, options={"mission": (missions or [None] * 3)[i]} if missions and missions[i] else None)
        for a in actions:
            b.step(a)
            for i, env in enumerate(envs):
                env.step(a[i:i + 1])
                np.testing.assert_array_equal(b.state[:, i], env.unwrapped.state, err_msg=f"env {i}")
