"""The time-optimal bound of every evaluation start: the starts and their keys, the table's build and
resume, and the gap in the comparisons."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from agents import optimal
from agents.evaluation.sets import eval_sets
from agents.harness.report import build_comparison, comparison_markdown, optimality_gap

ENV_IDS = optimal.ENV_IDS


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_the_eval_starts_are_every_episode_once(env_id):
    starts = optimal.eval_starts(env_id)
    keys = [st.key() for _, _, st in starts]
    assert len(keys) == len(set(keys)) == 1 + 9 + 40  # the paper case is the randomized set's episode 0
    assert [(n, e) for n, e, _ in starts[:2]] == [("paper", 0), ("randomized", 1)]
    sets = eval_sets(env_id, None)
    assert optimal.set_bounds(env_id, sets["randomized"], {keys[0]: {"t_opt_min": 1.5}}) == [1.5] + [None] * 9
    # a mission-set start is the env's own reset of that scenario
    name, ep, st = starts[-1]
    assert name == "missions" and ep == 39
    sc = sets["missions"].scenarios[ep]
    import gymnasium as gym

    env = gym.make(env_id, **sets["missions"].env_kwargs)
    env.reset(seed=sc["seed"], options=sc["options"])
    assert tuple(float(v) for v in env.unwrapped.state) == st.state
    env.close()


def test_a_start_key_follows_the_state_and_the_control_interval():
    a = optimal.mission_start("TetherDeploy-v0")
    assert a.key() == optimal.mission_start("TetherDeploy-v0").key()
    b = optimal.mission_start("TetherDeploy-v0", control_interval_min=0.2)
    assert b.key() != a.key()
    state = list(a.state)
    state[2] = np.nextafter(state[2], 1.0)
    assert optimal.start_key(a.env_id, a.params, state) != a.key()


def test_a_claim_held_by_a_live_process_is_skipped_and_a_dead_ones_taken_over(tmp_path):
    c = tmp_path / "s.claim"
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        c.write_text(str(live.pid))
        assert optimal._claim(c) is False
    finally:
        live.kill()
        live.wait()
    assert optimal._claim(c) is True and c.read_text() == str(os.getpid())  # the holder is dead
    assert optimal._claim(c) is True  # this process's own claim
    d = tmp_path / "new.claim"
    assert optimal._claim(d) is True and d.read_text() == str(os.getpid())


@pytest.fixture(scope="module")
def short_table(tmp_path_factory):
    pytest.importorskip("casadi", reason="agents.optimal needs casadi (the 'optimal' extra)")
    st = optimal.mission_start("TetherRetrieve-v0", 5.0, 1.0, control_interval_min=1.0)
    out = tmp_path_factory.mktemp("bounds")
    path = optimal.solve_eval_starts("TetherRetrieve-v0", out, starts=[("paper", 0, st)])
    return st, out, path


def test_the_table_is_built_and_resumed(short_table):
    st, out, path = short_table
    table = json.loads(path.read_text())
    assert table["complete"] and table["n_starts"] == 1 and list(table["starts"]) == [st.key()]
    row = table["starts"][st.key()]
    assert row["t_opt_min"] == row["N_opt"] * 1.0 and row["flown"]["success"]
    assert row["t_opt_min"] <= row["law_t_min"] and len(row["actions"]) == row["N_opt"]
    assert not list((out / "starts").glob("*.claim"))
    # a second run finds the start solved and solves nothing
    before = (out / "starts" / f"{st.key()}.json").stat().st_mtime_ns
    optimal.solve_eval_starts("TetherRetrieve-v0", out, starts=[("paper", 0, st)])
    assert (out / "starts" / f"{st.key()}.json").stat().st_mtime_ns == before
    assert optimal.load_bounds("TetherRetrieve-v0", path)[st.key()]["t_opt_min"] == row["t_opt_min"]
    with pytest.raises(ValueError, match="not a version-1 bound table of TetherDeploy-v0"):
        optimal.load_bounds("TetherDeploy-v0", path)


def test_the_gap_is_over_the_episodes_that_succeed_and_have_a_bound():
    eps = [{"success": True, "mission_time_min": 60.0}, {"success": False, "mission_time_min": 200.0},
           {"success": True, "mission_time_min": 90.0}, {"success": True, "mission_time_min": 10.0}]
    g = optimality_gap(eps, [40.0, 50.0, 60.0, None])
    assert g == {"mean": pytest.approx((0.5 + 0.5) / 2), "n": 2}
    assert optimality_gap(eps[:1], [None]) == {"mean": None, "n": 0}
    with pytest.raises(ValueError, match="4 episodes but 3 bounds"):
        optimality_gap(eps, [1.0, 2.0, 3.0])


def test_the_comparison_shows_the_bound_column_and_each_gap():
    def ep(i, t, ok=True):
        return {"seed": i, "success": ok, "mission_time_min": t, "termination_reason": "success" if ok else "phi",
                "t_end_min": t, "return": 0.0, "final_mission_function": 0.0, "final_abs_theta_deg": 0.0,
                "final_abs_phi_deg": 0.0, "final_length_error_km": 0.0, "peak_tension_N": 1.0}

    info = {"description": "d", "n_episodes": 3, "seeds": [0, 2], "randomize": {}, "env_kwargs": {}}
    eps = {"ppo": [ep(0, 50.0), ep(1, 60.0), ep(2, 200.0, False)], "rate_tracking": [ep(0, 80.0), ep(1, 90.0), ep(2, 70.0)]}
    comp = build_comparison("TetherDeploy-v0", {}, {"missions": info}, {"missions": eps}, learned="ppo",
                            bounds={"missions": [40.0, None, 35.0]}, bounds_source="table.json")
    s = comp["sets"]["missions"]
    assert s["time_optimal"] == {"t_opt_min": [40.0, None, 35.0], "n_bounded": 2, "mean_t_opt_min": 37.5,
                                 "source": "table.json"}
    assert s["policies"]["ppo"]["optimality_gap"] == {"mean": pytest.approx(0.25), "n": 1}
    assert s["policies"]["rate_tracking"]["optimality_gap"]["mean"] == pytest.approx((1.0 + 1.0) / 2)
    md = comparison_markdown(comp)
    assert "| metric | ppo | rate_tracking | time_optimal |" in md
    assert "| gap to the time-optimal bound | +25.0 % (1) | +100.0 % (2) |  |" in md
    assert "| successes | 2/3 | 3/3 | 2/3 bounded |" in md
    # no bound known: no column, no gap
    plain = build_comparison("TetherDeploy-v0", {}, {"missions": info}, {"missions": eps}, bounds={"missions": [None] * 3})
    assert "time_optimal" not in plain["sets"]["missions"] and "time_optimal" not in comparison_markdown(plain)


def _seed_dir(tmp_path, model="selector_TetherDeploy-v0"):
    import shutil

    from agents.loading import PRETRAINED_DIR

    src = PRETRAINED_DIR / model
    for f in ["comparison.json", "summary.json", "summary.md", *(p.name for p in src.glob("comparison_seed*.json"))]:
        shutil.copy(src / f, tmp_path / f)
    for f in tmp_path.glob("comparison_seed*.json"):  # as they were before the bounds
        c = json.loads(f.read_text())
        c.pop("optimality_gap_definition", None)
        for s in c["sets"].values():
            s.pop("time_optimal", None)
            for p in s["policies"].values():
                p.pop("optimality_gap", None)
        f.write_text(json.dumps(c, indent=2))
    s = json.loads((tmp_path / "summary.json").read_text())
    s["metrics"] = {k: v for k, v in s["metrics"].items() if not k.endswith("_optimality_gap")}
    (tmp_path / "summary.json").write_text(json.dumps(s, indent=2))
    return tmp_path


def test_add_seed_gaps_gives_each_seed_the_bounds_and_the_summary_a_ci(tmp_path):
    from agents.harness.multiseed import add_seed_gaps

    d = _seed_dir(tmp_path)
    before = json.loads((d / "summary.json").read_text())["metrics"]
    new = add_seed_gaps(d)
    assert set(new) == {"paper_optimality_gap", "randomized_optimality_gap", "missions_optimality_gap"}
    comp = json.loads((d / "comparison.json").read_text())
    seed1 = json.loads((d / "comparison_seed1.json").read_text())
    for name in comp["sets"]:
        assert seed1["sets"][name]["time_optimal"] == comp["sets"][name]["time_optimal"]
    after = json.loads((d / "summary.json").read_text())["metrics"]
    assert {k: v for k, v in after.items() if k in before} == before  # the rest stays as it was
    assert after["missions_optimality_gap"]["per_seed"]["0"] == comp["sets"]["missions"]["policies"]["selector"]["optimality_gap"]["mean"]
    assert "missions_optimality_gap" in (d / "summary.md").read_text()


def test_add_seed_gaps_refuses_other_episodes_and_a_comparison_without_bounds(tmp_path):
    from agents.harness.multiseed import add_seed_gaps, main

    d = _seed_dir(tmp_path)
    f = d / "comparison_seed2.json"
    c = json.loads(f.read_text())
    c["sets"]["missions"]["policies"]["rate_tracking"]["episodes"][3]["lm_km"] += 1.0
    f.write_text(json.dumps(c))
    with pytest.raises(ValueError, match="missions set is not comparison.json's"):
        add_seed_gaps(d)
    comp = json.loads((d / "comparison.json").read_text())
    for s in comp["sets"].values():
        s.pop("time_optimal")
    (d / "comparison.json").write_text(json.dumps(comp))
    with pytest.raises(ValueError, match="no time_optimal section"):
        add_seed_gaps(d)
    assert main(["--add-gaps", str(d)]) == 2
