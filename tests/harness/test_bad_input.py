"""Bad input to the command lines: each is refused at once, before any training or output, with exit
status 2 and one error line naming the value (argparse's ``prog: error: ...``), never a traceback.

Every command line runs in-process through its ``main(argv)``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from agents.harness import cli  # noqa: E402
from agents.loading import PRETRAINED_DIR  # noqa: E402

QUICK = ["--env", "TetherDeploy-v0", "--timesteps", "64", "--n-envs", "1", "--eval-episodes", "1", "--eval-sets", "paper",
         "--val-freq", "0", "--no-progress", "--no-plots"]
#: --optimize on QUICK: one rollout of PPO's largest n_steps (2048) on 1 env.
QUICK_OPTIMIZE = [*QUICK, "--timesteps", "2048", "--n-trials", "1", "--tune-episodes", "1", "--n-evaluations", "1"]
DEEP = "[" * 3000 + "]" * 3000


def refused(main, argv, capsys, *words: str, prog: str | None = None) -> str:
    """Run ``main(argv)``: SystemExit 2, and the last stderr line is ``<prog>: error: ...`` holding every word."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    line = err.rstrip("\n").splitlines()[-1]
    assert ": error: " in line and (prog is None or line.startswith(f"{prog}: error: ")), err
    for w in words:
        assert w in line, (w, line)
    return line


def _no_run(out: Path) -> None:
    """Nothing was trained: no model anywhere under ``out``."""
    assert not out.exists() or not list(out.rglob("model.zip"))


# ---------------------------------------------------------------------------------------------
# train.py
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("argv, words", [
    (["--device", "foo"], ["--device 'foo'", "cpu, cuda"]),
    (["--hyperparams", "policy_kwargs=dict(net_arch=[-1])"], ["net_arch", "layer width -1", "1..65536"]),
    (["--hyperparams", "policy_kwargs=dict(net_arch=[100000000])"], ["layer width 100000000", "1..65536"]),
    (["--hyperparams", "policy_kwargs=dict(net_arch=dict(pi=[8192, 8192], vf=[64]))"], ["net_arch['pi'] [8192, 8192]", "weights"]),
    (["--algo", "sac", "--hyperparams", "buffer_size=1000000000000"], ["buffer_size 1000000000000", "GiB"]),
    (["--eval-env-kwargs", "l0_km=0.0001"], ["--eval-env-kwargs", "l0_km must be in [0.001, 100000] km", "0.0001"]),
    (["--env-kwargs", f"randomize={DEEP}"], ["--env-kwargs randomize", "nested more than 64 levels"]),
    (["--eval-env-kwargs", "max_time_min=1e308"], ["--eval-env-kwargs", "at most 1e+09 are allowed", "max_time_min 1e+308"]),
    (["--env-kwargs", "max_time_min=1e308"], ["--env-kwargs", "at most 1e+09 are allowed", "max_time_min 1e+308"]),
    (["--env-kwargs", "render_mode=human"], ["--env-kwargs", "render_mode", "None or 'rgb_array'", "'human'"]),
    (["--eval-env-kwargs", f"randomize={DEEP}"], ["--eval-env-kwargs randomize", "nested more than 64 levels"]),
    (["--optimize", "--storage", "sqlite:////proc/nope/study.db"], ["sqlite:////proc/nope/study.db", "/proc/nope"]),
    (["--optimize", "--study-name", "a" * 20000], ["study_name must be at most 512 characters", "got 20000"]),
])
def test_train_flags(tmp_path, capsys, argv, words):
    out = tmp_path / "o"
    refused(cli.main, [*QUICK_OPTIMIZE, *argv, "--out", str(out)] if "--optimize" in argv else [*QUICK, *argv, "--out", str(out)],
            capsys, *words, prog="train.py")
    _no_run(out)


def test_train_out_that_cannot_be_a_directory(tmp_path, capsys):
    refused(cli.main, [*QUICK, "--out", "/proc/x"], capsys, "--out /proc/x", "cannot create a directory in /proc")
    f = tmp_path / "file"
    f.write_text("")
    refused(cli.main, [*QUICK, "--out", str(f / "run")], capsys, f"--out {f / 'run'}", f"{f} is not a directory")


def _bad_run(tmp_path, edit, name="ppo_TetherRetrieve-v0") -> Path:
    d = tmp_path / "run"
    shutil.copytree(PRETRAINED_DIR / name, d)
    edit(d)
    return d


def _set_obs_dim(value):
    def edit(d):
        cfg = d / "config.yaml"
        cfg.write_text(cfg.read_text().replace("obs_dim: 11", f"obs_dim: {value}"))
    return edit


def _npz_of(n):
    def edit(d):
        import numpy as np

        from agents.obs_stats import ObsNormalizer

        ObsNormalizer(obs_mean=np.zeros(n), obs_var=np.ones(n), obs_count=1.0).save(d / "vecnormalize.npz")
    return edit


