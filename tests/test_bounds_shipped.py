"""The shipped bound tables (agents/pretrained/bounds/): every row's schedule flies on the env to a
success at its bound, the rows are the evaluation sets' starts, and the shipped comparisons carry
exactly the table's bounds."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agents import optimal
from agents.evaluation.sets import eval_sets
from agents.harness.report import optimality_gap
from agents.loading import PRETRAINED_DIR, shipped_policy_names

#: Starts with a shipped bound, of the 50 of each env's evaluation sets (50: the table is complete).
SHIPPED_ROWS = {"TetherDeploy-v0": 50, "TetherRetrieve-v0": 50}


@pytest.fixture(scope="module", params=optimal.ENV_IDS)
def shipped(request):
    env_id = request.param
    path = optimal.shipped_bounds_path(env_id)
    assert path.is_file(), f"{path} is missing: python -m agents.optimal --env {env_id} --eval-sets --out DIR"
    return env_id, json.loads(path.read_text()), optimal.eval_starts(env_id)


def test_the_table_holds_the_eval_starts(shipped):
    env_id, table, starts = shipped
    keys = {st.key() for _, _, st in starts}
    assert len(starts) == 50 and set(table["starts"]) <= keys
    assert len(table["starts"]) == SHIPPED_ROWS[env_id] and table["complete"] == (SHIPPED_ROWS[env_id] == 50)
    assert table["constraints"] == {"theta_max_deg": optimal.THETA_MAX_DEG, "box_margin": optimal.BOX_MARGIN,
                                    "limit_margin": optimal.LIMIT_MARGIN}


def test_every_schedule_flies_to_its_bound_within_the_constraints(shipped):
    """Each schedule, flown on the env's own step, succeeds at the bound (within one control
    interval) with every margin >= 0; the bound is at most the law's time, above its bracket's
    infeasible end."""
    env_id, table, starts = shipped
    for name, ep, st in starts:
        row = table["starts"].get(st.key())
        if row is None:
            continue
        assert row["t_opt_min"] is not None, (name, ep, row.get("solver_status"))
        f = optimal.fly_schedule(env_id, st, row["actions"])
        assert f.success and f.min_margin >= 0, (name, ep, f.reason)
        assert abs(f.t_end_min - row["t_opt_min"]) <= st.params.control_interval_min + 1e-9
        assert row["law_t_min"] is None or row["t_opt_min"] <= row["law_t_min"] + 1e-9  # None: the law fails
        assert row["bracket_min"][0] is None or row["bracket_min"][0] < row["t_opt_min"]


@pytest.mark.parametrize("model", shipped_policy_names())
def test_the_shipped_comparisons_carry_the_tables_bounds(model):
    comp = json.loads((PRETRAINED_DIR / model / "comparison.json").read_text())
    table = optimal.load_bounds(comp["env_id"])
    for name, s in comp["sets"].items():
        es = eval_sets(comp["env_id"], comp["env_kwargs"], [name], n_episodes=s["n_episodes"],
                       n_missions=s["n_episodes"])[name]
        want = optimal.set_bounds(comp["env_id"], es, table)
        if any(b is not None for b in want):
            assert s["time_optimal"]["t_opt_min"] == want, (model, name)
            for p in s["policies"].values():
                assert p["optimality_gap"]["n"] <= s["time_optimal"]["n_bounded"]
        else:
            assert "time_optimal" not in s


@pytest.mark.parametrize("model", shipped_policy_names())
def test_every_seed_of_a_shipped_model_has_its_gap_and_the_summary_its_ci(model):
    d = PRETRAINED_DIR / model
    comp = json.loads((d / "comparison.json").read_text())
    summary = json.loads((d / "summary.json").read_text())
    files = sorted(d.glob("comparison_seed*.json"))
    assert len(files) == len(summary["seeds"]) - 1 >= 2
    learned = comp["sets"]["randomized"]["paired"]["learned"]
    for name, s in comp["sets"].items():
        per_seed = [s["policies"][learned]["optimality_gap"]["mean"]]
        for f in files:
            other = json.loads(f.read_text())["sets"][name]
            assert other["time_optimal"] == s["time_optimal"], (f, name)
            eps = other["policies"][learned]["episodes"]
            assert other["policies"][learned]["optimality_gap"] == optimality_gap(eps, s["time_optimal"]["t_opt_min"])
            per_seed.append(other["policies"][learned]["optimality_gap"]["mean"])
        m = summary["metrics"][f"{name}_optimality_gap"]
        assert m["n"] == len(summary["seeds"])
        assert sorted(m["per_seed"].values()) == pytest.approx(sorted(per_seed))
        assert m["mean"] == pytest.approx(np.mean(per_seed))
        assert m["ci_low"] <= m["mean"] <= m["ci_high"]
