"""The tuning engine (agents.harness.tuning) on SQLite always, and on PostgreSQL when
TETHER_TEST_PG_URL is set (``.ci/run`` starts a throwaway server and sets it).

The objectives here take milliseconds, so the fault tests run in seconds: workers are spawned
processes on one storage, with a 1-s heartbeat and a 2-s grace period.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
import uuid

import pytest

optuna = pytest.importorskip("optuna")

from optuna.trial import TrialState  # noqa: E402

from agents.evaluation.scores import FAIL_EXTRA_MIN
from agents.harness import tuning  # noqa: E402
from agents.harness.tuning import StorageUnreachable, TuneConfig, run_study, run_worker  # noqa: E402

PG_URL = os.environ.get("TETHER_TEST_PG_URL")
PG_SKIP = "TETHER_TEST_PG_URL is not set (.ci/run starts a throwaway PostgreSQL and sets it)"


class TinyObjective:
    """(x - 1)^2 + (y + 2)^2 with two intermediate reports. With ``hang_dir``, the first call in
    any process claims ``hang_dir/hung`` (pid and trial number) and then sleeps, to be killed."""

    def __init__(self, sleep_s: float = 0.005, hang_dir: str | None = None):
        self.sleep_s = sleep_s
        self.hang_dir = hang_dir

    def __call__(self, trial) -> float:
        x = trial.suggest_float("x", -5.0, 5.0)
        y = trial.suggest_float("y", -5.0, 5.0)
        if self.hang_dir is not None:
            try:
                fd = os.open(os.path.join(self.hang_dir, "hung"), os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                pass
            else:
                os.write(fd, f"{os.getpid()} {trial.number}".encode())
                os.close(fd)
                time.sleep(120)
        value = (x - 1.0) ** 2 + (y + 2.0) ** 2
        for step in range(2):
            trial.report(value + (1 - step), step)
            time.sleep(self.sleep_s)
        return value


@pytest.fixture(params=["sqlite", "postgresql"])
def url(request, tmp_path) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'study.db'}"
    if not PG_URL:
        pytest.skip(PG_SKIP)
    return PG_URL


def cfg_for(url: str, **kw) -> TuneConfig:
    base = dict(storage_url=url, study_name=f"test-{uuid.uuid4().hex[:10]}", n_trials=6, workers=2, seed=0,
                heartbeat_interval_s=1, grace_period_s=3, poll_interval_s=0.1, n_startup_trials=2, pruner="none")
    base.update(kw)
    return TuneConfig(**base)


def finished(study) -> list:
    return [t for t in study.get_trials() if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]


def test_two_workers_finish_exactly_n(url):
    cfg = cfg_for(url, n_trials=8, workers=2)
    study, reports = run_study(cfg, TinyObjective(sleep_s=0.02))
    done = finished(study)
    assert len(done) == 8
    numbers = [t.number for t in study.get_trials()]
    assert len(numbers) == len(set(numbers))
    by_workers = [n for r in reports for n in r.finished]
    assert sorted(by_workers) == sorted(t.number for t in done)  # no trial counted by two workers
    assert len(reports) == 2
    # The sampler is seeded per trial number: no two workers draw the same point.
    points = [tuple(sorted(t.params.items())) for t in done]
    assert len(set(points)) == len(points)
    # Every unfinished trial is an unused surplus one from a race for the last slot.
    for t in study.get_trials():
        if t not in done:
            assert t.state == TrialState.FAIL and t.user_attrs.get("surplus") is True


def test_rerun_resumes_the_study(url):
    cfg = cfg_for(url, n_trials=3, workers=1)
    study, _ = run_study(cfg, TinyObjective())
    first = {t.number: t.params for t in finished(study)}
    assert len(first) == 3
    again = TuneConfig(**{**cfg.__dict__, "n_trials": 5})
    study, reports = run_study(again, TinyObjective())
    assert len(finished(study)) == 5
    assert {t.number: t.params for t in finished(study) if t.number in first} == first
    assert len(reports[0].finished) == 2
    # The study is full: a third run does nothing.
    study, reports = run_study(again, TinyObjective())
    assert len(finished(study)) == 5 and reports[0].finished == []


def test_sigkilled_worker_trial_is_retried_by_the_other(url, tmp_path):
    cfg = cfg_for(url, n_trials=4, workers=2)
    tuning.open_study(cfg)  # create it before two processes race to
    obj = TinyObjective(hang_dir=str(tmp_path))
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=run_worker, args=(cfg, obj, i)) for i in range(2)]
    for p in procs:
        p.start()
    marker = tmp_path / "hung"
    t0 = time.monotonic()
    while not (marker.exists() and marker.read_text().strip()) and time.monotonic() - t0 < 60:
        time.sleep(0.05)
    pid, number = map(int, marker.read_text().split())
    os.kill(pid, signal.SIGKILL)
    for p in procs:
        p.join(60)
    assert all(not p.is_alive() for p in procs)
    killed = [p for p in procs if p.pid == pid][0]
    other = [p for p in procs if p.pid != pid][0]
    assert killed.exitcode == -signal.SIGKILL and other.exitcode == 0
    study = tuning.open_study(cfg)
    trials = {t.number: t for t in study.get_trials()}
    assert trials[number].state == TrialState.FAIL
    retries = [t for t in trials.values() if t.system_attrs.get("failed_trial") == number]
    assert len(retries) == 1 and retries[0].state == TrialState.COMPLETE
    assert retries[0].params == trials[number].params
    assert len(finished(study)) == 4


def test_sigterm_ends_the_trial_cleanly_and_requeues_it(url, tmp_path):
    cfg = cfg_for(url, n_trials=3, workers=1)
    tuning.open_study(cfg)
    ctx = mp.get_context("spawn")
    p = ctx.Process(target=run_worker, args=(cfg, TinyObjective(hang_dir=str(tmp_path)), 0))
    p.start()
    marker = tmp_path / "hung"
    t0 = time.monotonic()
    while not (marker.exists() and marker.read_text().strip()) and time.monotonic() - t0 < 60:
        time.sleep(0.05)
    number = int(marker.read_text().split()[1])
    os.kill(p.pid, signal.SIGTERM)
    p.join(30)
    assert p.exitcode == 0
    study = tuning.open_study(cfg)
    trials = study.get_trials()
    assert not [t for t in trials if t.state == TrialState.RUNNING]
    t = [t for t in trials if t.number == number][0]
    assert t.state == TrialState.FAIL and "SIGTERM" in t.user_attrs["interrupted"]
    waiting = [w for w in trials if w.state == TrialState.WAITING]
    assert len(waiting) == 1 and waiting[0].user_attrs["retry_of"] == number
    # A rerun picks the interrupted parameters up first and completes the study.
    study, _ = run_study(cfg, TinyObjective())
    redo = [w for w in study.get_trials() if w.user_attrs.get("retry_of") == number]
    assert redo[0].state == TrialState.COMPLETE and redo[0].params == t.params
    assert len(finished(study)) == 3


def test_bad_urls_are_value_errors(tmp_path):
    for bad in ("not a url", "oracle://u@h/db", "sqlite://", "sqlite:///:memory:", ""):
        with pytest.raises(ValueError, match="storage URL"):
            cfg_for(bad)


def test_unreachable_database_fails_fast():
    # Port 1 on localhost refuses at once; the connect timeout bounds a silent host.
    cfg = cfg_for("postgresql+psycopg://nobody@127.0.0.1:1/nothing", connect_timeout_s=2)
    with pytest.raises(StorageUnreachable, match="cannot reach the database at postgresql"):
        run_study(cfg, TinyObjective())


def test_existing_study_of_other_direction(url):
    cfg = cfg_for(url, workers=1)
    tuning.open_study(cfg)
    other = TuneConfig(**{**cfg.__dict__, "direction": "maximize"})
    with pytest.raises(ValueError, match="exists with direction.*minimize.*maximize"):
        run_study(other, TinyObjective())


@pytest.mark.parametrize("kw", [
    {"n_trials": 0}, {"workers": 0}, {"sampler": "cmaes"}, {"pruner": "hyperband"}, {"direction": "down"},
    {"n_evaluations": 0}, {"heartbeat_interval_s": 0}, {"grace_period_s": 1}, {"study_name": ""},
])
def test_bad_settings_are_value_errors(tmp_path, kw):
    with pytest.raises(ValueError, match=next(iter(kw)).replace("_s", "")):
        cfg_for(f"sqlite:///{tmp_path / 's.db'}", **kw)


def test_same_seed_same_study(tmp_path):
    """One worker, TPE seeded from --seed: two fresh studies sample the same parameters."""
    params = []
    for i in range(2):
        cfg = cfg_for(f"sqlite:///{tmp_path / f's{i}.db'}", n_trials=4, workers=1, sampler="tpe")
        study, _ = run_study(cfg, TinyObjective(sleep_s=0))
        params.append([t.params for t in study.trials])
    assert params[0] == params[1]


def test_pruner_prunes_bad_trials(tmp_path):
    def always_worse(trial):
        return 0.0

    cfg = cfg_for(f"sqlite:///{tmp_path / 's.db'}", n_trials=6, workers=1, pruner="median", n_startup_trials=1)
    study, _ = run_study(cfg, _Worsening())
    assert [t.state for t in study.trials].count(TrialState.PRUNED) >= 1
    assert len(finished(study)) == 6


class _Worsening:
    """Each trial reports higher values than all before it: the median pruner stops it."""

    def __call__(self, trial) -> float:
        trial.suggest_float("x", 0, 1)
        for step in range(3):
            trial.report(float(trial.number * 10 + step), step)
            if trial.should_prune():
                raise optuna.TrialPruned()
        return float(trial.number)


def test_outputs(tmp_path):
    import yaml

    cfg = cfg_for(f"sqlite:///{tmp_path / 's.db'}", n_trials=1, workers=1)
    study, _ = run_study(cfg, TinyObjective())
    status = tuning.write_outputs(study, tmp_path / "one", lambda p: {"TetherDeploy-v0": {"learning_rate": p["x"]}})
    assert status["param_importances.png"].startswith("skipped: 1 completed")
    assert (tmp_path / "one" / "optimization_history.png").is_file()
    cfg = TuneConfig(**{**cfg.__dict__, "n_trials": 6})
    study, _ = run_study(cfg, TinyObjective())
    out = tmp_path / "six"
    status = tuning.write_outputs(study, out, lambda p: {"TetherDeploy-v0": {"learning_rate": p["x"]}})
    assert status["param_importances.png"] == "written" and (out / "param_importances.png").is_file()
    best = yaml.safe_load((out / "best_hyperparams.yml").read_text())
    assert best == {"TetherDeploy-v0": {"learning_rate": study.best_params["x"]}}
    rows = (out / "trials.csv").read_text().splitlines()
    assert rows[0].startswith("number,state,value") and len(rows) == 1 + len(study.trials)


# ---------------------------------------------------------------------------------------------
# Multi-seed runs
# ---------------------------------------------------------------------------------------------
class TinySeedRun:
    """A stand-in for one seed's training: metrics and a curve that depend on the seed only. It
    appends the seed to ``log_dir/ran`` so that a test sees which seeds ran, and how often."""

    def __init__(self, log_dir: str):
        self.log_dir = log_dir

    def __call__(self, seed: int) -> dict:
        with open(os.path.join(self.log_dir, "ran"), "a") as f:
            f.write(f"{seed}\n")
        time.sleep(0.05)
        return {"metrics": {"success_rate": 1.0, "mission_time_min": 100.0 + seed, "broken": None},
                "curve": [[float(t), float(seed + t / 100)] for t in range(0, 1000, 100)]}


def test_seeds_run_once_each_across_two_machines(url, tmp_path):
    from agents.harness.multiseed import run_seeds

    seeds = [0, 1, 2, 3, 4]
    cfg = cfg_for(url, workers=1)
    # Two "machines": two processes running the same command on the same study.
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=run_seeds, args=(cfg, seeds, TinySeedRun(str(tmp_path)), "mission_time_min")) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0, 0]
    ran = sorted(int(s) for s in (tmp_path / "ran").read_text().split())
    assert ran == seeds  # no seed twice
    results = run_seeds(cfg, seeds, TinySeedRun(str(tmp_path)), "mission_time_min")  # a rerun runs nothing
    assert sorted(int(s) for s in (tmp_path / "ran").read_text().split()) == seeds
    assert sorted(results) == seeds and results[3]["metrics"]["mission_time_min"] == 103.0


def test_seed_summary(tmp_path):
    import json

    from agents.harness.multiseed import bootstrap_ci, run_seeds, write_summary

    cfg = cfg_for(f"sqlite:///{tmp_path / 'seeds.db'}", workers=1)
    results = run_seeds(cfg, [0, 1, 2, 3], TinySeedRun(str(tmp_path)), "mission_time_min")
    s = write_summary(results, tmp_path / "out", seed=0)
    m = s["metrics"]["mission_time_min"]
    assert m["mean"] == 101.5 and m["ci_low"] <= 101.5 <= m["ci_high"] and 100.0 <= m["ci_low"] < m["ci_high"] <= 103.0
    assert s["metrics"]["success_rate"]["ci_low"] == s["metrics"]["success_rate"]["ci_high"] == 1.0
    assert s["metrics"]["broken"]["mean"] is None and s["metrics"]["broken"]["n"] == 0
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["n_seeds"] == 4
    assert "| mission_time_min | 101.5 |" in (tmp_path / "out" / "summary.md").read_text()
    assert (tmp_path / "out" / "learning_curve_seeds.png").is_file()
    # Seeded: the same interval twice; a single value has none.
    assert bootstrap_ci([1.0, 2.0, 4.0], seed=3) == bootstrap_ci([1.0, 2.0, 4.0], seed=3)
    assert bootstrap_ci([1.0]) is None
    with pytest.raises(ValueError, match="distinct"):
        run_seeds(cfg, [1, 1], TinySeedRun(str(tmp_path)), "mission_time_min")


def test_search_spaces_and_best_config():
    from agents.harness import hyperparams_opt as hpo

    for algo in ("ppo", "a2c", "sac", "td3", "ddpg"):
        study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
        trial = study.ask()
        base = {"n_envs": 2, "residual_scale": 0.2, "policy_kwargs": "dict(net_arch=[64, 64], log_std_init=-2.0)"}
        raw = hpo.sample(algo, trial, base, action_map=True)
        hp = hpo.to_hyperparams(algo, raw, base)
        assert 0.95 <= hp["gamma"] < 1.0 and "one_minus_gamma" not in hp
        assert hp["policy_kwargs"]["log_std_init"] == -2.0 and hp["policy_kwargs"]["net_arch"] == hpo.NET_ARCH[raw["net_arch"]]
        assert 0.05 <= hp["residual_scale"] <= 1.0
        if algo in ("sac", "td3", "ddpg"):
            assert {"tau", "buffer_size", "train_freq"} <= set(hp) and hp["gradient_steps"] == hp["train_freq"]
        if algo == "ppo":
            assert hp["batch_size"] <= hp["n_steps"] * 2
        # best_config rebuilds the same mapping from the stored raw parameters.
        study.tell(trial, 1.0)
        assert hpo.best_config(algo, "TetherDeploy-v0", base, study.best_params)["TetherDeploy-v0"] == {**base, **hp}
    with pytest.raises(ValueError, match="no search space for algorithm 'dqn'"):
        hpo.sample("dqn", None)
    with pytest.raises(ValueError, match="policy_kwargs"):
        hpo.policy_kwargs_dict("dict(net_arch=make_net())")


# ---------------------------------------------------------------------------------------------
# train.py --optimize and multi-seed runs, with real (tiny) training
# ---------------------------------------------------------------------------------------------
TINY = ["--env", "TetherDeploy-v0", "--env-kwargs", "max_time_min=12", "--n-envs", "1", "--timesteps", "256", "--val-freq", "0",
        "--eval-episodes", "2", "--eval-missions", "2", "--no-progress", "--no-plots"]  # no step-0 validation: these test tuning, not it
#: --optimize on TINY: one rollout of PPO's largest n_steps (2048) on 1 env; every n_steps choice divides it.
TINY_OPTIMIZE = [*TINY, "--timesteps", "2048"]


def test_tuning_scenarios_are_disjoint_from_the_comparison():
    from agents.evaluation.scores import tuning_score
    from agents.evaluation.sets import scenario_set
    from agents.harness.tuning import tuning_scenarios

    tune = tuning_scenarios("TetherDeploy-v0", 4, 112345, 12345, 10)
    comp = scenario_set("TetherDeploy-v0", 10, seed=12345)
    assert not {s["seed"] for s in tune} & {s["seed"] for s in comp}
    assert all(any(v != 0 for v in s["options"]["randomize"].values()) for s in tune)  # no paper case
    with pytest.raises(ValueError, match="overlap"):
        tuning_scenarios("TetherDeploy-v0", 4, 12350, 12345, 10)
    eps = [{"success": True, "mission_time_min": 100.0}, {"success": False, "mission_time_min": 200.0}]
    assert tuning_score(eps, 200.0, extra_min=100.0) == 200.0  # (100 + 300) / 2


@pytest.mark.slow
def test_optimize_end_to_end_then_retrain_with_best(tmp_path, capsys):
    import yaml

    pytest.importorskip("stable_baselines3")
    from agents.harness import cli

    out = tmp_path / "tune"
    argv = ["--optimize", "--n-trials", "2", "--n-evaluations", "2", "--tune-episodes", "2", "--pruner", "none", "--out", str(out),
            *TINY_OPTIMIZE]
    assert cli.main(argv) == 0
    study = optuna.load_study(study_name="ppo_TetherDeploy-v0", storage=f"sqlite:///{out / 'study.db'}")
    done = finished(study)
    assert len(done) == 2 and all(t.state == TrialState.COMPLETE for t in done)
    # Every tuning episode of 12 min fails (the deployment takes ~125 min): max_time + penalty.
    assert all(t.value == pytest.approx(12.0 + FAIL_EXTRA_MIN) for t in done)
    assert all(sorted(t.intermediate_values) == [0, 1] for t in done)
    assert all(t.user_attrs["num_timesteps"] == 2048 for t in done)  # the budget, whatever n_steps was drawn
    rows = (out / "trials.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[1].startswith("0,COMPLETE,")
    assert (out / "optimization_history.png").is_file()
    best = yaml.safe_load((out / "best_hyperparams.yml").read_text())["TetherDeploy-v0"]
    assert best["gamma"] == pytest.approx(1 - study.best_params["one_minus_gamma"])
    # A rerun resumes the full study: nothing more runs.
    capsys.readouterr()
    assert cli.main(argv) == 0
    assert "this machine ran 0" in capsys.readouterr().out
    # The best YAML retrains through --config.
    re_out = tmp_path / "retrain"
    assert cli.main(["--config", str(out / "best_hyperparams.yml"), "--out", str(re_out), *TINY]) == 0
    saved = yaml.safe_load((re_out / "config.yaml").read_text())
    assert saved["hyperparams"]["learning_rate"] == best["learning_rate"]
    assert saved["hyperparams"]["policy_kwargs"]["net_arch"] == best["policy_kwargs"]["net_arch"]


@pytest.mark.slow
def test_seeds_on_two_workers_write_the_summary(tmp_path):
    import json

    from agents.harness import cli

    out = tmp_path / "seeds"
    assert cli.main(["--seed", "0", "1", "--workers", "2", "--out", str(out), *TINY]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [0, 1]
    m = summary["metrics"]["mean_mission_time_min"]
    assert m["n"] == 2 and m["mean"] == 12.0 and m["ci_low"] == m["ci_high"] == 12.0  # every episode hits the limit
    assert (out / "seed0" / "comparison.json").is_file() and (out / "seed1" / "comparison.json").is_file()
    assert (out / "learning_curve_seeds.png").is_file() and "mean_return" in (out / "summary.md").read_text()


@pytest.mark.parametrize("argv, message", [
    (["--optimize", "--seed", "0", "1"], "--optimize takes a single --seed"),
    (["--storage", "sqlite:///x.db"], "--storage and --workers apply to --optimize or to several --seed"),
    (["--optimize", "--storage", "mongodb://h/db"], "storage URL"),
    (["--optimize", "--storage", "postgresql+psycopg://nobody@127.0.0.1:1/x"], "cannot reach the database"),
])
def test_tuning_flag_errors(tmp_path, capsys, argv, message):
    pytest.importorskip("stable_baselines3")
    from agents.harness import cli

    with pytest.raises(SystemExit) as e:
        cli.main([*argv, "--out", str(tmp_path / "o"), *TINY_OPTIMIZE])
    assert e.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("n_envs, timesteps, need", [("1", "256", 2048), ("16", "4096", 32768)])
def test_optimize_refuses_a_budget_below_one_rollout(tmp_path, capsys, n_envs, timesteps, need):
    """A PPO trial trains at least one rollout of its n_steps (up to 2048) x n_envs: a smaller
    --timesteps would be exceeded (and recorded as the budget), so it is refused, naming both."""
    pytest.importorskip("stable_baselines3")
    from agents.harness import cli

    out = tmp_path / "o"
    with pytest.raises(SystemExit) as e:
        cli.main(["--optimize", "--n-trials", "1", "--n-evaluations", "1", "--tune-episodes", "1", "--pruner", "none",
                  "--out", str(out), *TINY, "--n-envs", n_envs, "--timesteps", timesteps])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"--timesteps {timesteps} " in err and f">= {need}" in err and f"2048 x {n_envs} envs" in err
    assert not out.exists()  # refused before anything is written


def test_plots_leave_the_global_matplotlib_style_alone(tmp_path):
    # optuna's matplotlib plots switch to the ggplot style; other figures must not inherit it.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna

    from agents.harness.tuning import write_plots

    before = dict(plt.rcParams)
    study = optuna.create_study()
    study.optimize(lambda t: t.suggest_float("x", 0.0, 1.0) + t.suggest_float("y", 0.0, 1.0), n_trials=3)
    assert write_plots(study, tmp_path)["optimization_history.png"] == "written"
    assert plt.rcParams["axes.prop_cycle"] == before["axes.prop_cycle"]
    assert plt.rcParams["axes.facecolor"] == before["axes.facecolor"]


# ---------------------------------------------------------------------------------------------
# Secrets: a storage URL's password is masked in everything written or printed
# ---------------------------------------------------------------------------------------------
SECRET = "S3cretPW-not-for-files"


@pytest.mark.parametrize("text, want", [
    (f"postgresql+psycopg://user:{SECRET}@host/db", "postgresql+psycopg://user:***@host/db"),
    (f"postgresql+psycopg//user:{SECRET}@h/db", "postgresql+psycopg//user:***@h/db"),  # malformed: colon missing
    (f"--storage=mysql://u:{SECRET}@h:3306/db", "--storage=mysql://u:***@h:3306/db"),
    (f"postgresql://u:{SECRET}@with@h/db", "postgresql://u:***@h/db"),  # an "@" in the password
    (f"cannot reach 'postgresql://u:{SECRET}@h/db' within 5 s", "cannot reach 'postgresql://u:***@h/db' within 5 s"),
    ("sqlite:////tmp/a@b/study.db", "sqlite:////tmp/a@b/study.db"),  # no password: unchanged
    ("postgresql+psycopg://user@host:5432/db", "postgresql+psycopg://user@host:5432/db"),
])
def test_redact_url(text, want):
    assert tuning.redact_url(text) == want


def test_write_command_masks_url_passwords(tmp_path):
    from agents.harness.rundir import write_command

    write_command(tmp_path, ["train.py", "--optimize", "--storage", f"postgresql+psycopg://user:{SECRET}@host/db",
                             f"--storage=postgresql+psycopg//user:{SECRET}@h/db", "--out", "runs/x"])
    text = (tmp_path / "command.txt").read_text()
    assert SECRET not in text
    assert "'postgresql+psycopg://user:***@host/db'" in text and "--out runs/x" in text


def test_a_malformed_url_is_refused_without_its_password():
    with pytest.raises(ValueError, match="bad storage URL") as e:
        cfg_for(f"postgresql+psycopg//user:{SECRET}@h/db")
    assert SECRET not in str(e.value) and "user:***@h/db" in str(e.value)
    cfg = cfg_for(f"postgresql+psycopg://user:{SECRET}@h/db")
    assert SECRET not in repr(cfg) and "user:***@h" in repr(cfg)


class CommandObjective(TinyObjective):
    """TinyObjective that writes a trial run dir's command.txt (as a training trial does) and fails
    its trial 1 with an error that names the storage URL."""

    def __init__(self, out: str, url: str):
        super().__init__()
        self.out, self.url = out, url

    def __call__(self, trial) -> float:
        from pathlib import Path

        from agents.harness.rundir import write_command

        d = Path(self.out) / "trials" / f"trial_{trial.number:04d}"
        d.mkdir(parents=True, exist_ok=True)
        write_command(d, ["train.py", "--optimize", "--storage", self.url, "--out", self.out])
        if trial.number == 1:
            raise RuntimeError(f"lost the connection to {self.url}")
        return super().__call__(trial)


def _files_holding(root, secret: str) -> list:
    return [str(p) for p in root.rglob("*") if p.is_file() and secret.encode() in p.read_bytes()]


def test_no_password_in_a_study_run_tree(tmp_path, capsys, caplog):
    """A tiny study, on PostgreSQL with a password in its URL: no file of the run tree, no line
    printed or logged, holds the password."""
    if not PG_URL:
        pytest.skip(PG_SKIP)
    from sqlalchemy.engine import make_url

    from agents import tune_classical

    url = make_url(PG_URL).set(password=SECRET).render_as_string(hide_password=False)  # trust auth ignores it
    out = tmp_path / "study"
    cfg = cfg_for(url, n_trials=3, workers=1, max_consecutive_errors=5)
    study, _ = run_study(cfg, CommandObjective(str(out), url))
    tuning.write_outputs(study, out, lambda raw: {"x": raw})
    assert (out / "trials" / "trial_0001" / "command.txt").is_file() and (out / "trials.csv").is_file()
    assert "lost the connection" in (out / "trials.csv").read_text()
    # The classical tuner's command line on the same storage.
    tc = tmp_path / "classical"
    assert tune_classical.main(["--scenario", "deploy", "--trials", "1", "--missions", "0", "--exact", "1",
                                "--out", str(tc), "--storage", url, "--study-name", f"test-{uuid.uuid4().hex[:10]}"]) == 0
    printed = capsys.readouterr()
    assert _files_holding(tmp_path, SECRET) == []
    assert SECRET not in printed.out + printed.err + caplog.text
    assert ":***@" in printed.out


def test_a_sigkilled_worker_does_not_fail_the_parent_when_the_others_finish(tmp_path):
    # One of two workers is killed -9 mid-trial: the other finishes the study (the lost trial is
    # retried), and run_study returns the study, so the outputs get written, with no RuntimeError.
    cfg = cfg_for(f"sqlite:///{tmp_path / 'study.db'}", n_trials=4, workers=2)
    obj = TinyObjective(hang_dir=str(tmp_path))
    marker = tmp_path / "hung"

    def kill_the_hung_one():
        t0 = time.monotonic()
        while not (marker.exists() and marker.read_text().strip()) and time.monotonic() - t0 < 60:
            time.sleep(0.05)
        os.kill(int(marker.read_text().split()[0]), signal.SIGKILL)

    import threading

    killer = threading.Thread(target=kill_the_hung_one)
    killer.start()
    study, reports = run_study(cfg, obj)
    killer.join()
    assert len(finished(study)) == 4 and len(reports) == 1


def test_workers_all_killed_is_a_clear_error(tmp_path, monkeypatch):
    cfg = cfg_for(f"sqlite:///{tmp_path / 'study.db'}", n_trials=4, workers=2)
    obj = TinyObjective(hang_dir=str(tmp_path))

    class Dead:  # both workers die at once (the OOM killer), before any trial
        def __init__(self, *a, **k):
            self.exitcode = -signal.SIGKILL
            self.pid = None

        def start(self):
            pass

        def join(self, *a):
            pass

        def is_alive(self):
            return False

    monkeypatch.setattr(tuning.mp.get_context("spawn"), "Process", Dead)
    with pytest.raises(tuning.WorkersLost, match=r"killed by SIGKILL.*0 of its 4 trials.*same command again"):
        run_study(cfg, obj)


def test_a_sqlite_study_runs_in_write_ahead_log_mode(tmp_path):
    # One commit per parameter of every trial: WAL with synchronous=NORMAL keeps them off the disk's
    # flush path; a killed process still loses nothing it committed.
    import sqlite3

    cfg = cfg_for(f"sqlite:///{tmp_path / 'study.db'}", n_trials=2, workers=1)
    run_study(cfg, TinyObjective())
    con = sqlite3.connect(tmp_path / "study.db")
    try:
        assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    finally:
        con.close()
    storage = tuning.make_storage(cfg)
    with storage.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA synchronous").fetchone()[0] == 1  # NORMAL
