"""The fast paths of a learned policy's batched predict give the reference path's actions bit for bit."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import tether_env  # noqa: F401  (registers the env ids)
from agents.learned import LearnedPolicy, sb3_deterministic_predictor, sb3_predictor_kind
from agents.loading import PRETRAINED_DIR, load_policy

SHIPPED_SB3 = sorted(p.parent.name for p in PRETRAINED_DIR.glob("*/policy.npz"))


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """One intra-op thread, as the CLIs run: torch's default spins against the other tests' load."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _bits(a: np.ndarray) -> np.ndarray:
    """The float32 bit patterns (so that -0.0 differs from 0.0 and NaN from NaN of another payload)."""
    a = np.asarray(a)
    assert a.dtype == np.float32
    return a.view(np.uint32)


def _random_batches(n_in: int, seed: int) -> list[np.ndarray]:
    """Normalized-observation batches of several sizes: mostly O(1), some at the +-10 clip, some huge."""
    rng = np.random.default_rng(seed)
    out = []
    for n in (1, 2, 17, 380, 1024):
        x = rng.normal(0.0, 3.0, (n, n_in))
        x[rng.random((n, n_in)) < 0.1] = 10.0
        x[rng.random((n, n_in)) < 0.1] = -10.0
        x[rng.random((n, n_in)) < 0.02] = 1e6
        out.append(x.astype(np.float32))
    return out


def _assert_same_as_model_predict(model, batches) -> None:
    fast = sb3_deterministic_predictor(model)
    assert fast is not None
    for x in batches:
        ref, _ = model.predict(x, deterministic=True)
        got = fast(x)
        assert got.shape == ref.shape and got.dtype == ref.dtype
        np.testing.assert_array_equal(_bits(got), _bits(ref))


def test_the_shipped_models_are_all_found():
    assert len(SHIPPED_SB3) >= 4 and "ppo_es_TetherRetrieve-v0" in SHIPPED_SB3


@pytest.mark.parametrize("name", SHIPPED_SB3)
def test_a_shipped_model_takes_the_network_path_and_matches_model_predict_bit_for_bit(name):
    pol = load_policy(PRETRAINED_DIR / name)
    assert pol.net_kind == "actor_critic_mean"  # no silent fallback to model.predict for the shipped kind
    assert pol._predictor().functional  # SB3's default actor: its layers as functional calls
    n_in = pol.model.observation_space.shape[0]
    batches = _random_batches(n_in, seed=len(name))
    _assert_same_as_model_predict(pol.model, batches)


@pytest.mark.parametrize("name", ["ppo_es_TetherRetrieve-v0", "ppo_TetherDeploy-v0"])
def test_a_shipped_policy_flies_the_same_actions_as_through_model_predict(name):
    """Every step of a batched rollout: the fast policy's actions are the reference policy's, bit for bit."""
    from agents.evaluation.rollout import run_policy
    from agents.tune_classical import training_set

    pol = load_policy(PRETRAINED_DIR / name)
    ref = LearnedPolicy(pol.model, pol.obs_norm, residual=pol.residual, obs_dim=pol.obs_dim, use_model_predict=True)
    assert pol.net_kind is not None and ref.net_kind is None
    scenario = "retrieve" if "Retrieve" in name else "deploy"
    missions, rand = training_set(scenario, 4, 3)
    steps = []

    class Both:
        def predict(self, obs, deterministic=True):
            a, _ = pol.predict(obs, deterministic=deterministic)
            b, _ = ref.predict(obs, deterministic=deterministic)
            np.testing.assert_array_equal(_bits(a), _bits(b))
            steps.append(len(obs))
            return a, None

    run_policy(lambda fam: Both(), scenario, missions[:4], 2, 7, rand)
    assert len(steps) > 50


@pytest.mark.parametrize("algo, kwargs, kind", [
    ("PPO", {}, "actor_critic_mean"),
    ("A2C", {}, "actor_critic_mean"),
    ("PPO", {"use_sde": True}, "policy_predict"),
    ("SAC", {"buffer_size": 100}, "policy_predict"),
    ("TD3", {"buffer_size": 100}, "policy_predict"),
    ("DDPG", {"buffer_size": 100}, "policy_predict"),
])
def test_other_sb3_kinds_match_model_predict_bit_for_bit(algo, kwargs, kind):
    import stable_baselines3 as sb3
    import torch

    model = getattr(sb3, algo)("MlpPolicy", gym.make("TetherRetrieve-v0"), seed=0, device="cpu", **kwargs)
    assert sb3_predictor_kind(model) == kind
    # Large output weights, so that the clip (PPO, A2C) and the tanh squash saturate on some rows.
    head = model.policy.action_net if hasattr(model.policy, "action_net") else model.policy.actor.mu
    for p in head.parameters():
        with torch.no_grad():
            p.mul_(300.0)
    batches = _random_batches(model.observation_space.shape[0], seed=1)
    _assert_same_as_model_predict(model, batches)
    assert any(np.any(np.abs(model.predict(x, deterministic=True)[0]) == 1.0) for x in batches)


