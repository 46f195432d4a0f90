"""The command-line tools: benchmarks that write only when asked, --help that runs nothing, and
the render command line, whose policy choice lives in agents/ (the library does not import it)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.evaluation.missions import training_set
from agents.evaluation.rollout import run_law, run_policy

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bench_orbit_help_runs_nothing():
    r = _run("benchmarks/bench_orbit.py", "--help")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: bench_orbit.py")
    assert "reference" not in r.stdout and "machine:" not in r.stdout  # the benchmark did not start
    bad = _run("benchmarks/bench_orbit.py", "--no-such-flag")
    assert bad.returncode == 2 and "unrecognized arguments" in bad.stderr


def test_bench_envs_writes_only_when_asked(tmp_path):
    bench = _load(ROOT / "benchmarks" / "bench_envs.py")
    parse = bench.build_parser().parse_args
    assert bench.output_path(parse([])) is None
    assert bench.output_path(parse(["--quick"])) is None
    assert bench.output_path(parse(["--write"])) == ROOT / "BENCHMARKS.md"
    assert bench.output_path(parse(["--quick", "--out", str(tmp_path / "b.md")])) == tmp_path / "b.md"
    before = (ROOT / "BENCHMARKS.md").read_bytes()
    r = _run("benchmarks/bench_envs.py", "--help")
    assert r.returncode == 0 and "--write" in r.stdout
    assert (ROOT / "BENCHMARKS.md").read_bytes() == before


def test_render_help_names_the_module_and_the_library_does_not_import_agents():
    r = _run("-m", "agents.render_cli", "--help")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: python -m agents.render_cli")
    assert "--model" in r.stdout and "--policy" in r.stdout
    import tether_env.render

    assert not hasattr(tether_env.render, "main")  # the library has no command line that needs agents
    r = _run("-c", "import sys, tether_env, tether_env.render, tether_env.groundtrack_plot, gymnasium;"
                   "gymnasium.make('TetherDeploy-v0', render_mode='rgb_array').reset(seed=0);"
                   "print(sorted(m for m in sys.modules if m == 'agents' or m.startswith('agents.')))")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_record_episode_needs_a_policy_and_takes_objects_or_factories(tmp_path):
    from agents import MissionFunctionPolicy
    from tether_env.render import record_episode

    with pytest.raises(ValueError, match="needs a policy"):
        record_episode("TetherDeploy-v0", tmp_path / "x.gif")
    with pytest.raises(ValueError, match="predict"):
        record_episode("TetherDeploy-v0", tmp_path / "x.gif", policy=42, max_time_min=0.5)
    with pytest.raises(ValueError, match="every"):
        record_episode("TetherDeploy-v0", tmp_path / "x.gif", policy=MissionFunctionPolicy, every=0)
    out = record_episode("TetherDeploy-v0", tmp_path / "a.gif", policy=MissionFunctionPolicy, every=2,
                         max_time_min=1.0, track_path=tmp_path / "a.png")
    assert Path(out).read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    class Fixed:  # any object with SB3's predict signature
        calls = 0

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            Fixed.calls += 1
            return np.zeros(1, np.float32), None

    record_episode("TetherDeploy-v0", tmp_path / "b.gif", policy=Fixed(), every=5, max_time_min=1.0)
    assert Fixed.calls == 10  # 1 min at the 0.1-min hold


def test_render_cli_picks_policies_and_learned_models(tmp_path):
    pytest.importorskip("stable_baselines3")
    from agents import LengthRatePolicy, MissionFunctionPolicy
    from agents.learned import LearnedPolicy
    from agents.render_cli import main, model_env_id, policy_factory
    from tether_env.render import record_episode

    assert policy_factory() is MissionFunctionPolicy
    assert policy_factory("length_rate") is LengthRatePolicy
    with pytest.raises(ValueError, match="unknown policy 'nope'.*length_rate"):
        policy_factory("nope")
    with pytest.raises(ValueError, match="not both"):
        policy_factory("length_rate", model="agents/pretrained/ppo_TetherDeploy-v0")
    model = str(ROOT / "agents" / "pretrained" / "ppo_TetherDeploy-v0")
    assert model_env_id(model) == "TetherDeploy-v0"
    factory = policy_factory(model=model, env_id="TetherDeploy-v0")
    seen = []

    def spy(env):
        pol = factory(env)
        seen.append(pol)
        return pol

    record_episode("TetherDeploy-v0", tmp_path / "m.gif", policy=spy, every=5, max_time_min=1.0)
    assert len(seen) == 1 and isinstance(seen[0], LearnedPolicy)
    with pytest.raises(SystemExit) as exc:
        main(["--model", str(tmp_path / "missing"), "--out", str(tmp_path / "z.gif")])
    assert exc.value.code == 2 and not (tmp_path / "z.gif").exists()


def test_render_cli_prints_the_episode_outcome(tmp_path, capsys):
    import gymnasium as gym

    from agents import MissionFunctionPolicy
    from agents.render_cli import main, outcome_line

    assert main(["--env", "TetherDeploy-v0", "--every", "100000", "--out", str(tmp_path / "d.gif")]) == 0
    path, line = capsys.readouterr().out.strip().splitlines()
    assert path == str(tmp_path / "d.gif")
    # The reference: the same episode (the default seed 0) stepped alone.
    env = gym.make("TetherDeploy-v0")
    pol = MissionFunctionPolicy(env)
    obs, _ = env.reset(seed=0)
    while True:
        obs, _, term, trunc, info = env.step(pol.predict(obs)[0])
        if term or trunc:
            break
    assert line == (f"outcome: {info['termination_reason']} at {info['t_min']:.1f} min; mission time "
                    f"{info['t_min']:.1f} min; final length {info['l_km']:.2f} km; success True")
    assert info["is_success"]
    # An episode that does not succeed counts the time limit as its mission time, as the comparison does.
    failed = outcome_line({"termination_reason": "collapse", "t_min": 4.3, "l_km": 0.5, "is_success": False,
                           "max_time_min": 200.0})
    assert failed == ("outcome: collapse at 4.3 min; mission time 200.0 min, max_time_min: the episode did not "
                      "succeed; final length 0.50 km; success False")


def test_fastest_openloop_scores_a_schedule_by_its_box_distance_and_failure_time():
    pytest.importorskip("cmaes")
    mod = _load(ROOT / "benchmarks" / "fastest_openloop.py")
    from tether_env.envs.core import TERMINATION_REASONS, make_params

    p = make_params("deploy")
    # Zero tension all the way: the payout never stops and overruns l_max within the window.
    run = mod.fly(p, np.full((1, 4), -1.0), 20.0)
    assert TERMINATION_REASONS[run["reason"][0]] == "overrun" and run["t_fail_min"][0] < 20.0
    c = mod.cost(run, p.hold_steps, np.radians(90.0))[0]
    assert c >= mod.CAP * (1.0 - run["t_fail_min"][0] / 20.0)
    # Two failures: the later one costs less.
    late = {**run, "t_fail_min": run["t_fail_min"] + 5.0}
    assert mod.cost(late, p.hold_steps, np.radians(90.0))[0] < c
    # A short search runs end to end and refuses a window no longer than the hold.
    best, x, _ = mod.search("deploy", 10.0, 4, 1, 0, 90.0, log_every=0)
    assert np.isfinite(best) and x.shape == (4,)
    with pytest.raises(ValueError, match="t_end_min"):
        mod.search("deploy", 5.0, 4, 1, 0, 90.0, log_every=0)


def test_deploy_feasibility_holds_the_length_after_the_stop():
    mod = _load(ROOT / "benchmarks" / "deploy_feasibility.py")
    from tether_env.envs.core import make_params, params_for_mission

    fam = make_params("deploy", l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0))
    paper = params_for_mission(fam, 1.0, 100.0)
    at_stop, ok = mod.peak_phi_deg(paper, 1.0)
    held, ok_held = mod.peak_phi_deg(paper, 1.0, hold_min=30.0)
    assert ok and ok_held and held >= at_stop  # the hold only adds to the run
    # The corner of the range (5 km -> 20 km, the paper's spin): phi passes the 80-deg limit after
    # the stop, whatever the braking start; the same mission looks safe if the run ends at the stop.
    corner = params_for_mission(fam, 5.0, 20.0)
    assert mod.least_peak(corner, 0.0, step_min=0.25)[0] < 80.0
    assert mod.least_peak(corner, 60.0, step_min=0.25)[0] > 80.0
    with pytest.raises(SystemExit):
        mod.main(["--missions", "5:20:3"])
    with pytest.raises(SystemExit):
        mod.main(["--hold-min", "-1"])


def test_stochastic_validation_samples_whatever_the_caller_asks():
    mod = _load(ROOT / "benchmarks" / "stochastic_validation.py")
    seen = []

    class Fake:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            seen.append(deterministic)
            return obs, state

    pol = mod.Sampled(Fake())
    pol.predict(np.zeros((2, 3)), deterministic=True)
    pol.predict(np.zeros((2, 3)))
    assert seen == [False, False]
    with pytest.raises(SystemExit):
        mod.main([])  # a model path is required


def test_law_headroom_runs_each_row_on_its_own_gains_from_a_shared_start():
    mod = _load(ROOT / "benchmarks" / "law_headroom.py")
    from dataclasses import asdict, replace

    from agents import tune_classical as tc
    from agents.rate_tracking import RateTrackingPolicy

    space = tc.SEARCH_SPACES["deploy"]
    g = mod.shipped_gains("deploy", (1.0, 100.0))
    x = mod.encode(asdict(g), space)
    back = asdict(mod.decode(x, space, asdict(g)))
    for k in space:
        assert back[k] == pytest.approx(asdict(g)[k], rel=1e-9, abs=1e-12)
    assert mod.shipped_gains("deploy", (3.0, 100.0)) != g  # the l0 >= 2 km entry
    missions, rand = training_set("deploy", 2, 3000)
    # Shared seeds give shared starts: the same gains on the same seed give the same episode.
    same = run_policy(lambda fam: RateTrackingPolicy(fam), "deploy", [missions[0]] * 2, 1, 0, rand, seeds=[3000, 3000])
    assert same[0] == same[1] == run_law(mod.shipped_gains("deploy", missions[0]), "deploy", [missions[0]], 1, 3000, rand)[0]
    # Per-row gains, each row the episode its own gains fly alone, also after the first row ends
    # (the rows are renumbered then: set_rows keeps each row on its gains).
    from agents.rate_tracking import load_tuned_gains

    base = load_tuned_gains("deploy")  # the base entry (the paper's mission flies a region's gains)
    slow = replace(base, u_max=0.2)
    exact = {k: 0.0 for k in rand}
    rows = run_policy(lambda fam: mod.RowGainsLaw(fam, [base, slow]), "deploy", [(1.0, 100.0)] * 2, 1, 0, exact,
                         seeds=[7, 7])
    alone = [run_law(x, "deploy", [(1.0, 100.0)], 1, 7, exact)[0] for x in (base, slow)]
    assert rows == alone and alone[0][1] < alone[1][1]
    with pytest.raises(ValueError, match="one reset seed per episode"):
        run_policy(lambda fam: RateTrackingPolicy(fam), "deploy", missions, 1, 0, rand, seeds=[1])
    with pytest.raises(SystemExit):
        mod.main(["--missions", "0"])


def test_heldout_missions_pairs_each_policy_with_the_law(capsys):
    mod = _load(ROOT / "benchmarks" / "heldout_missions.py")
    sel = str(ROOT / "agents" / "pretrained" / "selector_TetherDeploy-v0")
    assert mod.main(["--env", "TetherDeploy-v0", "--missions", "3", "--seed", "9500", sel]) == 0
    out = capsys.readouterr().out
    assert "3 missions of TetherDeploy-v0, reset seeds 9500..9502" in out and "against the law" in out
    assert "worst loss" in out
    # A region draws every mission inside its box.
    assert mod.main(["--env", "TetherDeploy-v0", "--missions", "2", "--seed", "9500", "--region", "1:2,30:40"]) == 0
    assert "l0 in [1.0, 2.0] km, lm in [30.0, 40.0] km" in capsys.readouterr().out

    missions, _ = training_set("deploy", 5, 9500, region=((1.0, 2.0), (30.0, 40.0)))
    assert all(1.0 <= a <= 2.0 and 30.0 <= b <= 40.0 for a, b in missions)
    with pytest.raises(SystemExit):
        mod.main(["--env", "TetherDeploy-v0", "--missions", "2", "--region", "0.1:2,30:40"])
    assert "must lie in the deploy range" in capsys.readouterr().err
    from agents.rate_tracking import RateTrackingPolicy

    ok, t = mod.mission_times(lambda fam: RateTrackingPolicy(fam), "deploy", 3, 9500)
    assert ok.shape == t.shape == (3,) and np.all(t[~ok] == 200.0)
    with pytest.raises(SystemExit):
        mod.main(["--env", "TetherDeploy-v0", "--missions", "1"])
    with pytest.raises(SystemExit):
        mod.main(["--env", "TetherDeploy-v0", "--missions", "3", str(ROOT / "no-such-model")])
    assert "not found" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        mod.main(["--env", "TetherDeploy-v0", "--missions", "3", "--seed", "54320"])
    assert "reset seeds 54320..54322 overlap the mission evaluation set" in capsys.readouterr().err


def test_paper_case_line_flies_the_exact_start_along_the_line(capsys):
    mod = _load(ROOT / "benchmarks" / "paper_case_line.py")
    ret = str(ROOT / "agents" / "pretrained" / "ppo_es_TetherRetrieve-v0")
    assert mod.main(["--from", ret, "--to", ret, "--points", "2", "--perturb", "0.001", "--draws", "1"]) == 0
    out = capsys.readouterr().out
    line = out.split("along the line from --from to --to [min]:")[1].split("\n")[0].split()
    # One network, the same layer at both ends: the same episode, bit for bit; the shipped model's
    # paper case is a success well inside the 300-min limit.
    assert len(line) == 2 and line[0] == line[1] and 150.0 < float(line[0]) < 190.0
    assert "1 changes of sd 0.001 around --to" in out
    for argv, msg in ((["--from", ret, "--to", str(ROOT / "agents" / "pretrained" / "ppo_TetherDeploy-v0")], "TetherRetrieve-v0 policy"),
                      (["--from", ret, "--to", ret, "--points", "1"], "--points must be >= 2"),
                      (["--from", ret, "--to", ret, "--perturb", "-1"], "positive sds"),
                      (["--from", str(ROOT / "no-such-run"), "--to", ret], "not found")):
        with pytest.raises(SystemExit):
            mod.main(argv)
        assert msg in capsys.readouterr().err
