"""The learned gain selector (agents/gain_selector.py): its network, its policy and its fit."""

from __future__ import annotations

import numpy as np
import pytest

from agents.evaluation.missions import PAPER_RANDOMIZE, training_set
from agents.evaluation.rollout import run_law, run_policy
from agents.evaluation.scores import FAIL_EXTRA_MIN
from agents.gain_selector import GainSelector, GainSelectorPolicy, mission_features
from agents.harness.selector import check_fit_args, episode_costs, fit_selector
from agents.rate_tracking import RateTrackingPolicy
from tether_env.envs.core import make_params


def _entries():
    base = RateTrackingPolicy(make_params("deploy")).entries()
    return [base[0], base[-1]]  # the base gains and the paper-mission region's: far apart on the paper case


def _by_l0(entries, split_km: float = 2.0) -> GainSelector:
    """A linear selector: set 0 below ``split_km`` of l0, set 1 above (cost_0 - cost_1 = ln(l0 / split))."""
    lo, hi = np.log(0.5), np.log(5.0)
    # feature x0 = 2 (ln l0 - lo) / (hi - lo) - 1, so ln l0 = lo + (x0 + 1) (hi - lo) / 2
    a = (hi - lo) / 2
    b = lo + a - np.log(split_km)
    w = np.array([[a, 0.0], [0.0, 0.0]])  # cost_0 = a x0 + b, cost_1 = 0
    return GainSelector("deploy", entries, [w], [np.array([b, 0.0])], cost_scale_min=1.0)


def test_features_map_the_mission_ranges_onto_the_unit_square():
    x = mission_features("deploy", [0.5, 5.0, np.sqrt(2.5)], [20.0, 150.0, np.sqrt(3000.0)])
    np.testing.assert_allclose(x, [[-1, -1], [1, 1], [0, 0]], atol=1e-12)
    x = mission_features("retrieve", 20.0, 5.0)
    np.testing.assert_allclose(x, [[-1, 1]], atol=1e-12)


def test_choice_follows_the_predicted_costs():
    sel = _by_l0(_entries())
    l0 = np.array([0.6, 1.9, 2.1, 4.9])
    np.testing.assert_array_equal(sel.choose(l0, 50.0), [0, 0, 1, 1])
    assert sel.choose(1.0, 100.0).shape == ()
    c = sel.predict_cost_min(l0, 50.0)
    np.testing.assert_allclose(c[:, 0] - c[:, 1], np.log(l0 / 2.0), atol=1e-12)


def test_save_and_load_round_trip_exactly_and_bad_files_are_refused(tmp_path):
    sel = _by_l0(_entries())
    sel.record = {"seed": 3}
    p = tmp_path / "selector.json"
    sel.save(p)
    back = GainSelector.load(p)
    assert back.entries == sel.entries and back.record == {"seed": 3} and back.scenario == "deploy"
    for a, b in zip(back.weights + back.biases, sel.weights + sel.biases):
        np.testing.assert_array_equal(a, b)
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="bad.json.*not a gain selector"):
        GainSelector.load(tmp_path / "bad.json")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ValueError, match="cannot (read|parse) .*junk.json"):
        GainSelector.load(tmp_path / "junk.json")
    d = sel.to_dict()
    with pytest.raises(ValueError, match="2 costs for 3 gain sets"):
        GainSelector.from_dict({**d, "entries": d["entries"] + d["entries"][:1]})
    with pytest.raises(ValueError, match="finite"):
        GainSelector.from_dict({**d, "biases": [[float("nan"), 0.0]]})
    with pytest.raises(ValueError, match="do not take 2 inputs"):
        GainSelector.from_dict({**d, "weights": [[[0.0, 1.0]]]})
    with pytest.raises(ValueError, match="scenario"):
        GainSelector.from_dict({**d, "scenario": "orbit"})
    with pytest.raises(ValueError, match="not a gain selector"):
        GainSelector.from_dict({"scenario": "deploy"})


def test_the_policy_flies_each_row_on_the_chosen_gains_exactly():
    entries = _entries()
    sel = _by_l0(entries)
    missions, rand = training_set("deploy", 6, 7000)
    got = run_policy(lambda fam: GainSelectorPolicy(fam, sel), "deploy", missions, 1, 7000, rand)
    pick = sel.choose(np.array([m[0] for m in missions]), np.array([m[1] for m in missions]))
    assert set(pick.tolist()) == {0, 1}
    for k in (0, 1):
        alone = run_law(entries[k], "deploy", missions, 1, 7000, rand)
        for i in np.flatnonzero(pick == k):
            assert got[i] == alone[i]
    with pytest.raises(ValueError, match="fitted for 'deploy'"):
        GainSelectorPolicy(make_params("retrieve"), sel)