def test_the_network_path_leaves_the_policy_in_eval_mode_as_predict_does():
    pol = load_policy(PRETRAINED_DIR / "ppo_es_TetherRetrieve-v0")
    pol.model.policy.set_training_mode(True)
    x = _random_batches(pol.model.observation_space.shape[0], 0)[2]
    fast = sb3_deterministic_predictor(pol.model)
    fast(x)
    assert not pol.model.policy.training
    assert not any(m.training for m in pol.model.policy.modules())


def test_a_replaced_policy_object_gets_a_new_network_path():
    pol = load_policy(PRETRAINED_DIR / "ppo_es_TetherRetrieve-v0")
    other = load_policy(PRETRAINED_DIR / "ppo_TetherRetrieve-v0")
    x = _random_batches(pol.model.observation_space.shape[0], 2)[3]
    first = pol._predictor()
    pol.model.policy = other.model.policy
    assert pol._predictor() is not first
    np.testing.assert_array_equal(_bits(pol._predictor()(x)), _bits(other.model.predict(x, deterministic=True)[0]))


class _Recording:
    """Not an SB3 model: only ``predict``, which records its calls."""

    observation_space = None

    def __init__(self):
        self.calls = []

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls.append((np.array(obs), state, deterministic))
        return np.full((len(obs), 1), 0.25, dtype=np.float32), "state"


def test_anything_else_and_sampling_go_through_model_predict():
    model = _Recording()
    pol = LearnedPolicy(model)
    assert sb3_predictor_kind(model) is None and pol.net_kind is None
    x = np.zeros((3, 11), dtype=np.float32)
    a, s = pol.predict(x, state="h")
    assert s == "state" and a.shape == (3, 1) and model.calls[-1][1:] == ("h", True)
    # Sampling an SB3 model stays SB3's (its RNG draws), even where the network path exists.
    shipped = load_policy(PRETRAINED_DIR / "ppo_es_TetherRetrieve-v0")
    calls = []
    real = shipped.model.predict
    shipped.model.predict = lambda *a, **k: calls.append(k["deterministic"]) or real(*a, **k)
    obs = gym.make("TetherRetrieve-v0").reset(seed=0)[0]
    shipped.predict(obs[None].repeat(4, 0), deterministic=False)
    assert calls == [False]
    shipped.predict(obs[None].repeat(4, 0), deterministic=True)
    assert calls == [False]


def test_a_dict_observation_model_has_no_network_path():
    import stable_baselines3 as sb3
    from gymnasium import spaces

    class DictEnv(gym.Env):
        observation_space = spaces.Dict({"x": spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)})
        action_space = spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)

        def reset(self, *, seed=None, options=None):
            return {"x": np.zeros(3, dtype=np.float32)}, {}

        def step(self, action):
            return {"x": np.zeros(3, dtype=np.float32)}, 0.0, True, False, {}

    model = sb3.PPO("MultiInputPolicy", DictEnv(), n_steps=8, batch_size=8, device="cpu")
    assert sb3_predictor_kind(model) is None and sb3_deterministic_predictor(model) is None



# -- the missions decoded once per predict ----------------------------------------------------

RANGES = {
    "TetherDeploy-v0": ("deploy", dict(l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0))),
    "TetherRetrieve-v0": ("retrieve", dict(l0_range_km=(20.0, 150.0), lm_range_km=(0.5, 5.0))),
}


def _mixed_obs(env_id: str, n: int = 40, steps: int = 4) -> tuple[np.ndarray, object]:
    """Observations of ``n`` envs each flying its own drawn mission, and the family."""
    _, kw = RANGES[env_id]
    venv = gym.make_vec(env_id, num_envs=n, **kw)
    obs, _ = venv.reset(seed=11)
    for _ in range(steps):
        obs, *_ = venv.step(np.zeros((n, 1), np.float32))
    fam = venv.unwrapped.tether_params
    venv.close()
    return obs, fam


