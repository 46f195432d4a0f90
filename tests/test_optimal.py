"""The time-optimal schedule (agents.optimal): the transcription is the env's step, the bisection
brackets the optimum, and the schedule flies on the env within its constraints."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

pytest.importorskip("casadi", reason="agents.optimal needs casadi (the 'optimal' extra)")

from agents import optimal  # noqa: E402
from tether_env import dynamics  # noqa: E402

#: A short, easy mission: retrieval 5 -> 1 km with a 1-min control interval (76 intervals for the
#: law, a 5-interval hold), whose whole bisection takes seconds.
SHORT = dict(env_id="TetherRetrieve-v0", l0_km=5.0, lm_km=1.0, env_kwargs={"control_interval_min": 1.0})


@pytest.fixture(scope="module")
def short():
    return optimal.optimal_schedule(**SHORT)


@pytest.mark.parametrize("n_sub", [1, 3, 32])
def test_the_casadi_interval_map_is_the_envs_rk4_step(n_sub):
    rng = np.random.default_rng(n_sub)
    dtau = 0.00706
    fn = optimal.casadi_interval(n_sub, dtau)
    worst = 0.0
    for _ in range(25):
        x = (rng.uniform(0.01, 1.5), rng.normal(0, 2), rng.uniform(-1.5, 1.5), rng.normal(0, 1),
             rng.uniform(-1.0, 1.0), rng.normal(0, 20))
        T = rng.uniform(0.0, 15.0)
        ref = np.array(dynamics.step_hold(x, T, dtau, n_sub))
        got = np.asarray(fn(x, T)).reshape(-1)
        worst = max(worst, float(np.max(np.abs(got - ref) / (1.0 + np.abs(ref)))))
    assert worst < 1e-12


def test_the_exact_start_is_the_unperturbed_one():
    s = optimal.mission_start("TetherDeploy-v0")
    assert s.state == tuple(s.params.initial_state())
    assert s.physical[0] == pytest.approx(1.0) and s.params.lm_km == 100.0


def test_the_bisection_brackets_the_optimum(short):
    p = short.start.params
    lo, hi = short.bracket
    assert hi == short.N_opt and lo == hi - 1
    assert short.t_opt_min == pytest.approx(short.N_opt * p.control_interval_min)
    assert short.bracket_status == ("Infeasible_Problem_Detected", short.status)
    assert short.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    # every deadline above the optimum that was tried is feasible, every one below it not
    for s in short.solves:
        if s["feasible"]:
            assert s["N"] >= short.N_opt
    assert any(s["N"] == short.N_opt - 1 and s["status"] == "Infeasible_Problem_Detected" for s in short.solves)
    # and the optimum beats the law it started from
    assert short.law["success"] and short.t_opt_min < short.law["t_end_min"]


def test_the_schedule_flies_within_the_constraints(short):
    p = short.start.params
    f = optimal.fly_schedule(short.env_id, short.start, short.actions)
    assert f.success and f.reason == "success"
    assert abs(f.t_end_min - short.t_opt_min) <= p.control_interval_min + 1e-9
    assert f.steps == short.N_opt
    for name, m in f.margins.items():
        m = m[np.isfinite(m)]
        assert m.size and m.min() >= 0.0, name
    assert np.isfinite(f.margins["box"]).sum() == p.hold_steps
    # the NLP's states are the flown ones (the transcription is the env's step)
    assert np.max(np.abs(f.states - short.states)) < 1e-8
    assert np.all(np.abs(short.actions) <= 1.0)
    np.testing.assert_allclose(short.tension_N, [optimal.core.action_to_tension_hat(a, p) * p.newton_per_hat
                                                 for a in short.actions])


def test_fly_schedule_reports_failures_and_tumbling():
    s = optimal.mission_start(SHORT["env_id"], SHORT["l0_km"], SHORT["lm_km"], **SHORT["env_kwargs"])
    f = optimal.fly_schedule(s.env_id, s, np.full(200, -1.0))  # no tension: the tether drifts out
    assert not f.success and f.reason == "overrun" and f.margins["lam_max"][-1] < 0 and f.min_margin < 0
    f = optimal.fly_schedule(s.env_id, s, np.full(200, 1.0))  # full tension: the env runs on, the tether tumbles
    assert not f.success and f.reason == "" and f.steps == 200
    assert f.margins["theta"].min() < 0 and f.min_margin < 0


def test_outputs(short, tmp_path):
    paths = optimal.write_outputs(short, tmp_path / "out")
    d = json.loads(paths["json"].read_text())
    assert d["t_opt_min"] == short.t_opt_min and d["bracket_intervals"] == list(short.bracket)
    assert d["flown"]["success"] and d["start"]["physical"]["l_km"] == pytest.approx(5.0)
    rows = list(csv.DictReader(paths["csv"].open()))
    assert len(rows) == short.N_opt and list(rows[0]) == ["t_min", "action", "tension_N"]
    assert float(rows[1]["t_min"]) == pytest.approx(short.start.params.control_interval_min)
    assert [float(r["action"]) for r in rows] == short.actions.tolist()
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("argv, words", [
    (["--env", "TetherNope-v0"], "TetherNope-v0"),
    (["--env", "TetherRetrieve-v0", "--seed", "-1"], "--seed"),
    (["--env", "TetherRetrieve-v0", "--l0-km", "0"], "--l0-km"),
    (["--env", "TetherRetrieve-v0", "--lm-km", "nan"], "--lm-km"),
    (["--env", "TetherRetrieve-v0", "--l0-km", "1", "--lm-km", "100"], "--l0-km > --lm-km"),
    (["--env", "TetherRetrieve-v0", "--control-interval-min", "-2"], "--control-interval-min"),
    (["--env", "TetherRetrieve-v0", "--theta-max-deg", "200"], "--theta-max-deg"),
    (["--env", "TetherDeploy-v0", "--lm-km", "50000"], "--lm-km 50000 is not a valid mission"),
])
def test_cli_bad_input(argv, words, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        optimal.main(argv + ["--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert words in err


def test_cli_writes_the_optimum(short, tmp_path, capsys, monkeypatch):
    # The CLI hands its mission to optimal_schedule (here the fixture's own solve, of the same
    # arguments) and writes what it returns.
    calls = []

    def solved(env_id, l0_km, lm_km, seed, **kw):
        calls.append((env_id, l0_km, lm_km, seed, kw["env_kwargs"]))
        return short

    monkeypatch.setattr(optimal, "optimal_schedule", solved)
    out = tmp_path / "cli"
    assert optimal.main(["--env", SHORT["env_id"], "--l0-km", "5", "--lm-km", "1", "--control-interval-min", "1",
                         "--out", str(out), "--quiet"]) == 0
    assert calls == [(SHORT["env_id"], SHORT["l0_km"], SHORT["lm_km"], None, SHORT["env_kwargs"])]
    line = capsys.readouterr().out.splitlines()[0]
    assert f"minimum time {short.t_opt_min:.1f} min" in line
    d = json.loads((out / "optimal.json").read_text())
    assert d["t_opt_min"] == short.t_opt_min and d["env_kwargs"]["control_interval_min"] == 1.0
    assert d["constraints"]["theta_max_deg"] == optimal.THETA_MAX_DEG
    assert (out / "schedule.csv").exists() and (out / "optimal.png").exists()


def test_cli_refuses_an_existing_file_as_out(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(SystemExit):
        optimal.main(["--env", "TetherDeploy-v0", "--out", str(f)])
    assert "existing file" in capsys.readouterr().err
    assert f.read_text() == "x"


def test_the_deploy_paper_case_beats_the_open_loop_search():
    # One NLP: the exact paper deployment (1 -> 100 km) flies to a success at 39.7 min, the best
    # CMA-ES open-loop schedule's time, from the law's flight compressed to it; so the optimum is
    # at most 39.7 min (the shipped bound, 36.7 min, is test_the_shipped_deploy_paper_case_bound_is_bracketed).
    s = optimal.mission_start("TetherDeploy-v0")
    X, A, info = optimal.fly_law(s)
    assert info["is_success"]
    N = round(39.7 / s.params.control_interval_min)
    r = optimal.solve_horizon(s, N, *optimal.resample_guess(X, A, N, s.params.hold_steps), guess_name="law")
    assert r.feasible, r.status
    assert r.flown.success and r.flown.t_end_min <= 39.7 + 1e-9 and r.flown.min_margin >= 0


@pytest.mark.slow
def test_the_shipped_deploy_paper_case_bound_is_bracketed():
    """The bound table's paper-case row, re-solved from its own schedule: that deadline is feasible
    and flies, the one below it is not (the bisection's lower end, solved from the schedule and from
    the law), and it is under the 39.7-min CMA-ES schedule. The whole bisection from the law is
    test_the_bisection_brackets_the_optimum's, on a short mission."""
    s = optimal.mission_start("TetherDeploy-v0")
    row = optimal.load_bounds("TetherDeploy-v0")[s.key()]
    r = optimal.optimal_schedule("TetherDeploy-v0", start=s, schedule=row["actions"], n_low=row["N_opt"] - 1)
    assert r.N_opt == row["N_opt"] and r.t_opt_min == pytest.approx(row["t_opt_min"]) and r.t_opt_min <= 39.7
    assert r.flown.success and abs(r.flown.t_end_min - r.t_opt_min) <= s.params.control_interval_min + 1e-9
    assert r.bracket == (r.N_opt - 1, r.N_opt) and r.bracket_status[0] == "Infeasible_Problem_Detected"
    assert math.isfinite(r.flown.min_margin) and r.flown.min_margin >= 0


