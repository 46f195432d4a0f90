"""Hardening: faults end cleanly, bad input is refused at construction, memory is bounded."""

import math

import gymnasium as gym
import numpy as np
import pytest

import tether_env  # noqa: F401  (registers the envs)
from tether_env import dynamics, orbit
from tether_env.envs import core
from tether_env.envs.core import make_params
from tether_env.envs.tether import TetherEnv
from tether_env.envs.tether_vector import TetherVectorEnv

FAILURES = {"collapse", "overrun", "phi_limit", "non_finite"}
# The reproduction of item 1: a wide phi start under full tension passes phi through 90 deg.
WILD = {"phi_deg": 60.0, "phidot_deg_per_min": 100.0}
# The state one step before it did: Lambda = 0.0166, phi = -38.6 deg, phi' = -103 (deployment).
THROUGH_90 = (0.016562268671427748, -1.6125922677475846, 14.93921893061495, -9.926026883343297,
              -0.6733208026346658, -103.22867448921494)


def _finite_info(info) -> bool:
    return all(math.isfinite(v) for v in info.values() if isinstance(v, float))


# ---------------------------------------------------------------------------------------------
# Item 1: a step through phi = 90 deg
# ---------------------------------------------------------------------------------------------
def test_step_hold_stops_at_phi_max_instead_of_running_through_90_deg():
    p = make_params("deploy")
    n = dynamics.substep_count(THROUGH_90, p.dtau, p.step_rate)
    new = dynamics.step_hold(THROUGH_90, p.tension_max_hat, p.dtau, n, p.phi_max_rad)
    # Without the stop, the same step ends at Lambda ~ 2e73 (labelled an overrun).
    assert all(math.isfinite(v) for v in new) and abs(new[0]) < 1.0
    assert abs(new[4]) >= p.phi_max_rad and abs(new[4]) < 0.5 * math.pi
    assert core.TERMINATION_REASONS[core.failure_code(new, p)] == "phi_limit"
    # The batch stops at the same substep, next to a tether that does not stop.
    S = np.array([THROUGH_90, p.initial_state()]).T
    out = dynamics.step_hold_batch(S, np.full(2, p.tension_max_hat), p.dtau, np.array([n, 3]), p.phi_max_rad)
    np.testing.assert_allclose(out[:, 0], new, rtol=1e-12)
    np.testing.assert_allclose(out[:, 1], dynamics.step_hold(p.initial_state(), p.tension_max_hat, p.dtau, 3),
                               rtol=1e-12)
    # Without a limit, leaving the domain (|phi| = 90 deg) returns NaNs, as documented.
    assert all(math.isnan(v) for v in dynamics.step_hold(THROUGH_90, p.tension_max_hat, p.dtau, n))
    assert np.isnan(dynamics.step_hold_batch(S, p.tension_max_hat, p.dtau, np.array([n, 3]))[:, 0]).all()


def test_diverging_rates_come_back_as_nan():
    # A huge held tension: Lambda crosses 0 with a rate far beyond RATE_MAX.
    out = dynamics.step_hold((1.0, 0.0, 0.0, 0.0, 0.0, 0.0), 1e20, 0.01, 1, 1.3)
    assert all(math.isnan(v) for v in out)
    out = dynamics.step_hold_batch(np.array([[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]]).T, 1e20, 0.01, np.array([1]), 1.3)
    assert np.isnan(out).all()