@pytest.mark.parametrize("env_id", sorted(RANGES))
@pytest.mark.parametrize("mode, base, features, units", [
    ("residual", "rate_tracking", True, "law"), ("residual", "rate_tracking", True, "equilibrium"),
    ("residual", "mission_function", False, "equilibrium"), ("residual", "length_rate", True, "law"),
    ("equilibrium", "mission_function", True, "equilibrium"), ("plain", "mission_function", True, "equilibrium"),
])
def test_a_decoded_observation_gives_the_mixer_the_same_numbers(env_id, mode, base, features, units):
    from agents.action_map import ResidualMixer

    obs, fam = _mixed_obs(env_id)
    mixer = ResidualMixer(fam, 0.3, mode, features, base, units)
    a = np.random.default_rng(0).uniform(-1.2, 1.2, (len(obs), 1)).astype(np.float32)
    for o, act in ((obs, a), (obs[3], a[3])):
        dec = mixer.decode(o)
        assert (dec.base_state is not None) == (mode == "residual")
        np.testing.assert_array_equal(_bits(mixer.augment(o, decoded=dec)), _bits(mixer.augment(o)))
        np.testing.assert_array_equal(_bits(mixer.combine(o, act, dec)), _bits(mixer.combine(o, act)))


@pytest.mark.parametrize("name", ["ppo_es_TetherRetrieve-v0", "ppo_es_TetherDeploy-v0"])
def test_one_predict_decodes_the_missions_once(name, monkeypatch):
    from agents.action_map import ResidualMixer
    from agents.loading import read_config
    from tether_env.envs import core

    shipped = load_policy(PRETRAINED_DIR / name)
    cfg = read_config(PRETRAINED_DIR / name / "config.yaml")
    obs, fam = _mixed_obs(cfg["env_id"])
    pol = LearnedPolicy(shipped.model, shipped.obs_norm, residual=ResidualMixer.from_config(fam, cfg),
                        obs_dim=shipped.obs_dim)
    ref = LearnedPolicy(shipped.model, shipped.obs_norm, residual=ResidualMixer.from_config(fam, cfg),
                        obs_dim=shipped.obs_dim, use_model_predict=True)
    expected = ref.predict(obs)[0]
    calls = []
    decode = core.mission_params_from_obs
    monkeypatch.setattr(core, "mission_params_from_obs", lambda o, p: calls.append(np.shape(o)) or decode(o, p))
    for _ in range(3):
        a, _ = pol.predict(obs)
        np.testing.assert_array_equal(_bits(a), _bits(expected))
    # Features, action map and base law share one decode (three before); the same rows again come
    # from the base law's kept rows, without a decode.
    assert calls == [obs.shape]


# -- the law's split of a batch by gain set, kept while the missions stay ----------------------


def _reference_law(pol, state: np.ndarray, mission) -> np.ndarray:
    """RateTrackingPolicy.law as it was: the entries and masks recomputed on every call."""
    from agents.rate_tracking import rate_tracking_tension_hat

    idx = pol.entry_index(mission.l0_km, mission.lm_km)
    entries = pol.entries()
    shape = state[0].shape
    lam_m = np.broadcast_to(np.asarray(mission.lam_m, dtype=float), shape)
    t_max = np.broadcast_to(np.asarray(mission.tension_max_hat, dtype=float), shape)
    t_hat = np.empty(shape)
    for k in np.unique(idx):
        rows = idx == k
        t_hat[rows] = rate_tracking_tension_hat(state[:, rows], lam_m[rows], entries[k], t_max[rows])
    return t_hat


def _counting(obj, name: str, monkeypatch) -> list:
    calls: list = []
    real = getattr(obj, name)
    monkeypatch.setattr(obj, name, lambda *a, **k: calls.append(1) or real(*a, **k))
    return calls


def _shipped_selector(fam):
    from agents.gain_selector import GainSelectorPolicy

    return GainSelectorPolicy(fam, PRETRAINED_DIR / "selector_TetherDeploy-v0" / "selector.json")