@pytest.mark.parametrize("edit, words", [
    (_set_obs_dim("eleven"), ["config.yaml: obs_dim must be a positive integer", "'eleven'"]),
    (_set_obs_dim("[11]"), ["obs_dim must be a positive integer", "[11]"]),
    (_set_obs_dim(5), ["obs_dim 5 does not fit the model", "takes 13 entries (11 of the env and 2 features)"]),
    (lambda d: (d / "config.yaml").unlink(), ["has no config.yaml: the model takes 13 observation entries and the env gives 11",
                                              "obs_features"]),
    (_npz_of(11), ["vecnormalize.npz holds statistics of 11 observation entries", "takes 13"]),
    (lambda d: (d / "vecnormalize.npz").unlink(), ["normalize: True, but there is no vecnormalize.npz"]),
])
def test_evaluate_bad_run_dirs(tmp_path, capsys, edit, words):
    run = _bad_run(tmp_path, edit)
    out = tmp_path / "ev"
    refused(cli.main, ["--evaluate", str(run), "--out", str(out), "--eval-sets", "paper", "--no-plots"], capsys, *words,
            prog="train.py")
    assert not (out / "comparison.json").exists()


# ---------------------------------------------------------------------------------------------
# The other engines
# ---------------------------------------------------------------------------------------------
def test_es(tmp_path, capsys):
    from agents.harness import es

    f = tmp_path / "passwd"
    f.write_text("root:x:0:0\n")
    sel = PRETRAINED_DIR / "selector_TetherDeploy-v0"
    refused(es.main, ["--model", str(sel), "--out", str(tmp_path / "es"), "--generations", "0", "--no-evaluate"], capsys,
            str(sel), "is a gain selector", "no output layer")
    assert not (tmp_path / "es").exists()
    for out in (f, Path("/etc/passwd")):
        if out.exists():
            refused(es.main, ["--model", str(PRETRAINED_DIR / "ppo_TetherDeploy-v0"), "--out", str(out), "--generations", "0"],
                    capsys, f"--out {out} exists and is not a directory")
    assert f.read_text() == "root:x:0:0\n"


@pytest.mark.parametrize("value", ["[a]", "Foo-v0", "5"])
def test_es_and_render_refuse_a_saved_env_id_that_is_no_tether_env(tmp_path, capsys, value):
    from agents import render_cli
    from agents.harness import es

    run = _bad_run(tmp_path, lambda d: (d / "config.yaml").write_text(
        "\n".join(f"env_id: {value}" if ln.startswith("env_id:") else ln for ln in (d / "config.yaml").read_text().splitlines())))
    words = [f"{run / 'config.yaml'}: env_id must be one of", "TetherDeploy-v0"]
    refused(es.main, ["--model", str(run), "--out", str(tmp_path / "es"), "--generations", "0", "--no-evaluate"], capsys, *words)
    refused(render_cli.main, ["--model", str(run), "--env", "TetherRetrieve-v0", "--out", str(tmp_path / "e.gif")], capsys, *words)
    assert not (tmp_path / "e.gif").exists()


def test_selector(tmp_path, capsys):
    from agents.harness import selector

    f = tmp_path / "passwd"
    f.write_text("x\n")
    for out in (f, Path("/etc/passwd")):
        if out.exists():
            refused(selector.main, ["--env", "TetherDeploy-v0", "--out", str(out), "--episodes", "2", "--paper-starts", "1",
                                    "--steps", "1", "--no-evaluate"], capsys, f"--out {out} exists and is not a directory")


def test_selector_summary_of_deep_json(tmp_path, capsys):
    from agents.harness import selector

    for s in (0, 1):
        d = tmp_path / f"seed{s}"
        d.mkdir()
        for f in ("comparison.json", "selector_log.csv"):
            (d / f).write_text("{}\n")
        (d / "train_summary.json").write_text("[" * 100000 + "]" * 100000)
    refused(selector.main, ["--env", "TetherDeploy-v0", "--out", str(tmp_path), "--seed", "0", "1", "--summary-only"], capsys,
            f"cannot parse {tmp_path / 'seed0' / 'train_summary.json'}: nested more than 64 levels deep")


