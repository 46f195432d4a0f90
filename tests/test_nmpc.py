"""The NMPC reference controller (agents.nmpc): it succeeds, beats the law it starts from, cannot beat
the time-optimal bound, flies within the constraints, is deterministic, and refuses bad settings."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("casadi", reason="agents.nmpc needs casadi (the 'optimal' extra)")

from agents import nmpc, optimal  # noqa: E402

#: A short mission: retrieval 5 -> 1 km at a 2-min control interval (the law: 37 intervals, a
#: 3-interval hold); the NMPC's flight takes ~5 s, the bisection of its optimum ~10 s.
SHORT = dict(env_id="TetherRetrieve-v0", l0_km=5.0, lm_km=1.0, control_interval_min=2.0)
SETTINGS = dict(resolve_every=12, tighten=4, max_iter=100, max_tries=2)


@pytest.fixture(scope="module")
def start():
    return optimal.mission_start(SHORT["env_id"], SHORT["l0_km"], SHORT["lm_km"],
                                 control_interval_min=SHORT["control_interval_min"])


@pytest.fixture(scope="module")
def flight(start):
    return nmpc.fly_nmpc(start, **SETTINGS)


@pytest.fixture(scope="module")
def optimum(start):
    # n_low 10 (20 min) is checked, not assumed: optimal_schedule solves the bracket's lower end.
    return optimal.optimal_schedule(start.env_id, start=start, n_low=10)


def test_the_flight_succeeds_and_beats_the_law_it_starts_from(flight, start):
    assert flight.law_success and flight.success and flight.reason == "success"
    assert flight.t_end_min < flight.law_t_min
    assert flight.steps == len(flight.actions) == flight.states.shape[1] - 1
    assert flight.t_end_min == pytest.approx(flight.steps * start.params.control_interval_min)
    # the time it flew is the last adopted plan's, and each adopted plan is faster than the one before
    planned = [s.planned_t_min for s in flight.solves if s.adopted]
    assert planned and planned[-1] == pytest.approx(flight.t_end_min)
    assert all(b < a for a, b in zip([flight.law_t_min] + planned, planned))
    assert all(s.seconds > 0 and s.iterations <= SETTINGS["max_iter"] * 3 for s in flight.solves)  # 1 + max_recounts NLPs
    # at one step at most max_tries NLPs: after a refused deadline a longer one (a smaller step), after
    # an adopted one a shorter one
    for k in {s.step for s in flight.solves}:
        at = [s for s in flight.solves if s.step == k]
        assert len(at) <= SETTINGS["max_tries"] and k % SETTINGS["resolve_every"] == 0
        for a, b in zip(at, at[1:]):
            assert b.N < a.N if a.adopted else b.N > a.N
    assert flight.seconds_per_step > 0 and flight.seconds_per_solve > 0


def test_the_flight_cannot_beat_the_optimum(flight, optimum):
    assert optimum.flown.success and optimum.bracket[0] == optimum.N_opt - 1
    assert flight.t_end_min >= optimum.t_opt_min - 1e-9
    assert all(s.planned_t_min >= optimum.t_opt_min - 1e-9 for s in flight.solves if s.adopted)


def test_the_constraints_hold_at_every_flown_step(flight, start):
    f = flight.flown
    assert f.success and f.steps == flight.steps
    np.testing.assert_array_equal(f.states, flight.states)  # the replay on a fresh env is the episode, bit for bit
    for name, m in f.margins.items():
        m = m[np.isfinite(m)]
        assert m.size and m.min() >= 0.0, name
    assert np.isfinite(f.margins["box"]).sum() == start.params.hold_steps
    assert np.all(np.abs(flight.actions) <= 1.0)


def test_the_same_start_gives_the_same_actions(flight, start):
    again = nmpc.NMPCController(**SETTINGS).fly(start)
    np.testing.assert_array_equal(again.actions, flight.actions)
    assert [(s.step, s.N, s.status, s.adopted) for s in again.solves] == [(s.step, s.N, s.status, s.adopted)
                                                                           for s in flight.solves]


def test_a_refused_plan_is_kept(start):
    # One IPOPT iteration converges nowhere: every re-solve is refused and the law's flight is flown.
    f = nmpc.fly_nmpc(start, resolve_every=20, tighten=4, max_iter=1, max_recounts=0, max_tries=1)
    _, A_law, info = optimal.fly_law(start)
    assert f.solves and not any(s.adopted for s in f.solves)
    np.testing.assert_array_equal(f.actions, A_law)
    assert f.success and f.t_end_min == info["t_min"] == f.law_t_min


def test_a_re_solve_starts_from_the_state_the_prefix_reaches(start):
    X, A, _ = optimal.fly_law(start)
    k, p = 5, start.params
    N = len(A) - k
    r = optimal.solve_horizon(start, N, X[:, k:], A[k:], prefix=A[:k])
    np.testing.assert_array_equal(r.X[:, 0], X[:, k])  # the NLP's first state is the env's, exactly
    assert r.feasible and r.flown.steps == len(A)
    with pytest.raises(ValueError, match="ends the episode"):
        optimal.solve_horizon(start, p.hold_steps + 1, X[:, :p.hold_steps + 2], A[:p.hold_steps + 1], prefix=A)


@pytest.mark.parametrize("kw, words", [
    (dict(resolve_every=0), "resolve_every must be an integer >= 1, got 0"),
    (dict(resolve_every=2.5), "resolve_every must be an integer >= 1, got 2.5"),
    (dict(tighten=0), "tighten must be an integer >= 1, got 0"),
    (dict(tighten=True), "tighten must be an integer >= 1, got True"),
    (dict(max_iter=0), "max_iter must be an integer >= 1, got 0"),
    (dict(growth=0.5), "growth must be a factor >= 1, got 0.5"),
    (dict(growth=math.nan), "growth must be a factor >= 1, got nan"),
    (dict(max_recounts=-1), "max_recounts must be an integer >= 0, got -1"),
    (dict(max_tries=0), "max_tries must be an integer >= 1, got 0"),
    (dict(theta_max_deg=200.0), r"theta_max_deg must be an angle in \(0, 180\] deg, got 200.0"),
    (dict(theta_max_deg="x"), r"theta_max_deg must be an angle in \(0, 180\] deg, got 'x'"),
])
def test_bad_settings_are_refused(kw, words):
    with pytest.raises(ValueError, match=words):
        nmpc.NMPCController(**kw)


def test_a_start_that_is_not_a_mission_start_is_refused():
    with pytest.raises(ValueError, match="start must be an agents.optimal.MissionStart, got dict"):
        nmpc.NMPCController().fly({"env_id": "TetherDeploy-v0"})


# -- the NMPC as a policy of train.py --evaluate ------------------------------------------------
NMPC_ARGS = ["--env", SHORT["env_id"], "--eval-env-kwargs", "l0_km=5", "lm_km=1", "control_interval_min=2",
             "--eval-sets", "paper", "--resolve-every", "12", "--tighten", "4", "--max-tries", "2", "--no-plots"]


@pytest.fixture(scope="module")
def nmpc_run(tmp_path_factory):
    from agents.harness import cli

    d = tmp_path_factory.mktemp("nmpc_run")
    assert cli.main(["nmpc", *NMPC_ARGS, "--out", str(d)]) == 0
    return d


def _nmpc_episode(d):
    import json

    comp = json.loads((d / "comparison.json").read_text())
    return comp["sets"]["paper"]["policies"]["nmpc"]["episodes"][0], comp


def test_train_py_nmpc_flies_the_controller_and_compares_it(nmpc_run, flight):
    import json

    ep, comp = _nmpc_episode(nmpc_run)
    # the evaluation's episode is the controller's own flight from that start, bit for bit
    assert ep["success"] and ep["t_end_min"] == flight.t_end_min
    saved = json.loads((nmpc_run / "nmpc.json").read_text())
    assert saved["settings"] == nmpc.NMPCController(**SETTINGS).settings()
    [f] = saved["flights"].values()
    assert f["actions"] == flight.actions.tolist() and f["summary"]["t_end_min"] == flight.t_end_min
    assert set(comp["sets"]["paper"]["policies"]) >= {"nmpc", "rate_tracking", "mission_function"}
    assert (nmpc_run / "config.yaml").read_text().startswith("algo: nmpc")


def test_evaluate_replays_an_nmpc_run_without_solving(nmpc_run, tmp_path, monkeypatch):
    import json

    from agents.harness import cli

    def no_solve(self, start, log=None):
        raise AssertionError("the run dir holds this start's flight")

    monkeypatch.setattr(nmpc.NMPCController, "fly", no_solve)
    out = tmp_path / "eval"
    assert cli.main(["--evaluate", str(nmpc_run), "--out", str(out), "--no-plots"]) == 0
    a, _ = _nmpc_episode(nmpc_run)
    b, _ = _nmpc_episode(out)
    assert a == b
    # the evaluation's out dir holds the flights too: it is an NMPC run dir itself
    assert json.loads((out / "nmpc.json").read_text()) == json.loads((nmpc_run / "nmpc.json").read_text())


def test_an_nmpc_run_refuses_other_settings_and_training(nmpc_run, capsys):
    from agents.harness import cli

    with pytest.raises(SystemExit) as e:
        cli.main(["nmpc", *NMPC_ARGS[:-7], "--resolve-every", "6", "--tighten", "4", "--out", str(nmpc_run)])
    assert e.value.code == 2 and "pick another --out, or the same settings" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli.main(["--resume", str(nmpc_run)])
    assert e.value.code == 2 and "an NMPC run is not trained" in capsys.readouterr().err


def test_an_nmpc_run_dir_is_not_a_policy_of_observations(nmpc_run):
    from agents.loading import load_policy

    with pytest.raises(ValueError, match="NMPC run dir"):
        load_policy(nmpc_run)


def test_the_nmpc_policy_refuses_a_bad_file_and_a_replay_that_runs_past_its_flight(nmpc_run, tmp_path):
    import json

    from agents.evaluation.sets import eval_sets, run_set

    d = json.loads((nmpc_run / "nmpc.json").read_text())
    bad = tmp_path / "nmpc.json"
    for broken, match in ((dict(d, format=99), "format 1"),
                          (dict(d, settings={**d["settings"], "tighten": 0}), "tighten"),
                          (dict(d, flights={"k": {"actions": [0.5, 2.0], "summary": {}}}), r"\[-1, 1\]")):
        bad.write_text(json.dumps(broken))
        with pytest.raises(ValueError, match=match):
            nmpc.NMPCPolicy.load(bad)
    pol = nmpc.NMPCPolicy.load(nmpc_run)
    with pytest.raises(RuntimeError, match="begin_episodes"):
        pol.predict(np.zeros((1, 6)))
    [key] = pol.flights
    pol.flights[key]["actions"] = pol.flights[key]["actions"][:-3]  # stops short of the success
    es = eval_sets(SHORT["env_id"], {k: v for k, v in SHORT.items() if k != "env_id"}, ["paper"])["paper"]
    with pytest.raises(RuntimeError, match="runs past the"):
        run_set(pol, SHORT["env_id"], es, record_history=False)


def test_workers_fly_the_starts_of_one_process_bit_for_bit(nmpc_run, tmp_path):
    """Two processes fly the randomized set's two starts; episode 0 (the exact start) is the one
    process's flight of the fixture, action for action, and each flight is saved."""
    import json

    from agents.harness import cli

    out = tmp_path / "two"
    args = [a if a != "paper" else "randomized" for a in NMPC_ARGS]
    assert cli.main(["nmpc", *args, "--eval-episodes", "2", "--workers", "2", "--out", str(out)]) == 0
    [one] = json.loads((nmpc_run / "nmpc.json").read_text())["flights"].items()
    two = json.loads((out / "nmpc.json").read_text())["flights"]
    def untimed(f):
        return {k: v for k, v in f["summary"].items() if not k.startswith("seconds_per")}

    assert len(two) == 2 and two[one[0]]["actions"] == one[1]["actions"]
    assert untimed(two[one[0]]) == untimed(one[1])
    comp = json.loads((out / "comparison.json").read_text())
    assert comp["sets"]["randomized"]["policies"]["nmpc"]["success_rate"] == 1.0
    with pytest.raises(ValueError, match="workers must be an integer >= 1, got 0"):
        nmpc.NMPCPolicy(SHORT["env_id"], nmpc.NMPCController(), workers=0)