@pytest.mark.parametrize("env_id, make", [
    ("TetherRetrieve-v0", lambda fam: __import__("agents.rate_tracking").rate_tracking.RateTrackingPolicy(fam)),
    ("TetherDeploy-v0", lambda fam: __import__("agents.rate_tracking").rate_tracking.RateTrackingPolicy(fam)),
    ("TetherDeploy-v0", _shipped_selector),
])
def test_the_law_splits_a_decoded_batch_once_while_its_missions_stay(env_id, make, monkeypatch):
    from tether_env.envs import core

    obs, fam = _mixed_obs(env_id, n=60)
    pol = make(fam)
    state, mp = pol.state_and_mission(obs)
    assert isinstance(mp, core.MissionBatch) and not mp.l0_km.flags.writeable
    assert len(np.unique(pol.entry_index(mp.l0_km, mp.lm_km))) > 1  # several gain sets: the masked path
    expected = _reference_law(pol, state, mp)
    calls = _counting(pol, "entry_index", monkeypatch)
    for _ in range(4):
        np.testing.assert_array_equal(pol.law(state, mp).view(np.uint64), expected.view(np.uint64))
        again = pol.state_and_mission(obs)[1]
        assert again is mp  # the decoder keeps its batch while the rows' missions stay
    assert len(calls) == 1
    # Another mission on one row: a new batch, a new split.
    other = obs.copy()
    other[0, 9:] = obs[1, 9:]
    state2, mp2 = pol.state_and_mission(other)
    assert mp2 is not mp
    got = pol.law(state2, mp2)
    assert len(calls) == 2
    np.testing.assert_array_equal(got.view(np.uint64), _reference_law(pol, state2, mp2).view(np.uint64))


def test_a_writeable_mission_batch_is_not_kept():
    """A batch that may change in place (a TetherBatch's own) is split again on every call."""
    from agents.rate_tracking import RateTrackingPolicy
    from tether_env.envs import core

    obs, fam = _mixed_obs("TetherRetrieve-v0", n=60)
    pol = RateTrackingPolicy(fam)
    state, frozen = pol.state_and_mission(obs)
    mp = core.MissionBatch.from_fields(fam, {k: np.array(getattr(frozen, k)) for k in core.MISSION_FIELDS})
    first = pol.law(state, mp)
    np.testing.assert_array_equal(first, _reference_law(pol, state, mp))
    # Move every mission into the first row's gain set, with its target near each tether's length
    # (the far-off taper saturates), in place: the law must follow.
    for k in core.MISSION_FIELDS:
        getattr(mp, k)[:] = getattr(mp, k)[0]
    mp.lam_m[:] = 1.01 * state[0]
    moved = pol.law(state, mp)
    np.testing.assert_array_equal(moved.view(np.uint64), _reference_law(pol, state, mp).view(np.uint64))
    assert not np.array_equal(moved, first)


def test_entries_of_equal_gains_run_as_one_group_with_the_same_numbers():
    """The shipped retrieval regions fly one gain set: one call of the law for the whole batch, the
    bits of the law split by entry; a set that differs keeps its own group."""
    import dataclasses

    from agents.rate_tracking import RateTrackingPolicy, load_tuned_regions, load_tuned_schedule

    obs, fam = _mixed_obs("TetherRetrieve-v0", n=80)
    shipped = RateTrackingPolicy(fam)
    state, mp = shipped.state_and_mission(obs)
    assert len(np.unique(shipped.entry_index(mp.l0_km, mp.lm_km))) > 1
    assert shipped._plan(mp, state[0].shape)[1] is None  # one group
    np.testing.assert_array_equal(shipped.law(state, mp).view(np.uint64), _reference_law(shipped, state, mp).view(np.uint64))
    # The same regions, the first with other gains: two groups, still the split law's bits.
    regions = load_tuned_regions("retrieve")
    (l0, lm, g0), rest = regions[-1], regions[:-1]
    pol = RateTrackingPolicy(fam, load_tuned_schedule("retrieve"), rest + [(l0, lm, dataclasses.replace(g0, c=0.4))])
    _, rows = pol._plan(mp, state[0].shape)
    assert rows is not None and len(np.unique(rows.c)) == 2
    np.testing.assert_array_equal(pol.law(state, mp).view(np.uint64), _reference_law(pol, state, mp).view(np.uint64))


def test_the_law_is_elementwise_to_the_bit():
    """The premise of running entries of equal gains as one group (and of every batched rollout): a
    row's tension is the same bits whichever rows share its call."""
    from agents.rate_tracking import load_tuned_regions, load_tuned_schedule, rate_tracking_tension_hat

    rng = np.random.default_rng(5)
    n = 4099
    state = np.stack([rng.uniform(0.01, 50.0, n), rng.normal(0, 0.5, n), rng.normal(0, 0.5, n),
                      rng.normal(0, 0.5, n), rng.normal(0, 0.3, n), rng.normal(0, 0.5, n)])
    lam_m, t_max = rng.uniform(0.5, 40.0, n), rng.uniform(1.0, 100.0, n)
    sets = [g for *_, g in load_tuned_regions("retrieve")[:1]] + [g for _, g in load_tuned_schedule("deploy")]
    for g in sets:
        whole = rate_tracking_tension_hat(state, lam_m, g, t_max).view(np.uint64)
        for frac in (0.003, 0.3, 0.9):
            m = rng.random(n) < frac
            part = rate_tracking_tension_hat(state[:, m], lam_m[m], g, t_max[m]).view(np.uint64)
            np.testing.assert_array_equal(part, whole[m])
        for i in range(0, n, 409):
            one = rate_tracking_tension_hat(state[:, i:i + 1].copy(), lam_m[i:i + 1].copy(), g, t_max[i:i + 1].copy())
            assert one.view(np.uint64)[0] == whole[i]