@pytest.mark.filterwarnings("error::RuntimeWarning")  # numpy overflow warnings came from such states
def test_single_env_through_90_deg_ends_as_phi_limit_with_finite_values():
    env = gym.make("TetherDeploy-v0")
    env.reset(seed=0, options={"randomize": WILD})
    for _ in range(1200):  # the audit's run raised OverflowError at step 1105
        obs, reward, term, trunc, info = env.step(np.ones(1))
        assert np.isfinite(obs).all() and math.isfinite(reward) and _finite_info(info)
        if term or trunc:
            break
    assert term and info["termination_reason"] == "phi_limit"
    assert abs(info["phi_deg"]) >= 80.0 and info["l_km"] < 150.0


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_every_returned_value_is_finite_under_wild_starts():
    """Single and vector envs under the widths that broke them, many episodes, full and random tension."""
    n = 8
    venv = gym.make_vec("TetherDeploy-v0", num_envs=n, randomize=WILD)
    obs, info = venv.reset(seed=0)
    rng = np.random.default_rng(0)
    reasons = set()
    for k in range(1500):
        a = np.ones((n, 1)) if k % 2 else rng.uniform(0.5, 1.0, (n, 1))
        obs, reward, term, trunc, info = venv.step(a)
        assert np.isfinite(obs).all() and np.isfinite(reward).all()
        for key, v in info.items():
            if not key.startswith("_") and v.dtype.kind == "f":
                assert np.isfinite(v).all(), (key, v)
        assert (np.abs(info["l_km"]) < 200.0).all()  # not 2.4e75
        reasons |= set(info["termination_reason"][term | trunc])
    assert "phi_limit" in reasons and reasons <= FAILURES | {"time_limit", "success"}


# ---------------------------------------------------------------------------------------------
# Item 3: stepping past the end
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("action", [0.0, -1.0])  # truncated at the time limit / terminated (overrun)
def test_step_after_the_end_is_a_clear_error(action):
    env = TetherEnv(max_time_min=1.0)  # 10 steps; without TimeLimit, step 11 raised IndexError
    env.reset(seed=0)
    for _ in range(10):
        _, _, term, trunc, _ = env.step(np.array([action]))
        if term or trunc:
            break
    assert term or trunc
    with pytest.raises(RuntimeError, match="ended.*reset"):
        env.step(np.array([action]))
    env.reset(seed=1)  # and a reset makes it steppable again
    env.step(np.array([action]))


# ---------------------------------------------------------------------------------------------
# Item 8: lax input
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(mass_kg="5"), "mass_kg must be a real number"),
        (dict(l0_km=True), "l0_km must be a real number"),
        (dict(max_time_min=b"5"), "max_time_min"),
        (dict(a1=1 + 2j), "a1"),
        (dict(randomize={"l_km": "0.1"}), "randomize"),
        (dict(r0_km=100.0), r"r0_km must be in \(6378"),
        (dict(r0_km=1e300), "r0_km"),
        (dict(inclination_deg=200.0), r"inclination_deg must be in \[0, 180\]"),
        (dict(inclination_deg=-1.0), "inclination_deg"),
        (dict(step_rate=1e-320), r"step_rate must be in \[1e-06, 0.5\]"),
        (dict(l_max_km=7000.0), "l_max_km must be < r0_km"),
        (dict(l0_km=1e-6), r"l0_km must be in \[0.001, 100000\] km \(the observation carries ln l0\), got 1e-06"),
        (dict(l0_km=1e-12), r"l0_km must be in \[0.001, 100000\] km"),
        (dict(lm_km=2e5), r"lm_km must be in \[0.001, 100000\] km"),
    ],
)
def test_bad_kwargs_refused_at_construction(kwargs, match):
    for make in (lambda: gym.make("TetherDeploy-v0", **kwargs), lambda: TetherVectorEnv(2, **kwargs)):
        with pytest.raises(ValueError, match=match):
            make()


def test_mission_lengths_the_observation_cannot_carry_are_refused():
    with pytest.raises(ValueError, match=r"lm_km must be in \[0.001, 100000\] km .*got 1e-06"):
        gym.make("TetherRetrieve-v0", lm_km=1e-6)
    # The edge itself: ln l0 and ln lm stay within the observation's bounds.
    for env_id, kw in (("TetherDeploy-v0", dict(l0_km=1e-3)), ("TetherRetrieve-v0", dict(lm_km=1e-3))):
        env = gym.make(env_id, **kw)
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs), obs


