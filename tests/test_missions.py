"""The reward's closed form, episode length through make/make_vec/SB3, missions as a
distribution, start widths and observation bounds checked at construction, policies per row."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding

import tether_env  # noqa: F401  (registers the envs)
from agents import LengthRatePolicy, MissionFunctionPolicy
from tether_env.envs import core
from tether_env.envs.tether_vector import INFO_KEYS

DEPLOY_RANGES = dict(l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0))
RETRIEVE_RANGES = dict(l0_range_km=(20.0, 150.0), lm_range_km=(0.5, 5.0))


def episode(env, policy, seed=0, options=None):
    obs, info = env.reset(seed=seed, options=options)
    s0 = env.unwrapped.state
    rewards, n = [], 0
    while True:
        obs, r, term, trunc, info = env.step(policy.predict(obs)[0])
        rewards.append(r)
        n += 1
        if term or trunc:
            return s0, rewards, info, n, term, trunc


# -- A. the reward -------------------------------------------------------------------------------
def test_faster_success_gets_higher_return_and_closed_form():
    """Two real successful deployments from the same start: the faster one has the higher return,
    and each return is -Phi(s0) - c t_end + success_bonus exactly (Phi of a terminal state is 0)."""
    env = gym.make("TetherDeploy-v0")
    p = env.unwrapped.params
    runs = []
    for pol in (MissionFunctionPolicy(env), LengthRatePolicy(env)):  # measured: 124.8 and 192.6 min
        s0, rewards, info, n, term, _ = episode(env, pol)
        assert term and info["termination_reason"] == "success"
        closed = -core.potential(s0, p) - p.time_cost_per_min * info["t_min"] + p.success_bonus
        assert sum(rewards) == pytest.approx(closed, rel=1e-12, abs=1e-12)
        runs.append((info["t_min"], sum(rewards)))
    (t_fast, r_fast), (t_slow, r_slow) = sorted(runs)
    assert t_fast < t_slow and r_fast > r_slow
    # The whole difference is the time cost: no terminal-potential term rewards the box's centre.
    assert r_fast - r_slow == pytest.approx(p.time_cost_per_min * (t_slow - t_fast), rel=1e-9)


def test_m_r_at_the_deployment_start():
    """The docstring's figure: M_r(s0) = 28.49 (the paper's M is 2523 there)."""
    p = core.make_params("deploy")
    s0 = p.initial_state()
    assert p.m_tol * math.expm1(-core.potential(s0, p)) == pytest.approx(28.49, abs=0.005)


# -- B. episode length follows the kwargs on every path ----------------------------------------
# The registration once fixed 2000 steps: the long cases were cut at 2000 with no termination reason.
# Paths: (make, make_vec, SB3); the batched paths run the shorter long cases (cost).
@pytest.mark.parametrize("kw, steps, paths", [
    (dict(control_interval_min=0.05), 4000, (1, 0, 0)),
    (dict(max_time_min=300.0), 3000, (1, 0, 0)),
    (dict(control_interval_min=0.05, max_time_min=105.0), 2100, (0, 1, 1)),
    (dict(max_time_min=210.0), 2100, (1, 1, 1)),
    (dict(max_time_min=1.0), 10, (1, 1, 1)),
])
def test_episode_length_follows_kwargs_make_make_vec_sb3(kw, steps, paths):
    from tether_env import mission
    from tether_env.sb3 import make_vec_env

    kw = dict(kw, hold_min=1e4)  # no success: the baseline law holds the box until the time limit
    p = core.make_params("deploy", **kw)
    assert p.max_steps == steps

    def law(state):  # the baseline's law on the true state (cheaper than predict on observations)
        return core.tension_hat_to_action(mission.tension_law_batch(state, p.lam_m, p.gains), p)

    if paths[0]:
        env = gym.make("TetherDeploy-v0", **kw)
        env.reset(seed=0)
        for n in range(1, 10 * steps):
            *_, term, trunc, info = env.step(np.array([law(env.unwrapped.state)]))
            if term or trunc:
                break
        assert (n, term, trunc, info["termination_reason"]) == (steps, False, True, "time_limit")
    if paths[1]:
        venv = gym.make_vec("TetherDeploy-v0", num_envs=2, **kw)
        venv.reset(seed=0)
        for i in range(1, steps + 1):
            _, _, term, trunc, info = venv.step(law(venv.batch.state))
            if i < steps:
                assert not (term | trunc).any(), i
        assert trunc.all() and not term.any() and list(info["termination_reason"]) == ["time_limit"] * 2
    if paths[2]:
        sb = make_vec_env("TetherDeploy-v0", n_envs=2, seed=0, **kw)
        sb.reset()
        for i in range(1, steps + 1):
            _, _, done, infos = sb.step(law(sb.batch.state)[:, None])
            if i < steps:
                assert not done.any(), i
        assert done.all() and all(x["episode"]["l"] == steps and x["TimeLimit.truncated"] for x in infos)


# -- C. missions ---------------------------------------------------------------------------------
def test_default_is_the_paper_mission():
    env = gym.make("TetherDeploy-v0")
    obs, info = env.reset(seed=0)
    assert core.OBS_NAMES[-2:] == ("ln_l0_km", "ln_lm_km") and obs.shape == (11,)
    assert obs[9] == np.float32(math.log(1.0)) and obs[10] == np.float32(math.log(100.0))
    assert info["l0_km"] == 1.0 and info["lm_km"] == 100.0
    assert env.unwrapped.mission_params is env.unwrapped.params  # no range: the family is the mission
    p = env.unwrapped.params
    assert (p.length_tol_km, p.ldot_tol_km_per_min, p.l_min_km, p.l_max_km) == (2.0, 0.1, 0.1, 150.0)
    assert p.tension_max_N == pytest.approx(207.968, abs=1e-3)
    r = core.make_params("retrieve")
    assert (r.length_tol_km, r.ldot_tol_km_per_min, r.l_min_km, r.l_max_km) == (0.5, 0.1, 0.1, 150.0)


def test_draws_are_log_uniform_in_a_fixed_order():
    env = gym.make("TetherDeploy-v0", **DEPLOY_RANGES, randomize={"theta_deg": 2.0})
    l0s, lms = [], []
    for seed in range(300):
        obs, info = env.reset(seed=seed)
        rng, _ = seeding.np_random(seed)
        u = rng.random(2)  # first the mission, then the 6 perturbations
        l0 = 0.5 * math.exp(u[0] * math.log(10.0))
        lm = 20.0 * math.exp(u[1] * math.log(7.5))
        theta = rng.uniform(-1.0, 1.0, size=6)[2] * 2.0
        assert info["l0_km"] == pytest.approx(l0, rel=1e-15) and info["lm_km"] == pytest.approx(lm, rel=1e-15)
        assert info["theta_deg"] == pytest.approx(theta, rel=1e-12)
        assert obs[9] == np.float32(math.log(l0)) and obs[10] == np.float32(math.log(lm))
        mp = env.unwrapped.mission_params
        assert (mp.l0_km, mp.lm_km) == (info["l0_km"], info["lm_km"])
        l0s.append(l0)
        lms.append(lm)
    u0 = np.log(np.array(l0s) / 0.5) / math.log(10.0)
    assert 0.0 <= u0.min() and u0.max() < 1.0 and abs(u0.mean() - 0.5) < 0.06
    assert 20.0 <= min(lms) and max(lms) < 150.0


def test_mission_rule_and_explicit_values():
    env = gym.make("TetherDeploy-v0")
    env.reset(seed=0, options={"mission": {"l0_km": 2.0, "lm_km": 50.0}})
    mp = env.unwrapped.mission_params
    assert (mp.length_tol_km, mp.ldot_tol_km_per_min, mp.l_min_km, mp.l_max_km) == pytest.approx((1.0, 0.05, 0.2, 75.0))
    # The larger of 5 x 3 m Omega^2 max(l0, lm) and the stopping tension m v0^2 / |lm - l0| (here the latter).
    v0_m_s = math.hypot(15.6e3 / 60.0, math.radians(286.0) / 60.0 * 2.0e3)
    assert mp.tension_max_N == pytest.approx(max(15.0 * mp.mass_kg * mp.omega_rad_s**2 * 50e3,
                                                 mp.mass_kg * v0_m_s**2 / 48e3), rel=1e-12)
    assert mp.tension_max_N > 15.0 * mp.mass_kg * mp.omega_rad_s**2 * 50e3
    assert mp.init_physical[1:] == env.unwrapped.params.init_physical[1:]  # the paper's physical rates
    assert core.params_for_mission(env.unwrapped.params, 2.0, 50.0) is mp  # cached
    r = core.params_for_mission(core.make_params("retrieve"), 50.0, 5.0)
    assert (r.length_tol_km, r.ldot_tol_km_per_min, r.l_min_km, r.l_max_km) == pytest.approx((2.5, 0.5, 0.5, 75.0))
    fixed = core.make_params("deploy", length_tol_km=3.0, tension_max_N=500.0, **DEPLOY_RANGES)
    m = core.params_for_mission(fixed, 4.0, 30.0)
    assert (m.length_tol_km, m.tension_max_N, m.l_max_km) == (3.0, 500.0, 45.0)
    with pytest.raises(ValueError, match="mission"):
        env.reset(options={"mission": {"l0": 2.0}})
    with pytest.raises(ValueError, match="must differ"):
        env.reset(options={"mission": {"l0_km": 100.0}})


@pytest.mark.parametrize("kw, match", [
    (dict(l0_range_km=(0.5, 30.0), lm_range_km=(20.0, 150.0)), "must not overlap"),
    (dict(l0_range_km=(5.0, 0.5)), "lo <= hi"),
    (dict(l0_range_km=(0.5,)), "pair"),
    (dict(lm_range_km=(20.0, 1e6)), r"\[0.001, 100000\]"),
    (dict(**DEPLOY_RANGES, randomize={"l_km": 0.45}), r"randomize\['l_km'\].*l_min_km"),
])
def test_bad_mission_ranges(kw, match):
    with pytest.raises(ValueError, match=match):
        gym.make("TetherDeploy-v0", **kw)


@pytest.mark.parametrize("env_id, ranges", [("TetherDeploy-v0", DEPLOY_RANGES), ("TetherRetrieve-v0", RETRIEVE_RANGES)])
def test_vector_and_sb3_match_single_envs_with_missions(env_id, ranges):
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from tests.test_sb3 import compare
    from tests.test_vector import run_pair, sync_env
    from tether_env.sb3 import make_vec_env

    kw = dict(max_time_min=2.0, randomize={"l_km": 0.2, "theta_deg": 5.0}, **ranges)
    n = 4
    actions = np.random.default_rng(0).uniform(-1.2, 1.2, size=(90, n, 1)).astype(np.float32)
    venv = gym.make_vec(env_id, num_envs=n, **kw)
    run_pair(venv, sync_env(n, env_id, **kw), actions, seed=3)
    assert len({m.lm_km for m in venv.mission_params}) == n
    ad = make_vec_env(env_id, n, seed=5, **kw)
    dv = DummyVecEnv([lambda: Monitor(gym.make(env_id, **kw)) for _ in range(n)])
    dv.seed(5)
    assert compare(ad, dv, actions) >= 4 * n
    assert {"l0_km", "lm_km"} <= set(INFO_KEYS)


def test_mission_params_and_state_from_obs_per_row():
    venv = gym.make_vec("TetherRetrieve-v0", num_envs=5, **RETRIEVE_RANGES, randomize={"theta_deg": 5.0})
    fam = venv.tether_params
    obs, _ = venv.reset(seed=0)
    obs, *_ = venv.step(np.zeros((5, 1)))
    mp = core.mission_params_from_obs(obs, fam)
    assert isinstance(mp, core.MissionBatch) and mp.lam_m.shape == (5,)
    truth = venv.mission_params
    for k in ("l0_km", "lm_km", "lam_m", "lam_ref", "tension_max_hat", "tol_lam"):
        np.testing.assert_allclose(getattr(mp, k), [getattr(m, k) for m in truth], rtol=2e-6, err_msg=k)
    assert mp.gains is fam.gains
    np.testing.assert_allclose(core.state_from_obs(obs, fam), venv.batch.state, rtol=1e-5, atol=1e-6)
    one = core.mission_params_from_obs(obs[2], fam)
    assert isinstance(one, core.TaskParams) and one.lm_km == pytest.approx(truth[2].lm_km, rel=2e-6)
    # the family's own mission decodes exactly, to the family itself
    paper = gym.make("TetherRetrieve-v0")
    o, _ = paper.reset(seed=0)
    assert core.mission_params_from_obs(np.stack([o, o]), paper.unwrapped.params) is paper.unwrapped.params


@pytest.mark.parametrize("policy_cls", [MissionFunctionPolicy, LengthRatePolicy])
def test_policies_read_each_rows_mission(policy_cls):
    venv = gym.make_vec("TetherDeploy-v0", num_envs=4, **DEPLOY_RANGES)
    pol = policy_cls(venv)
    obs, _ = venv.reset(seed=1)
    a, _ = pol.predict(obs)
    assert a.shape == (4, 1) and np.isfinite(a).all()
    for i in range(4):
        np.testing.assert_array_equal(pol.predict(obs[i])[0], a[i])  # a row alone gives the same action
        # ... and it is the law of that env's own mission
        exact = policy_cls(venv.mission_params[i])
        assert pol.predict(obs[i])[0][0] == pytest.approx(exact.predict(obs[i])[0][0], abs=1e-5)


def test_classical_laws_fly_other_missions():
    """Measured: the baseline deploys 0.5 -> 150 km in 152.9 min; LengthRatePolicy retrieves
    20 -> 5 km in 69.1 min."""
    env = gym.make("TetherDeploy-v0")
    *_, info, _, term, _ = episode(env, MissionFunctionPolicy(env), options={"mission": {"l0_km": 0.5, "lm_km": 150.0}})
    assert info["termination_reason"] == "success" and abs(info["l_km"] - 150.0) <= 3.0
    env = gym.make("TetherRetrieve-v0")
    *_, info, _, term, _ = episode(env, LengthRatePolicy(env), options={"mission": {"l0_km": 20.0, "lm_km": 5.0}})
    assert info["termination_reason"] == "success" and abs(info["l_km"] - 5.0) <= 2.5


# -- D. start widths, observation bounds, policies on a collapse ----------------------------------
@pytest.mark.parametrize("env_id, kw, match", [
    ("TetherDeploy-v0", dict(randomize={"l_km": 0.95}), r"randomize\['l_km'\] = 0.95 .* l_min_km = 0.1"),
    ("TetherDeploy-v0", dict(randomize={"phi_deg": 85.0}), r"randomize\['phi_deg'\] = 85 .* phi_max_deg = 80"),
    ("TetherRetrieve-v0", dict(randomize={"l_km": 100.0}), r"randomize\['l_km'\] = 100 .* l_min_km"),
    ("TetherDeploy-v0", dict(randomize={"l_km": 70.0}, l0_km=100.0, lm_km=110.0), r"randomize\['l_km'\].*l_max_km"),
    ("TetherDeploy-v0", dict(lm_km=1.1), r"Lambda'.*2208"),
    ("TetherRetrieve-v0", dict(lm_km=99.9), r"l_min_km = 9.99 .*observation bound"),
    ("TetherDeploy-v0", dict(r0_km=1e9), r"r0_km"),
    ("TetherDeploy-v0", dict(thetadot0_deg_per_min=1e30), r"thetadot0_deg_per_min"),
    ("TetherDeploy-v0", dict(l_max_km=2e4), r"l_max_km"),
])
def test_starts_that_cannot_be_valid_are_refused(env_id, kw, match):
    with pytest.raises(ValueError, match=match):
        gym.make(env_id, **kw)


def test_reset_option_widths_are_checked():
    env = gym.make("TetherDeploy-v0")
    with pytest.raises(ValueError, match=r"options\['randomize'\]\['l_km'\]"):
        env.reset(options={"randomize": {"l_km": 0.95}})


@pytest.mark.parametrize("env_id, ranges", [("TetherDeploy-v0", DEPLOY_RANGES), ("TetherRetrieve-v0", RETRIEVE_RANGES)])
def test_observations_stay_in_the_box(env_id, ranges):
    """Random actions over drawn missions and wide starts: every observation of a state that does
    not fail is inside the declared Box, on resets and steps (and the failing ones are clipped in)."""
    w = {"l_km": 0.4, "ldot_km_per_min": 2.0, "theta_deg": 30.0, "thetadot_deg_per_min": 50.0, "phi_deg": 30.0,
         "phidot_deg_per_min": 50.0}
    venv = gym.make_vec(env_id, num_envs=8, max_time_min=20.0, randomize=w, **ranges)
    space = venv.single_observation_space
    obs, _ = venv.reset(seed=0)
    rng = np.random.default_rng(1)
    ends = 0
    for _ in range(600):
        assert all(space.contains(o) for o in obs)
        obs, _, term, trunc, _ = venv.step(rng.choice([-1.0, 1.0], size=(8, 1)) * rng.uniform(0, 1, (8, 1)))
        ends += int((term | trunc).sum())
    assert ends > 8


@pytest.mark.parametrize("policy_cls", [MissionFunctionPolicy, LengthRatePolicy])
def test_policies_accept_the_clipped_observation_of_a_collapse(policy_cls):
    env = gym.make("TetherDeploy-v0", ldot0_km_per_min=0.0, phidot0_deg_per_min=0.0)
    obs, _ = env.reset(seed=0)
    pol = policy_cls(env)
    while True:
        obs, _, term, trunc, info = env.step(np.ones(1, np.float32))
        if term or trunc:
            break
    assert info["termination_reason"] == "collapse"
    for o in (obs, np.concatenate([[0.0], obs[1:]]).astype(np.float32)):  # obs[0] = 0: clipped at l <= 0
        assert env.observation_space.contains(o)
        a, _ = pol.predict(o)
        assert np.isfinite(a).all() and env.action_space.contains(a)


def test_a_batch_of_more_missions_than_the_old_cache_decodes_from_the_cache(monkeypatch):
    # Every policy step decodes each row's mission; an LRU smaller than the batch rebuilt them all.
    fam = core.make_params("deploy", l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0))
    l0 = np.exp(np.linspace(np.log(0.6), np.log(4.9), 3000))
    obs = np.zeros((3000, core.OBS_DIM))
    obs[:, 0], obs[:, 4], obs[:, 9], obs[:, 10] = 0.01, 1.0, np.log(l0).astype(np.float32), np.float32(np.log(60.0))
    first = core.state_and_mission_from_obs(obs, fam)[1]
    built = []
    real = core._build_mission
    monkeypatch.setattr(core, "_build_mission", lambda *a: built.append(a) or real(*a))
    again = core.state_and_mission_from_obs(obs, fam)[1]
    assert built == [] and np.array_equal(again.lam_m, first.lam_m)


# -- E. missions as arrays: MissionBatch.from_lengths and the decode --------------------------------
def _bits(a):
    """float64 values as their bit patterns (so -0.0 != 0.0 and NaN == NaN compare as bits)."""
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def _random_missions(scenario, n, seed):
    r = core.MISSION_RANGES_KM[scenario]
    rng = np.random.default_rng(seed)
    l0 = np.exp(rng.uniform(*np.log(r["l0_km"]), n))
    lm = np.exp(rng.uniform(*np.log(r["lm_km"]), n))
    # the corners of the ranges and the paper's case too
    corners = [(a, b) for a in r["l0_km"] for b in r["lm_km"]] + [(1.0, 100.0) if scenario == "deploy" else (100.0, 1.0)]
    return np.concatenate([l0, [c[0] for c in corners]]), np.concatenate([lm, [c[1] for c in corners]])


@pytest.mark.parametrize("scenario", ["deploy", "retrieve"])
@pytest.mark.parametrize("extra", [{}, {"thetadot0_deg_per_min": 30.0, "phi0_deg": 10.0, "ldot0_km_per_min": 0.7},
                                   {"tension_max_N": 900.0, "length_tol_km": 0.3, "mass_kg": 250.0, "r0_km": 7000.0}])
def test_mission_batch_fields_are_make_params_bit_for_bit(scenario, extra):
    """Every mission field of MissionBatch.from_lengths, by array arithmetic, is make_params' value
    for that one mission, to the bit: drawn missions over MISSION_RANGES_KM, the range corners and
    the paper's case, for the default rule, other initial rates (every hypot argument nonzero) and
    fixed keys / other mass and orbit."""
    r = core.MISSION_RANGES_KM[scenario]
    fam = core.make_params(scenario, l0_range_km=r["l0_km"], lm_range_km=r["lm_km"], **extra)
    l0, lm = _random_missions(scenario, 300, seed=len(extra))
    batch = core.MissionBatch.from_lengths(fam, l0, lm)
    one = [core.make_params(scenario, l0_km=a, lm_km=b, **extra) for a, b in zip(l0.tolist(), lm.tolist())]
    for k in core.MISSION_FIELDS:
        np.testing.assert_array_equal(_bits(getattr(batch, k)), _bits([getattr(m, k) for m in one]), err_msg=k)
    # ... and the gather of the family's own TaskParams per mission, which the env's batch uses
    gathered = core.MissionBatch(fam, [core.params_for_mission(fam, a, b) for a, b in zip(l0.tolist(), lm.tolist())])
    for k in core.MISSION_FIELDS:
        np.testing.assert_array_equal(_bits(getattr(batch, k)), _bits(getattr(gathered, k)), err_msg=k)
    assert batch.gains is fam.gains and batch.dtau == fam.dtau and batch.shape == l0.shape
    two_d = core.MissionBatch.from_lengths(fam, l0[:300].reshape(3, 100), lm[:300].reshape(3, 100))
    np.testing.assert_array_equal(two_d.lam_m, batch.lam_m[:300].reshape(3, 100))


def test_the_array_operations_are_maths_bit_for_bit():
    """The float64 operations of the batch formulas equal math's / Python's on this machine (numpy's
    exp, log and pow are the C library's unless numpy has its own SIMD version, which the one-time
    check in core._array_ops would have replaced by math per element)."""
    ops = core._array_ops()
    rng = np.random.default_rng(11)
    lo, hi = (math.log(v) for v in core.MISSION_LENGTH_LIMITS_KM)
    x = rng.uniform(lo, hi, 100_000).astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(_bits(ops.exp(x)), _bits([math.exp(v) for v in x.tolist()]))
    lengths = np.exp(rng.uniform(lo, hi, 100_000))
    np.testing.assert_array_equal(_bits(ops.log(lengths)), _bits([math.log(v) for v in lengths.tolist()]))
    v = rng.uniform(0.0, 3000.0, 100_000)
    assert np.count_nonzero(v * v != np.array([u**2 for u in v.tolist()])) > 0  # why square is not x*x
    np.testing.assert_array_equal(_bits(ops.square(v)), _bits([u**2 for u in v.tolist()]))
    args = [rng.uniform(-1.0, 1.0, 100_000) * 10.0 ** rng.uniform(-8, 4, 100_000) for _ in range(3)]
    args[1][:20_000] = 0.0
    args[0][10_000:30_000] = 0.0
    want = [math.hypot(*t) for t in zip(*(a.tolist() for a in args))]
    np.testing.assert_array_equal(_bits(ops.hypot(*args)), _bits(want))
    np.testing.assert_array_equal(_bits(core._hypot_like_math(*args)), _bits(want))
    assert core._hypot_like_math(0.0, np.zeros(3), 0.0).tolist() == [0.0, 0.0, 0.0]
    assert core._hypot_like_math(5e-324, 0.0, 1e-320).item() == math.hypot(5e-324, 0.0, 1e-320)  # subnormal max


def _mixed_obs(scenario, ranges, n=12, seed=4):
    venv = gym.make_vec(f"Tether{'Deploy' if scenario == 'deploy' else 'Retrieve'}-v0", num_envs=n, **ranges,
                        randomize={"theta_deg": 5.0})
    obs, _ = venv.reset(seed=seed)
    paper = gym.make(f"Tether{'Deploy' if scenario == 'deploy' else 'Retrieve'}-v0").reset(seed=0)[0]
    obs = np.concatenate([obs, obs[:3], paper[None], paper[None]])  # repeated missions and the paper's case
    return venv.tether_params, obs


@pytest.mark.parametrize("scenario, ranges", [("deploy", DEPLOY_RANGES), ("retrieve", RETRIEVE_RANGES)])
def test_decode_of_mixed_missions_equals_the_per_row_decode(scenario, ranges):
    fam, obs = _mixed_obs(scenario, ranges)
    mp = core.mission_params_from_obs(obs, fam)
    assert isinstance(mp, core.MissionBatch) and mp.shape == (len(obs),)
    rows = [core.mission_params_from_obs(o, fam) for o in obs]
    assert all(isinstance(r, core.TaskParams) for r in rows)
    for k in core.MISSION_FIELDS:
        np.testing.assert_array_equal(_bits(getattr(mp, k)), _bits([getattr(r, k) for r in rows]), err_msg=k)
    # the paper's rows decode to the exact lengths: l0 1 km -> lm 100 km, or 100 -> 1
    paper = (1.0, 100.0) if scenario == "deploy" else (100.0, 1.0)
    assert mp.l0_km[-1] == paper[0] and mp.lm_km[-1] == paper[1]
    # a paper family decodes its own rows exactly too, beside other missions
    own = core.make_params(scenario)
    mp_own = core.mission_params_from_obs(obs, own)
    assert (mp_own.l0_km[-2:] == paper[0]).all() and (mp_own.lm_km[-2:] == paper[1]).all()
    for k in core.MISSION_FIELDS:
        assert getattr(mp_own, k)[-1] == getattr(own, k), k
    # any leading shape
    mp3 = core.mission_params_from_obs(obs[:12].reshape(3, 4, core.OBS_DIM), fam)
    assert mp3.shape == (3, 4)
    np.testing.assert_array_equal(mp3.tension_max_hat.reshape(-1), mp.tension_max_hat[:12])
    # the state decode reads the same missions
    state, mp2 = core.state_and_mission_from_obs(obs, fam)
    np.testing.assert_array_equal(mp2.lam_ref, mp.lam_ref)
    np.testing.assert_array_equal(state[0], obs[:, 0].astype(np.float64) * mp.lam_ref)


def test_the_decoded_batch_is_kept_read_only_and_follows_the_entries():
    fam, obs = _mixed_obs("retrieve", RETRIEVE_RANGES)
    first = core.mission_params_from_obs(obs, fam)
    assert core.mission_params_from_obs(obs.copy(), fam) is first  # same entries: no new decode
    with pytest.raises(ValueError):
        first.lam_m[0] = 1.0
    other = obs.copy()
    other[0, 10] = np.float32(math.log(3.3))  # another target length on row 0
    second = core.mission_params_from_obs(other, fam)
    assert second is not first and second.lm_km[0] == math.exp(float(np.float32(math.log(3.3))))
    np.testing.assert_array_equal(second.lm_km[1:], first.lm_km[1:])
    assert core.mission_params_from_obs(obs[:-2], fam) is not first  # other rows: another batch
    taken = first.take([0, 2])
    taken.lam_m[0] = 0.0  # a take is the caller's own copy
    assert first.lam_m[0] != 0.0


@pytest.mark.parametrize("l0_ln, lm_ln, match", [
    (math.log(50.0), math.log(2e5), r"lm_km must be in \[0.001, 100000\] km"),
    (math.log(3.0), math.log(3.0), r"l0_km and lm_km must differ"),
    (math.log(50.0), 1e30, r"ln_l0_km, ln_lm_km = \[.*\] \(row 1\) give lengths outside"),
    (math.log(50.0), float("nan"), r"must be finite"),
    (math.log(50.0), math.log(49.9), r"observation bound"),
])
def test_a_bad_row_in_a_mixed_decode_is_a_value_error_naming_it(l0_ln, lm_ln, match):
    fam = core.make_params("retrieve", **RETRIEVE_RANGES)
    obs = np.zeros((3, core.OBS_DIM), dtype=np.float32)
    obs[:, 9], obs[:, 10] = np.float32(math.log(60.0)), np.float32(math.log(2.0))
    obs[1, 9], obs[1, 10] = l0_ln, lm_ln
    with pytest.raises(ValueError, match=match):
        core.mission_params_from_obs(obs, fam)
    with pytest.raises(ValueError, match=r"l0_km and lm_km must differ"):
        core.MissionBatch.from_lengths(fam, [60.0, 2.0], [2.0, 2.0])


def test_the_exact_fallback_operations_give_the_same_batch(monkeypatch):
    """Where numpy's exp / log / pow differ from math's (its own SIMD versions), core._array_ops
    falls back to math per element: that path gives the same batch, and decodes too."""
    fallback = core._Ops(np.maximum, np.minimum, np.abs, np.where, core._elementwise(math.exp, 1),
                         core._elementwise(math.log, 1), core._elementwise(lambda v: v**2, 1),
                         core._elementwise(math.hypot, 3))
    fam = core.make_params("deploy", **DEPLOY_RANGES)
    l0, lm = _random_missions("deploy", 200, seed=9)
    fast = core.MissionBatch.from_lengths(fam, l0, lm)
    monkeypatch.setattr(core, "_ARRAY_OPS", fallback)
    slow = core.MissionBatch.from_lengths(fam, l0, lm)
    for k in core.MISSION_FIELDS:
        np.testing.assert_array_equal(_bits(getattr(slow, k)), _bits(getattr(fast, k)), err_msg=k)
    fam2, obs = _mixed_obs("deploy", DEPLOY_RANGES, n=5)
    rows = [core.mission_params_from_obs(o, fam2) for o in obs]
    mp = core.mission_params_from_obs(obs, fam2)
    np.testing.assert_array_equal(_bits(mp.tension_max_hat), _bits([r.tension_max_hat for r in rows]))