def test_a_hooked_module_is_called_as_sb3_calls_it():
    """Forward hooks (on a layer, a pre-hook on an activation, or global) change what model.predict
    gives; the network path then calls the modules, and stays bit for bit model.predict's."""
    import torch

    pol = load_policy(PRETRAINED_DIR / "ppo_es_TetherRetrieve-v0")
    p = pol.model.policy
    x = _random_batches(pol.model.observation_space.shape[0], 4)[3]
    fast = sb3_deterministic_predictor(pol.model)
    plain = fast(x)
    hooks = [p.action_net.register_forward_hook(lambda m, i, o: o * 0.5),
             p.mlp_extractor.policy_net[1].register_forward_pre_hook(lambda m, i: (i[0] * 2.0,))]
    try:
        ref = pol.model.predict(x, deterministic=True)[0]
        assert not np.array_equal(ref, plain)
        np.testing.assert_array_equal(_bits(fast(x)), _bits(ref))
    finally:
        for h in hooks:
            h.remove()
    g = torch.nn.modules.module.register_module_forward_hook(lambda m, i, o: o + 0.01 if isinstance(m, torch.nn.Linear) else o)
    try:
        ref = pol.model.predict(x, deterministic=True)[0]
        assert not np.array_equal(ref, plain)
        np.testing.assert_array_equal(_bits(fast(x)), _bits(ref))
    finally:
        g.remove()
    np.testing.assert_array_equal(_bits(fast(x)), _bits(plain))


# -- the evaluation runner's loop --------------------------------------------------------------


def _reference_run_policy(make_policy, scenario, missions, n_starts, seed, randomize=None, deadline_min=None):
    """agents.evaluation.rollout.run_policy's loop as it was: every array indexed by the alive rows."""
    from agents.evaluation.missions import family_params
    from agents.evaluation.scores import box_distance
    from tether_env.envs.tether_vector import TetherBatch

    fam = family_params(scenario, randomize, deadline_min)
    ms = [{"l0_km": m[0], "lm_km": m[1]} for m in missions for _ in range(n_starts)]
    n = len(ms)
    b = TetherBatch(fam, n)
    b.seed_envs(list(range(n)), [seed + i for i in range(n)])
    b.reset_envs(np.arange(n), missions=ms)
    pol = make_policy(fam)
    alive = np.ones(n, dtype=bool)
    t_end, ok, reason = np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64)
    closest = np.full(n, np.inf)
    if deadline_min is not None:
        hold = np.full((fam.hold_steps, n), np.inf)
    with np.errstate(all="ignore"):
        while alive.any():
            idx = np.flatnonzero(alive)
            a = np.asarray(pol.predict(b.obs[idx], deterministic=True)[0]).reshape(len(idx), -1)[:, 0]
            _, term, trunc = b.step(a, idx)
            d = box_distance(b.state[:, idx], b._params(idx))
            if deadline_min is None:
                closest[idx] = np.minimum(closest[idx], d)
            else:
                hold[b.steps[idx] % fam.hold_steps, idx] = d
                closest[idx] = np.minimum(closest[idx], hold[:, idx].max(axis=0))
            end = idx[term | trunc]
            t_end[end] = b.steps[end] * fam.control_interval_min
            ok[end] = b.success[end]
            reason[end] = b.reason[end]
            alive[end] = False
    return [(bool(ok[i]), float(t_end[i]), int(reason[i]), float(closest[i])) for i in range(n)]