def test_unknown_kwarg_is_a_value_error_listing_the_keys():
    for make in (lambda: gym.make("TetherDeploy-v0", l0km=1.0), lambda: gym.make_vec("TetherDeploy-v0", 2, l0km=1.0)):
        with pytest.raises(ValueError, match=r"unknown keyword argument\(s\) \['l0km'\]; allowed keys are .*'l0_km'"):
            make()


def test_numpy_numbers_are_still_accepted():
    p = make_params("deploy", mass_kg=np.float32(50.0), hold_min=np.int64(3), r0_km=7000)
    assert p.mass_kg == 50.0 and p.hold_min == 3.0 and p.r0_km == 7000.0


@pytest.mark.parametrize("bad", ["0.5", b"0.5", True, np.bool_(False), 0.5 + 0j, np.array([True]),
                                 np.array(["0.5"]), [0.5j], None, [None]])
def test_bad_action_types(bad):
    env = TetherEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)
    venv = TetherVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        venv.step([bad, bad])


def test_good_action_types():
    env = TetherEnv()
    env.reset(seed=0)
    for a in (0.5, 1, np.float32(0.2), np.int64(0), [0.1], (0.1,), np.array(0.3), np.array([0.2], np.float16)):
        env.step(a)
    venv = TetherVectorEnv(2)
    venv.reset(seed=0)
    for a in ([0.1, 0.2], [[0.1], [1]], np.zeros(2, np.float32), np.zeros((2, 1), np.int32)):
        venv.step(a)


def test_substep_counts_do_not_overflow():
    s = make_params("deploy").initial_state()
    assert dynamics.substep_count(s, 0.1, 1e-320) == dynamics.MAX_SUBSTEPS  # was OverflowError
    S = np.array([s, s]).T
    assert (dynamics.substep_count_batch(S, 0.1, 1e-320) == dynamics.MAX_SUBSTEPS).all()  # was 1
    S[:, 1] = np.nan
    assert dynamics.substep_count_batch(S, 0.1)[1] == 1 and dynamics.substep_count(S[:, 1], 0.1) == 1


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: orbit.J2Propagator.from_elements(1e300, 0.0, 30.0, 0.0, 0.0, 0.0), "semimajor axis .* at most"),
        (lambda: orbit.J2Propagator.from_elements(7000.0, 0.0, 30.0, 0.0, 0.0, 0.0, j2=-1e-3), "j2 must be >= 0"),
        (lambda: orbit.J2Propagator.from_elements("7000", 0.0, 30.0, 0.0, 0.0, 0.0), "a_km must be a finite real"),
        (lambda: orbit.J2Propagator.from_elements(7000.0, True, 30.0, 0.0, 0.0, 0.0), "e must be a finite real"),
        (lambda: orbit.J2Propagator.from_elements(7000.0, 0.0, "30", 0.0, 0.0, 0.0), "i_deg"),
        (lambda: orbit.J2Propagator(7000.0, 0.0, 0.5, 0.0, 0.0, 0.0, mu=None), "mu must be a finite real"),
        (lambda: orbit.J2Propagator.from_elements(7000.0, 0.0, 30.0, 0.0, 0.0, 0.0).propagate("60"), "t_s must be real"),
        (lambda: orbit.J2Propagator.from_elements(7000.0, 0.0, 30.0, 0.0, 0.0, 0.0).propagate(None), "t_s must be real"),
        (lambda: orbit.J2Propagator.from_elements(7000.0, 0.0, 30.0, 0.0, 0.0, 0.0).propagate(["1", "2"]), "t_s"),
        (lambda: orbit.ecef_to_geodetic([1e200, 0.0, 0.0]), "at most 1e\\+09 km"),
        (lambda: orbit.ecef_to_geodetic(["7000", "0", "0"]), "r_ecef_km must be real"),
        (lambda: orbit.elements_to_cartesian(1e300, 0.0, 0.0, 0.0, 0.0, 0.0), "semimajor axis"),
        (lambda: orbit.gmst_rad("2451545.0"), "jd_ut1"),
        (lambda: orbit.solve_kepler([1.0], "0.1"), "e must be real"),
    ],
)
def test_orbit_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        with np.errstate(all="raise"):  # and no overflow on the way
            call()