def test_the_policy_reuses_its_choice_only_for_the_same_missions():
    sel = _by_l0(_entries())
    pol = GainSelectorPolicy(make_params("deploy"), sel)
    l0, lm = np.array([0.6, 4.9, 1.9]), np.full(3, 50.0)
    np.testing.assert_array_equal(pol.entry_index(l0, lm), [0, 1, 0])
    np.testing.assert_array_equal(pol.entry_index(l0, lm), [0, 1, 0])
    np.testing.assert_array_equal(pol.entry_index(l0[1:], lm[1:]), [1, 0])  # a row left the batch
    l0[2] = 2.1  # the caller's array changed in place
    np.testing.assert_array_equal(pol.entry_index(l0, lm), [0, 1, 1])
    assert pol.entry_index(1.0, 100.0).shape == ()


def test_episode_costs_are_the_mission_times_or_the_failure_cost():
    entries = _entries()
    missions = [(1.0, 100.0), (4.8, 25.0), (1.0, 100.0)]
    widths = [PAPER_RANDOMIZE["deploy"]] * 2 + [{k: 0.0 for k in PAPER_RANDOMIZE["deploy"]}]
    cost = episode_costs(entries, "deploy", missions, [11, 12, 13], widths)
    fail = make_params("deploy").max_time_min + FAIL_EXTRA_MIN
    for k, g in enumerate(entries):
        for i in range(3):
            (ok, t, *_), = run_policy(lambda fam: RateTrackingPolicy(fam, g), "deploy", [missions[i]], 1, 0, widths[i],
                                         seeds=[11 + i])
            assert cost[i, k] == (t if ok else fail)
    # The exact paper start: the paper-mission gains are faster than the base gains.
    assert cost[2, 1] < cost[2, 0] < fail
    with pytest.raises(ValueError, match="one seed and one start width"):
        episode_costs(entries, "deploy", missions, [1, 2], widths)


def test_the_fit_learns_a_known_split_deterministically_and_keeps_the_best_check():
    rng = np.random.default_rng(0)
    l0 = np.exp(rng.uniform(np.log(0.5), np.log(5.0), 400))
    lm = np.exp(rng.uniform(np.log(20.0), np.log(150.0), 400))
    cost = np.stack([np.where(l0 < 2.0, 60.0, 120.0), np.where(l0 < 2.0, 120.0, 60.0)], axis=1)
    entries = _entries()
    seen = []

    def check(sel, step):
        seen.append(step)
        return -step if step <= 400 else 0.0  # the best check is step 400

    sel, rows = fit_selector("deploy", entries, l0, lm, cost, seed=1, hidden=[16], epochs=600, lr=1e-2, check_every=200,
                             check=check)
    assert seen == [200, 400, 600] and [r["step"] for r in rows] == seen and sel.record == {"step": 400}
    last, _ = fit_selector("deploy", entries, l0, lm, cost, seed=1, hidden=[16], epochs=600, lr=1e-2, check_every=200)
    again, _ = fit_selector("deploy", entries, l0, lm, cost, seed=1, hidden=[16], epochs=600, lr=1e-2, check_every=200)
    for a, b in zip(last.weights + last.biases, again.weights + again.biases):
        np.testing.assert_array_equal(a, b)
    test_l0 = np.array([0.6, 1.0, 1.5, 2.7, 3.5, 4.5])
    np.testing.assert_array_equal(last.choose(test_l0, 50.0), [0, 0, 0, 1, 1, 1])
    assert rows[-1]["train_rmse_min"] < 30.0  # well below the 60-min gap it resolves


def test_bad_fit_settings_are_refused_with_the_value():
    for kw, msg in ((dict(epochs=0), "epochs"), (dict(batch_size=1.5), "batch_size"), (dict(check_every=True), "check_every"),
                    (dict(hidden=[]), "hidden"), (dict(hidden=[8, 0]), "hidden"), (dict(lr=float("nan")), "lr")):
        args = dict(hidden=[8], epochs=10, lr=1e-3, batch_size=8, check_every=5)
        args.update(kw)
        with pytest.raises(ValueError, match=msg):
            check_fit_args(**args)
    entries = _entries()
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        fit_selector("deploy", entries, np.ones(3), np.ones(3), np.ones((3, 3)))
    with pytest.raises(ValueError, match="finite"):
        fit_selector("deploy", entries, np.ones(2), np.ones(2), np.array([[1.0, np.inf], [1.0, 2.0]]))


def test_load_refuses_a_deeply_nested_or_huge_file_with_a_value_error(tmp_path):
    from agents.gain_selector import GainSelector

    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100000 + "]" * 100000)  # json.loads would raise RecursionError
    with pytest.raises(ValueError, match="nested"):
        GainSelector.load(deep)
    with pytest.raises(ValueError, match="does not exist"):
        GainSelector.load(tmp_path / "missing.json")