@pytest.mark.parametrize("scenario, deadline_min, learned", [
    ("retrieve", None, True), ("deploy", None, False), ("deploy", 60.0, False), ("retrieve", 150.0, False),
])
def test_run_policy_gives_the_results_of_its_loop_indexed_by_the_alive_rows(scenario, deadline_min, learned):
    from agents.evaluation.rollout import run_policy
    from agents.rate_tracking import RateTrackingPolicy
    from agents.tune_classical import training_set

    missions, rand = training_set(scenario, 3, 2)
    make = _shipped_es_factory(LearnedPolicy) if learned else RateTrackingPolicy
    got = run_policy(make, scenario, missions, 2, 40, rand, deadline_min=deadline_min)
    want = _reference_run_policy(make, scenario, missions, 2, 40, rand, deadline_min=deadline_min)
    assert got == want
    assert len({r[1] for r in got}) > 1  # episodes end at different steps: the whole and the indexed step


def _shipped_es_factory(cls):
    """A policy factory (``make(family)``) of the shipped retrieval ES model's network as ``cls``."""
    from agents.action_map import ResidualMixer
    from agents.loading import read_config

    shipped = load_policy(PRETRAINED_DIR / "ppo_es_TetherRetrieve-v0")
    cfg = read_config(PRETRAINED_DIR / "ppo_es_TetherRetrieve-v0" / "config.yaml")

    def make(fam):
        return cls(shipped.model, shipped.obs_norm, residual=ResidualMixer.from_config(fam, cfg), obs_dim=shipped.obs_dim)
    return make


@pytest.mark.parametrize("scenario, deadline_min, learned", [
    ("retrieve", None, True), ("deploy", None, False), ("retrieve", 60.0, False),
])
def test_parts_flown_in_one_batch_give_each_part_its_own_run(scenario, deadline_min, learned):
    """run_parts flies missions, randomized paper starts and the exact start in one env batch; each
    part's results are those of its own run_policy, bit for bit (a learned policy is called on each
    part's rows alone)."""
    from agents.evaluation.missions import PAPER_RANDOMIZE, paper_case
    from agents.evaluation.rollout import Part, run_parts, run_policy
    from agents.rate_tracking import RateTrackingPolicy
    from agents.tune_classical import training_set

    missions, rand = training_set(scenario, 5, 2)
    calls = []

    class Counted(LearnedPolicy):
        def predict(self, observation, *args, **kwargs):
            calls.append(len(observation))
            return super().predict(observation, *args, **kwargs)

    make = _shipped_es_factory(Counted) if learned else RateTrackingPolicy
    paper = [paper_case(scenario)]
    parts = [Part(missions, 1, 2, rand), Part(paper, 3, 502, PAPER_RANDOMIZE[scenario]),
             Part(paper, 1, 2, {k: 0.0 for k in rand})]
    got = run_parts(make, scenario, parts, deadline_min)
    if learned:
        assert max(calls) <= len(missions)  # never the parts' rows pooled
    for res, part in zip(got, parts):
        assert res == run_policy(make, scenario, part.missions, part.n_starts, part.seed, part.randomize,
                                 deadline_min=deadline_min)
    with pytest.raises(ValueError, match="parts is empty"):
        run_parts(make, scenario, [])


# -- the rows of an earlier decode serve a batch of some of its rows ----------------------------


def _core_state_and_mission(pol, obs):
    from agents.mission_function import LAMBDA_FLOOR
    from tether_env.envs import core

    state, mp = core.state_and_mission_from_obs(np.asarray(obs, dtype=np.float64), pol.params)
    state[0] = np.maximum(state[0], LAMBDA_FLOOR)
    return state, mp


def _assert_same_missions(a, b) -> None:
    from tether_env.envs import core

    assert type(a) is type(b)
    for k in core.MISSION_FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(a, k)).view(np.uint64), np.asarray(getattr(b, k)).view(np.uint64))