def test_orbit_rate_of_a_huge_radius_is_a_value_error():
    from tether_env.mission import orbit_rate_rad_s

    with pytest.raises(ValueError, match="r0_km"):
        orbit_rate_rad_s(1e200)


def test_orbit_edge_values_still_work():
    p = orbit.J2Propagator.from_elements(orbit.A_MAX_KM, 0.0, 30.0, 0.0, 0.0, 0.0, j2=0.0)
    r, _ = p.propagate(np.array([0.0, 60.0]))
    assert np.isfinite(r).all()
    lat, lon, alt = orbit.ecef_to_geodetic([0.9 * orbit.R_GEODETIC_MAX_KM, 0.0, 0.0])
    assert abs(lat) < 1e-9 and alt == pytest.approx(0.9e9 - orbit.R_EARTH_KM)
    assert orbit.J2Propagator(7000.0, 0.0, np.float64(0.5), 0.0, 0.0, np.array(0.0)).osculating0.i_rad == 0.5


# ---------------------------------------------------------------------------------------------
# Item 5: the ground track in bounded memory
# ---------------------------------------------------------------------------------------------
def _whole_episode_track(p, n):
    """The host track as it was precomputed for a whole episode (before the chunks)."""
    t_s = np.arange(n, dtype=np.float64) * (p.control_interval_min * 60.0)
    prop = orbit.J2Propagator.from_elements(p.r0_km, 0.0, p.inclination_deg, p.raan_deg, 0.0, p.arg_lat0_deg,
                                            epoch=p.epoch)
    r, v = prop.propagate(t_s)
    lat, lon, alt = orbit.ground_track(r, t_s, p.epoch)
    gmst = orbit.gmst_rad(orbit.datetime_to_jd(p.epoch) + t_s / 86400.0)
    axes = np.stack([orbit.eci_to_ecef(A, gmst) for A in orbit._lvlh_axes(r, v)], axis=1)
    frame = np.concatenate([orbit.eci_to_ecef(r, gmst), axes.reshape(n, 9)], axis=1)
    return frame, lat, lon, alt


def test_chunked_track_is_bit_identical_to_the_whole_episode_precompute():
    from tether_env.envs.track import CHUNK_STEPS, HostTrack, _sub_point

    p = make_params("retrieve", inclination_deg=51.6, raan_deg=30.0, arg_lat0_deg=10.0)
    n = 3 * CHUNK_STEPS + 17
    frame, lat, lon, alt = _whole_episode_track(p, n)
    track = HostTrack(p)
    rng = np.random.default_rng(0)
    steps = np.concatenate([np.arange(n), rng.integers(0, n, 200)])  # in order and jumping between chunks
    for k in steps.tolist():
        info = {}
        track.fill_info(info, k, 50.0, 0.3, -0.2)
        assert (info["host_lat_deg"], info["host_lon_deg"], info["host_alt_km"]) == (lat[k], lon[k], alt[k])
        want = orbit._geodetic_xyz(math, *_sub_point(math, tuple(frame[k].tolist()), 50.0, 0.3, -0.2))
        assert (info["sub_lat_deg"], info["sub_lon_deg"], info["sub_alt_km"]) == want
    ks = rng.integers(0, n, 64)
    b = track.batch(ks, np.full(64, 50.0), np.full(64, 0.3), np.full(64, -0.2))
    assert np.array_equal(b["host_lat_deg"], lat[ks]) and np.array_equal(b["host_alt_km"], alt[ks])
    want = orbit._geodetic_xyz(np, *_sub_point(np, frame[ks].T, 50.0, 0.3, -0.2))
    assert all(np.array_equal(b[k], w) for k, w in zip(("sub_lat_deg", "sub_lon_deg", "sub_alt_km"), want))