def test_cli_refuses_an_out_no_directory_can_be_made_in_before_the_solve(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    for out in ("/proc/x", str(f / "sub")):
        with pytest.raises(SystemExit) as e:
            optimal.main(["--env", SHORT["env_id"], "--l0-km", "5", "--lm-km", "1", "--control-interval-min", "1",
                          "--out", out, "--quiet"])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err and f"--out {out}" in err.splitlines()[-1]
    assert f.read_text() == "x"


def test_cli_reports_no_feasible_schedule_in_one_line(tmp_path, capsys):
    """Too few IPOPT iterations find no schedule: exit 1 and one error line naming --max-iter."""
    with pytest.raises(SystemExit) as e:
        optimal.main(["--env", SHORT["env_id"], "--l0-km", "5", "--lm-km", "1", "--control-interval-min", "1",
                      "--max-iter", "1", "--out", str(tmp_path / "o"), "--quiet"])
    assert e.value.code == 1
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("python -m agents.optimal: error: no feasible schedule") and "--max-iter 1" in line
    assert not (tmp_path / "o" / "optimal.json").exists()


def test_other_initial_guesses_agree_on_the_optimum(short):
    """From scratch (the law's flight and a constant tension), no guess finds a schedule one
    interval shorter than the optimum, and at least one finds the optimum's deadline feasible."""
    checks = optimal.guess_check(short.start, short.N_opt, n_constant=1)
    at, below = ([c for c in checks if c["N"] == n] for n in (short.N_opt, short.N_opt - 1))
    assert len(at) == len(below) == 2
    assert any(c["feasible"] for c in at) and not any(c["feasible"] for c in below)


def test_a_given_schedule_starts_the_bisection_below_it(short):
    """A schedule that flies (here the optimum's own) is solved at its own deadline first, and the
    bisection goes on below it; one that does not fly to a success is a ValueError."""
    p = short.start.params
    res = optimal.optimal_schedule(SHORT["env_id"], start=short.start, schedule=list(short.actions), n_low=short.N_opt - 1)
    assert res.N_opt == short.N_opt and res.flown.success
    assert res.solves[0]["guess"] == "schedule" and res.solves[0]["N"] == short.N_opt
    with pytest.raises(ValueError, match="does not fly to a success"):
        optimal.optimal_schedule(SHORT["env_id"], start=short.start, schedule=[1.0] * (p.hold_steps + 2))