@pytest.mark.parametrize("env_id", sorted(RANGES))
def test_a_batch_of_some_rows_takes_their_decoded_missions_with_the_decoders_bits(env_id, monkeypatch):
    """As episodes leave a rollout's batch, the law serves the remaining rows from its last decode:
    the same state and mission bits as decoding them, and no decode; a new mission decodes again."""
    from agents.rate_tracking import RateTrackingPolicy
    from tether_env.envs import core

    obs, fam = _mixed_obs(env_id, n=60)
    obs = np.concatenate([obs, obs[:20]])  # rows that share a mission, as the starts of one mission do
    pol = RateTrackingPolicy(fam)
    first = pol.state_and_mission(obs)[1]
    assert isinstance(first, core.MissionBatch)
    decodes = []
    real = core.mission_params_from_obs
    monkeypatch.setattr(core, "mission_params_from_obs", lambda o, p: decodes.append(len(o)) or real(o, p))
    rng = np.random.default_rng(3)
    rows = np.arange(len(obs))
    while rows.size > 2:
        rows = np.sort(rng.choice(rows, rows.size - int(rng.integers(1, 6)), replace=False))
        o = obs[rows] + np.float32(0.0)
        state, mp = pol.state_and_mission(o)
        if len(np.unique(o[:, 9:], axis=0)) == 1:  # one mission: the decoder's TaskParams
            decodes.clear()
            continue
        assert pol.state_and_mission(o)[1] is mp  # the same rows again: the same object
        n = len(decodes)
        want_state, want_mp = _core_state_and_mission(pol, o)
        decodes[n:] = []
        np.testing.assert_array_equal(state.view(np.uint64), want_state.view(np.uint64))
        _assert_same_missions(mp, want_mp)
        np.testing.assert_array_equal(pol.law(state, mp).view(np.uint64), _reference_law(pol, want_state, want_mp).view(np.uint64))
    assert decodes == []
    # One mission left: the decoder's TaskParams, as before.
    one = obs[[0, 60]]
    assert isinstance(pol.state_and_mission(one)[1], core.TaskParams) and decodes == [2]
    # A row flying a mission the kept rows do not: decoded.
    other = obs[:5].copy()
    other[0, 10] = np.float32(np.log(3.3 if env_id == "TetherRetrieve-v0" else 33.0))
    _, mp = pol.state_and_mission(other)
    assert decodes[-1] == 5
    _assert_same_missions(mp, _core_state_and_mission(pol, other)[1])


def test_the_kept_rows_path_refuses_what_the_decoder_refuses():
    from agents.rate_tracking import RateTrackingPolicy

    obs, fam = _mixed_obs("TetherRetrieve-v0", n=10)
    pol = RateTrackingPolicy(fam)
    pol.state_and_mission(obs)
    bad = obs[:6].copy()
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="observation must be finite"):
        pol.state_and_mission(bad)
    bad = obs[:6].copy()
    bad[2, 0] = -0.5
    with pytest.raises(ValueError, match=r"observation\[0\] = l / max\(l0, lm\) must be >= 0"):
        pol.state_and_mission(bad)


def test_the_selector_keeps_its_choices_for_the_missions_it_answered_for(monkeypatch):
    """Rows leaving the batch do not ask the selector's network again; the kept choices are the
    ones it gives on the smaller batch; an unseen mission asks it on the whole batch."""
    obs, fam = _mixed_obs("TetherDeploy-v0", n=80)
    pol = _shipped_selector(fam)
    _, mp = pol.state_and_mission(obs)
    first = pol.entry_index(mp.l0_km, mp.lm_km)
    assert len(np.unique(first)) > 1
    calls = _counting(pol.selector, "choose", monkeypatch)
    rng = np.random.default_rng(8)
    rows = np.arange(len(obs))
    for _ in range(6):
        rows = np.sort(rng.choice(rows, rows.size - 9, replace=False))
        got = pol.entry_index(mp.l0_km[rows], mp.lm_km[rows])
        np.testing.assert_array_equal(got, first[rows])
    assert len(calls) == 0
    np.testing.assert_array_equal(pol.selector.choose(mp.l0_km[rows], mp.lm_km[rows]), first[rows])
    l0, lm = mp.l0_km[rows].copy(), mp.lm_km[rows].copy()
    lm[0] *= 1.01
    pol.entry_index(l0, lm)
    assert len(calls) == 2


def _all_shipped_gain_sets():
    from agents.gain_selector import GainSelector
    from agents.rate_tracking import load_tuned_regions, load_tuned_schedule

    sets = []
    for sc in ("deploy", "retrieve"):
        sets += [g for _, g in load_tuned_schedule(sc)] + [g for *_, g in load_tuned_regions(sc)]
    sets += GainSelector.load(PRETRAINED_DIR / "selector_TetherDeploy-v0" / "selector.json").entries
    return sets