def test_track_memory_does_not_grow_with_the_episode():
    import tracemalloc

    from tether_env.envs.track import CACHE_CHUNKS, CHUNK_STEPS, HostTrack

    p = make_params("deploy", max_time_min=1e5)
    track = HostTrack(p)
    for k in range(0, 40 * CHUNK_STEPS, CHUNK_STEPS // 2):
        track.fill_info({}, k, 10.0, 0.0, 0.0)
    assert len(track._chunks) <= CACHE_CHUNKS
    info = {}
    track.fill_info(info, 10**9, 10.0, 0.0, 0.0)  # any step is defined
    assert _finite_info(info)
    # Building an env with a million-step (or 2e7-step) episode and stepping it: no per-step table.
    tracemalloc.start()
    for kw in (dict(max_time_min=1e5), dict(control_interval_min=1e-5, max_time_min=200.0)):
        env = TetherEnv(**kw)
        env.reset(seed=0)
        for _ in range(5):
            env.step(np.zeros(1))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 20e6, peak  # was 1.2 GB, and a MemoryError for the second


# ---------------------------------------------------------------------------------------------
# Item 6: a first reset with a partial reset_mask
# ---------------------------------------------------------------------------------------------
def test_first_vector_reset_must_reset_every_env():
    env = gym.make_vec("TetherDeploy-v0", num_envs=3)
    mask = np.array([True, False, True])
    with pytest.raises(ValueError, match="first reset must reset every env"):
        env.reset(seed=0, options={"reset_mask": mask})
    with pytest.raises(RuntimeError, match="reset"):  # still not started: env 1 had no state
        env.step(np.zeros((3, 1)))
    env.reset(seed=0, options={"reset_mask": np.ones(3, bool)})
    _, reward, term, _, info = env.step(np.zeros((3, 1)))
    assert not term.any() and (info["termination_reason"] == "").all() and (reward > -1).all()
    _, info = env.reset(seed=1, options={"reset_mask": mask})  # later, a partial reset is fine
    assert np.array_equal(info["_t_min"], mask) and info["t_min"][1] > 0


# ---------------------------------------------------------------------------------------------
# Run dirs that are not what they say: missing or fake statistics, bombs, deep nesting
# ---------------------------------------------------------------------------------------------
def _run_copy(tmp_path, name="ppo_TetherRetrieve-v0"):
    import shutil

    from agents.loading import PRETRAINED_DIR

    d = tmp_path / name
    shutil.copytree(PRETRAINED_DIR / name, d)
    return d


def test_normalized_run_without_statistics_is_refused(tmp_path):
    pytest.importorskip("stable_baselines3")
    from agents.loading import load_policy

    d = _run_copy(tmp_path)
    (d / "vecnormalize.npz").unlink()
    with pytest.raises(ValueError, match=f"{d}: its config says normalize: True, but there is no vecnormalize.npz"):
        load_policy(d)


@pytest.mark.parametrize("target", ["/dev/zero", "dir", "dangling"])
def test_statistics_that_are_not_a_regular_file_are_refused(tmp_path, target):
    pytest.importorskip("stable_baselines3")
    from agents.loading import load_policy

    d = _run_copy(tmp_path)
    (d / "vecnormalize.npz").unlink()
    if target == "dir":
        (d / "vecnormalize.npz").mkdir()
    else:
        (d / "vecnormalize.npz").symlink_to(target if target != "dangling" else tmp_path / "nothing")
    with pytest.raises(ValueError, match="vecnormalize.npz is (not a regular file|a broken symbolic link)"):
        load_policy(d)


def test_statistics_of_the_wrong_length_are_refused(tmp_path):
    pytest.importorskip("stable_baselines3")
    from agents.loading import load_policy
    from agents.obs_stats import ObsNormalizer

    d = _run_copy(tmp_path)
    ObsNormalizer(obs_mean=np.zeros(11), obs_var=np.ones(11), obs_count=1.0).save(d / "vecnormalize.npz")
    with pytest.raises(ValueError, match=r"vecnormalize.npz holds statistics of 11 observation entries; the model .* takes 13"):
        load_policy(d)


def test_zip_bombs_are_refused_before_they_inflate(tmp_path):
    import zipfile

    from agents.loading import detect_algo, load_model
    from agents.obs_stats import ObsNormalizer
    from agents.safe_io import MAX_MODEL_BYTES
    from tests.sb3_zip import shipped_zip

    with zipfile.ZipFile(shipped_zip("ppo_TetherRetrieve-v0")) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    bomb = tmp_path / "bomb.zip"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        with zf.open("data", "w", force_zip64=True) as f:  # valid JSON: the data entry and blanks
            f.write(entries["data"])
            chunk = b" " * (1 << 24)
            for _ in range(MAX_MODEL_BYTES // len(chunk) + 1):
                f.write(chunk)
        for n, raw in entries.items():
            if n != "data":
                zf.writestr(n, raw)
    assert bomb.stat().st_size < 2e6
    for call in (lambda: detect_algo(bomb), lambda: load_model(bomb, "ppo")):
        with pytest.raises(ValueError, match=f"{bomb}: its entries inflate to .* bytes, more than the {MAX_MODEL_BYTES}"):
            call()
    npz = tmp_path / "vecnormalize.npz"
    with zipfile.ZipFile(npz, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("obs_mean.npy", b"\0" * (2 << 20))
    with pytest.raises(ValueError, match="its entries inflate to"):
        ObsNormalizer.load(npz)
    from agents.safe_model import load_policy_npz

    with pytest.raises(ValueError, match="its entries inflate to"):  # a policy.npz bomb likewise
        load_policy_npz(bomb)


ALIAS_BOMB = """hyperparams:
  policy_kwargs:
    a: &a ["x", "x", "x", "x", "x", "x", "x", "x", "x"]
    b: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]
    c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]
    d: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c]
    e: &e [*d, *d, *d, *d, *d, *d, *d, *d, *d]
    f: &f [*e, *e, *e, *e, *e, *e, *e, *e, *e]
    g: &g [*f, *f, *f, *f, *f, *f, *f, *f, *f]
    h: &h [*g, *g, *g, *g, *g, *g, *g, *g, *g]
    i: [*h, *h, *h, *h, *h, *h, *h, *h, *h]
"""


def test_yaml_alias_bomb_in_a_config_is_refused(tmp_path):
    import time

    from agents.harness.config import RunConfig, UsageError
    from agents.loading import read_config

    d = _run_copy(tmp_path)
    cfg = d / "config.yaml"
    cfg.write_text(cfg.read_text().replace("hyperparams:\n", "hyperparams_old:\n") + ALIAS_BOMB)
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=f"cannot parse {cfg}: anchors and aliases .* are not allowed"):
        read_config(cfg)
    with pytest.raises(UsageError, match="anchors and aliases"):
        RunConfig.from_yaml(cfg)
    assert time.perf_counter() - t0 < 5.0


@pytest.mark.parametrize("depth", [65, 20000])
def test_deep_yaml_config_is_a_one_line_error(tmp_path, depth):
    from agents.harness.config import RunConfig, UsageError, load_zoo_config, parse_kv
    from agents.loading import read_config

    cfg = tmp_path / "config.yaml"
    cfg.write_text("a: " + "[" * depth + "]" * depth + "\n")
    for call in (lambda: read_config(cfg), lambda: RunConfig.from_yaml(cfg), lambda: load_zoo_config("ppo", "TetherDeploy-v0", cfg)):
        with pytest.raises(ValueError, match="nested more than 64 levels deep") as e:
            call()
        assert "\n" not in str(e.value) and str(cfg) in str(e.value)
    with pytest.raises(UsageError, match="--env-kwargs randomize: nested more than 64 levels deep"):
        parse_kv(["randomize=" + "[" * 3000 + "]" * 3000], "--env-kwargs")
    # A plain string that is no YAML stays a string; a shallow list parses.
    assert parse_kv(["a=[[1]]", "b=x: y: z"], "--env-kwargs") == {"a": [[1]], "b": "x: y: z"}


def test_oversized_config_is_refused(tmp_path):
    from agents.loading import read_config
    from agents.safe_io import MAX_TEXT_BYTES

    cfg = tmp_path / "config.yaml"
    cfg.write_text("a: 1\n" + "#" * MAX_TEXT_BYTES + "\n")
    with pytest.raises(ValueError, match=f"{cfg} is larger than {MAX_TEXT_BYTES} bytes"):
        read_config(cfg)


@pytest.mark.parametrize("depth", [65, 100000])
def test_deep_selector_json_is_a_one_line_error(tmp_path, depth):
    from agents.loading import load_policy

    d = _run_copy(tmp_path, "selector_TetherDeploy-v0")
    (d / "selector.json").write_text("[" * depth + "]" * depth)
    with pytest.raises(ValueError, match=f"cannot parse {d / 'selector.json'}: nested more than 64 levels deep"):
        load_policy(d)


def test_json_depth_skips_strings():
    from agents.safe_io import parse_json_limited

    assert parse_json_limited('{"a": "[[[[[[[[[[", "b": ["\\"[[["]}', "x", max_depth=2) == {"a": "[" * 10, "b": ['"[[[']}
    with pytest.raises(ValueError, match="x: nested more than 2 levels"):
        parse_json_limited('[[["a"]]]', "x", max_depth=2)


# ---------------------------------------------------------------------------------------------
# Item 11: substeps that adapt within a hold
# ---------------------------------------------------------------------------------------------
#: The soak's start that failed non_finite on its first step: a full-tension hold reels the tether
#: in from Lambda = 4 to about 0.5 inside one interval, Lambda'/Lambda and phi' growing ~20-fold.
REEL_IN_KW = dict(lm_km=1.247427773902927, randomize={
    "l_km": 0.0827, "ldot_km_per_min": 0.4017, "theta_deg": 60.82, "thetadot_deg_per_min": 15.63,
    "phi_deg": 57.16, "phidot_deg_per_min": 44.58})


def test_a_hold_that_reels_the_tether_in_is_followed_not_diverged():
    env = gym.make("TetherDeploy-v0", **REEL_IN_KW)
    env.reset(seed=211)
    u = env.unwrapped
    p, s0 = u.mission_params, u.state
    n = dynamics.substep_count(s0, p.dtau, p.step_rate)
    T = core.action_to_tension_hat(1.0, p)
    # The count fixed at the interval's start diverges; the re-planned hold does not.
    assert all(math.isnan(v) for v in dynamics.step_hold(s0, T, p.dtau, n, p.phi_max_rad))
    new = dynamics.step_hold(s0, T, p.dtau, n, p.phi_max_rad, p.step_rate)
    assert all(math.isfinite(v) for v in new)
    _, _, term, _, info = env.step(np.array([1.0], np.float32))
    assert term and info["termination_reason"] == "phi_limit" and u.state == new
    # The same hold, far finer (fixed substeps), reaches the same stop within a few percent.
    fine = dynamics.step_hold(s0, T, p.dtau, 400_000, p.phi_max_rad)
    assert abs(fine[0] - new[0]) < 0.05 * new[0] and abs(abs(fine[4]) - abs(new[4])) < 0.05
    env.close()
    # The vector env re-plans the same way, next to tethers that do not re-plan.
    venv = gym.make_vec("TetherDeploy-v0", num_envs=3, **REEL_IN_KW)
    venv.reset(seed=[211, 5, 6])
    _, r, term, _, info = venv.step(np.array([[1.0], [0.3], [-1.0]], np.float32))
    assert str(info["termination_reason"][0]) == "phi_limit"
    env = gym.make("TetherDeploy-v0", **REEL_IN_KW)
    for i, (seed, a) in enumerate([(211, 1.0), (5, 0.3), (6, -1.0)]):
        env.reset(seed=seed)
        _, r1, *_ = env.step(np.array([a], np.float32))
        assert r1 == r[i]
    env.close()
    venv.close()


def test_an_ordinary_hold_never_re_plans():
    # The count set at the start bounds h * rate_scale by step_rate, far below the re-plan ratio:
    # the adaptive hold is the fixed-count hold, bit for bit, along a law's whole flight.
    from agents.rate_tracking import RateTrackingPolicy

    for env_id in ("TetherDeploy-v0", "TetherRetrieve-v0"):
        env = gym.make(env_id)
        obs, _ = env.reset(seed=0)
        u, pol = env.unwrapped, RateTrackingPolicy(env)
        p = u.mission_params
        for _ in range(3000):
            a, _ = pol.predict(obs, deterministic=True)
            s = u.state
            n = dynamics.substep_count(s, p.dtau, p.step_rate)
            fixed = dynamics.step_hold(s, core.action_to_tension_hat(float(np.clip(a[0], -1, 1)), p), p.dtau, n,
                                       p.phi_max_rad)
            obs, _, term, trunc, _ = env.step(a)
            assert u.state == fixed
            if term or trunc:
                break
        env.close()


def test_the_re_plans_of_a_hold_are_capped(monkeypatch):
    env = gym.make("TetherDeploy-v0", **REEL_IN_KW)
    env.reset(seed=211)
    u = env.unwrapped
    p, s0 = u.mission_params, u.state
    env.close()
    n = dynamics.substep_count(s0, p.dtau, p.step_rate)
    T = core.action_to_tension_hat(1.0, p)
    calls = []
    rhs = dynamics.rhs
    monkeypatch.setattr(dynamics, "rhs", lambda y, t: calls.append(1) or rhs(y, t))
    dynamics.step_hold(s0, T, p.dtau, n, p.phi_max_rad, p.step_rate)
    uncapped = len(calls) // 4  # four right-hand sides a substep
    assert uncapped > n + 10  # re-planned: more substeps than planned at the start
    calls.clear()
    monkeypatch.setattr(dynamics, "MAX_HOLD_SUBSTEPS", n + 5)
    dynamics.step_hold(s0, T, p.dtau, n, p.phi_max_rad, p.step_rate)
    assert len(calls) // 4 <= n + 5
    S = np.array([s0, s0]).T
    b = dynamics.step_hold_batch(S, np.array([T, T]), p.dtau, np.array([n, n]), p.phi_max_rad, p.step_rate)
    single = dynamics.step_hold(s0, T, p.dtau, n, p.phi_max_rad, p.step_rate)
    np.testing.assert_array_equal(b[:, 0], np.array(single))


def test_a_time_limit_that_overflows_the_step_count_is_a_value_error():
    with pytest.raises(ValueError, match=r"max_time_min / control_interval_min = inf control intervals; at most 1e\+09"):
        make_params("deploy", max_time_min=1e308, control_interval_min=0.1)
    with pytest.raises(ValueError, match="max_time_min"):
        gym.make("TetherRetrieve-v0", max_time_min=1e300)


def test_a_garbage_policy_pth_in_a_trusted_zip_is_one_line(tmp_path, capsys):
    import zipfile

    from agents.harness import cli
    from tests.sb3_zip import zip_run

    run = zip_run(tmp_path / "run")
    src = (run / "model.zip").read_bytes()
    import io

    with zipfile.ZipFile(io.BytesIO(src)) as zin, zipfile.ZipFile(run / "model.zip", "w") as zout:
        for n in zin.namelist():
            zout.writestr(n, b"\x80\x02garbage" * 10 if n == "policy.pth" else zin.read(n))
    with pytest.raises(SystemExit) as e:
        cli.main(["--evaluate", str(run), "--out", str(tmp_path / "ev"), "--no-plots", "--trust"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "Traceback" not in "\n".join(err) and "cannot load ppo model" in err[-1]
    assert len([line for line in err if not line.startswith("  ")]) <= 2  # usage + one error line