def test_selector_runs_as_a_module():
    """``python -m agents.harness.selector`` reaches its argument checks (main ran before the module was whole)."""
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    r = subprocess.run([sys.executable, "-m", "agents.harness.selector", "--env", "TetherDeploy-v0", "--out", "/etc/passwd"],
                       capture_output=True, text=True, cwd=root, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "--out /etc/passwd exists and is not a directory" in r.stderr


TUNE = ["--scenario", "deploy", "--trials", "1", "--missions", "0", "--exact", "1"]


@pytest.mark.parametrize("argv, words", [
    (["--seed", "-1"], ["--seed must be an integer >= 0, got -1"]),
    (["--sampler-seed", "-1"], ["--sampler-seed must be an integer >= 0, got -1"]),
    (["--storage", "notaurl"], ["bad storage URL 'notaurl'"]),
    (["--storage", "postgresql+psycopg://u@127.0.0.1:1/db"], ["cannot reach the database at postgresql+psycopg://u@127.0.0.1:1/db"]),
    (["--x0", "[" * 100000 + "]" * 100000], ["--x0", "nested more than 64 levels"]),
    (["--x0", "[1, 2]"], ["--x0 must be a JSON dict"]),
    (["--study-name", "s" * 600], ["study_name must be at most 512 characters"]),
])
def test_tune_classical(tmp_path, capsys, argv, words):
    from agents import tune_classical

    out = tmp_path / "tc"
    refused(tune_classical.main, [*TUNE, *argv, "--out", str(out)], capsys, *words, prog="python -m agents.tune_classical")
    assert not (out / "trials.csv").exists()


def test_tune_classical_out_file(tmp_path, capsys):
    from agents import tune_classical

    f = tmp_path / "f"
    f.write_text("")
    refused(tune_classical.main, [*TUNE, "--out", str(f)], capsys, f"--out {f} exists and is not a directory")


@pytest.mark.parametrize("argv, words", [
    (["--env", "Foo-v0"], ["--env", "'Foo-v0'", "TetherDeploy-v0"]),
    (["--seed", "-1"], ["--seed", "-1", ">= 0"]),
    (["--every", "0"], ["every", "got 0"]),
    (["--model", str(PRETRAINED_DIR / "ppo_TetherRetrieve-v0"), "--env", "TetherDeploy-v0"],
     ["trained on TetherRetrieve-v0, not on TetherDeploy-v0"]),
])
def test_render(tmp_path, capsys, argv, words):
    from agents import render_cli

    gif = tmp_path / "e.gif"
    refused(render_cli.main, [*argv, "--out", str(gif)], capsys, *words)
    assert not gif.exists()


def test_render_outputs_that_are_directories(tmp_path, capsys):
    from agents import render_cli

    refused(render_cli.main, ["--out", str(tmp_path)], capsys, f"--out {tmp_path} exists and is not a regular file")
    refused(render_cli.main, ["--out", str(tmp_path / "e.gif"), "--track", str(tmp_path)], capsys,
            f"--track {tmp_path} exists and is not a regular file")
    assert not (tmp_path / "e.gif").exists()


# ---------------------------------------------------------------------------------------------
# Paths the OS refuses to look up, and storage files that are no database
# ---------------------------------------------------------------------------------------------
def test_a_name_over_name_max_is_refused_in_one_line(tmp_path, capsys):
    """A path component over NAME_MAX (255 bytes) makes the lookup itself fail (ENAMETOOLONG)."""
    from agents import render_cli
    from agents.harness import es, recipes, selector

    long = str(tmp_path / ("n" * 300))
    ppo = str(PRETRAINED_DIR / "ppo_TetherDeploy-v0")
    refused(cli.main, [*QUICK, "--out", long], capsys, f"--out {long}", "not a usable path")
    refused(cli.main, ["--evaluate", long, "--out", str(tmp_path / "o")], capsys, f"model not found: {long}")
    refused(cli.main, [*QUICK, "--config", long, "--out", str(tmp_path / "o")], capsys, f"config file {long}")
    refused(es.main, ["--model", long, "--out", str(tmp_path / "es"), "--generations", "0", "--no-evaluate"], capsys, long)
    refused(es.main, ["--model", ppo, "--out", long, "--generations", "0"], capsys, f"--out {long}")
    refused(selector.main, ["--env", "TetherDeploy-v0", "--out", long], capsys, f"--out {long}")
    refused(render_cli.main, ["--out", long], capsys, f"--out {long}")
    refused(render_cli.main, ["--out", str(tmp_path / "e.gif"), "--track", long], capsys, f"--track {long}")
    refused(recipes.main, ["TetherDeploy-v0", "--toy", "--out", long], capsys, f"--out {long}")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_recipes_refuses_an_out_no_directory_can_be_made_in(tmp_path, capsys):
    from agents.harness import recipes, selector

    refused(recipes.main, ["TetherDeploy-v0", "--toy", "--out", "/proc/x"], capsys, "--out /proc/x",
            "cannot create a directory in /proc", prog="python -m agents.harness.recipes")
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    refused(recipes.main, ["TetherDeploy-v0", "--toy", "--out", str(loop)], capsys, f"--out {loop}",
            "broken symbolic link")
    refused(selector.main, ["--env", "TetherDeploy-v0", "--out", str(loop)], capsys, f"--out {loop}", "broken symbolic link")
    refused(cli.main, [*QUICK, "--out", str(loop)], capsys, f"--out {loop}", "broken symbolic link")


def test_a_sqlite_storage_that_is_no_database_is_refused(tmp_path, capsys):
    from agents import tune_classical

    f = tmp_path / "afile"
    f.write_text("x\n")
    url = f"sqlite:///{f}"
    refused(tune_classical.main, [*TUNE, "--storage", url, "--out", str(tmp_path / "tc")], capsys, url,
            "file is not a database", prog="python -m agents.tune_classical")
    assert f.read_text() == "x\n"