@pytest.mark.parametrize("with_t_max", [True, False])
def test_the_per_row_law_gives_each_row_its_sets_bits(with_t_max):
    """rate_tracking_tension_hat_rows on rows of every shipped gain set (every branch of the law:
    phi_off, phi_a0, the gate, the hold and the braking curve) gives each row the bits of the scalar
    law with its own set."""
    from agents.rate_tracking import GainRows, rate_tracking_tension_hat, rate_tracking_tension_hat_rows

    sets = _all_shipped_gain_sets()
    assert {"phi_off", "phi_a0", "kp", "hold_frac", "brake_frac"} <= {
        k for g in sets for k in ("phi_off", "phi_a0", "kp", "hold_frac", "brake_frac") if getattr(g, k) > 0}
    rng = np.random.default_rng(11)
    n = 6000
    lam_m = np.exp(rng.uniform(np.log(0.5), np.log(60.0), n))
    state = np.stack([lam_m * np.exp(rng.uniform(-3.0, 3.0, n)), rng.normal(0, 0.3, n) * lam_m, rng.normal(0, 0.6, n),
                      rng.normal(0, 0.6, n), rng.normal(0, 0.3, n), rng.normal(0, 0.6, n)])
    t_max = rng.uniform(1.0, 3000.0, n) if with_t_max else None
    idx = rng.integers(0, len(sets), n)
    got = rate_tracking_tension_hat_rows(state, lam_m, GainRows(sets, idx), t_max)
    want = np.empty(n)
    for k in range(len(sets)):
        m = idx == k
        want[m] = rate_tracking_tension_hat(state[:, m], lam_m[m], sets[k], None if t_max is None else t_max[m])
    np.testing.assert_array_equal(got.view(np.uint64), want.view(np.uint64))
    assert np.isfinite(got).all()
    if with_t_max:
        assert np.any(got == 0.0)  # some rows coast along the braking curve


def test_a_plain_mixer_without_features_decodes_nothing(monkeypatch):
    """Neither its features nor its action map read a mission, so its predict decodes none (and does
    not refuse mission entries it never reads), as before the shared decode."""
    from agents.action_map import ResidualMixer
    from tether_env.envs import core

    obs, fam = _mixed_obs("TetherRetrieve-v0", n=4)
    mixer = ResidualMixer(fam, 0.0, "plain", features=False)
    calls = []
    monkeypatch.setattr(core, "mission_params_from_obs", lambda o, p: calls.append(1))
    obs[:, 10] = np.float32(40.0)  # not a mission length at all
    pol = LearnedPolicy(_Recording(), residual=mixer)
    a, _ = pol.predict(obs)
    np.testing.assert_array_equal(a, np.full((4, 1), 0.25, dtype=np.float32))
    assert calls == []


def _reference_features(mixer, raw_obs):
    """ResidualMixer.feature_columns as it was: every mission quantity recomputed, np.stack."""
    obs = np.asarray(raw_obs, dtype=np.float32)
    mp = mixer._mission(obs)
    lam = np.maximum(obs[..., 0].astype(np.float64) * mp.lam_ref, 1e-9)
    f1 = np.log(lam / mp.lam_m) / np.log(np.maximum(mp.l0_km, mp.lm_km) / np.minimum(mp.l0_km, mp.lm_km))
    f2 = np.arcsinh(np.clip(obs[..., 2].astype(np.float64) / lam, -1e6, 1e6))
    return np.stack(np.broadcast_arrays(f1, f2), axis=-1).astype(np.float32)


@pytest.mark.parametrize("env_id", sorted(RANGES))
def test_the_features_keep_their_bits_and_follow_a_mission_changed_in_place(env_id):
    from agents.action_map import DecodedObs, ResidualMixer
    from tether_env.envs import core

    obs, fam = _mixed_obs(env_id, n=50)
    mixer = ResidualMixer(fam, 0.3, "residual", True, "rate_tracking", "law")
    dec = mixer.decode(obs)
    for _ in range(2):  # the second call reads the kept length ratios
        np.testing.assert_array_equal(_bits(mixer.feature_columns(obs, dec)), _bits(_reference_features(mixer, obs)))
    for row in (obs[7], obs[:1]):
        np.testing.assert_array_equal(_bits(mixer.feature_columns(row)), _bits(_reference_features(mixer, row)))
    # A writeable batch is never kept: changed in place, the features follow it.
    mp = core.MissionBatch.from_fields(fam, {k: np.array(getattr(dec.mission, k)) for k in core.MISSION_FIELDS})
    first = mixer.feature_columns(obs, DecodedObs(dec.obs, mp))
    mp.lm_km[:] = mp.lm_km * 1.5
    moved = mixer.feature_columns(obs, DecodedObs(dec.obs, mp))
    assert not np.array_equal(first[:, 0], moved[:, 0])
    want = np.log(np.maximum(dec.obs[:, 0] * mp.lam_ref, 1e-9) / mp.lam_m) / np.log(
        np.maximum(mp.l0_km, mp.lm_km) / np.minimum(mp.l0_km, mp.lm_km))
    np.testing.assert_array_equal(_bits(moved[:, 0]), _bits(want.astype(np.float32)))