@pytest.mark.parametrize("bad, match", [(["--tighten", "0"], "tighten must be"), (["--eval-sets", "papr"], "papr"),
                                        (["--eval-env-kwargs", "l0_km=abc"], "l0_km must be"),
                                        (["--workers", "0"], "--workers must be >= 1, got 0")])
def test_train_py_nmpc_refuses_bad_input_before_writing(tmp_path, capsys, bad, match):
    from agents.harness import cli

    out = tmp_path / "run"
    with pytest.raises(SystemExit) as e:
        cli.main(["nmpc", "--env", "TetherDeploy-v0", *bad, "--out", str(out)])
    assert e.value.code == 2 and match in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize("env_id", ["TetherDeploy-v0", "TetherRetrieve-v0"])
def test_the_shipped_nmpc_run_replays_to_its_comparison(env_id, tmp_path, monkeypatch):
    import json

    from agents.harness import cli
    from agents.loading import PRETRAINED_DIR, shipped_policy_names

    d = PRETRAINED_DIR / f"nmpc_{env_id}"
    assert d.name not in shipped_policy_names()  # a reference, not a policy of the observation

    def no_solve(self, start, log=None):
        raise AssertionError("the shipped run holds every start of its sets")

    monkeypatch.setattr(nmpc.NMPCController, "fly", no_solve)
    assert cli.main(["--evaluate", str(d), "--out", str(tmp_path), "--no-plots"]) == 0
    shipped = json.loads((d / "comparison.json").read_text())
    assert json.loads((tmp_path / "comparison.json").read_text()) == shipped
    for s in shipped["sets"].values():
        assert s["policies"]["nmpc"]["success_rate"] == 1.0
