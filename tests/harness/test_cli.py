"""End-to-end tests of the train.py CLI (agents.harness.cli) with short runs."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

from agents.evaluation.rollout import run_scenarios
from agents.evaluation.sets import scenario_set
from agents.harness import cli as train
from agents.loading import load_policy
from agents.mission_function import MissionFunctionPolicy
from tether_env.envs.core import make_params

ROOT = Path(__file__).resolve().parents[2]

METRIC_KEYS = [
    "success_rate",
    "mission_time_min",
    "final_mission_function",
    "final_abs_theta_deg",
    "final_abs_phi_deg",
    "final_length_error_km",
    "peak_tension_N",
    "return",
]


#: The classical laws of every comparison; rate_tracking once agents.rate_tracking is on the branch.
CLASSICAL = {"mission_function", "length_rate"} | (
    {"rate_tracking"} if importlib.util.find_spec("agents.rate_tracking") is not None else set())
#: Keep the CLI tests fast: the mission set has its own test (test_eval_sets.py).
FAST_SETS = ["--eval-sets", "paper,randomized"]


def _check_comparison(d: Path, algo: str, n_episodes: int, sets=("paper", "randomized")) -> dict:
    comp = json.loads((d / "comparison.json").read_text())
    assert set(comp["policies"]) == CLASSICAL | {algo}
    assert list(comp["sets"]) == list(sets)
    assert comp["sets"]["randomized"]["policies"] == comp["policies"]
    assert comp["sets"]["paper"]["policies"][algo]["episodes"] == comp["policies"][algo]["episodes"][:1]
    for pol in comp["policies"].values():
        for m in METRIC_KEYS:
            assert f"mean_{m}" in pol and f"std_{m}" in pol
        assert len(pol["episodes"]) == n_episodes
        assert pol["episodes"][0]["paper_case"]
    assert (d / "comparison.md").read_text().count("|") > 10
    return comp


def test_ppo_deploy_command_as_documented(tmp_path):
    out = tmp_path / "ppo"
    rc = train.main(
        ["--algo", "ppo", "--env", "TetherDeploy-v0", "--timesteps", "2048", "--n-envs", "4", "--seed", "0",
         "--eval-episodes", "2", "--out", str(out), "--no-progress", *FAST_SETS]
    )
    assert rc == 0
    comp = _check_comparison(out, "ppo", 2)
    for f in ("model.zip", "vecnormalize.npz", "config.yaml", "command.txt", "episodes.csv",
              "learning_curve.png", "time_histories.png", "ground_tracks.png"):
        assert (out / f).is_file(), f
    # The baseline completes the paper's deployment.
    assert comp["policies"]["mission_function"]["episodes"][0]["success"]
    # Reload and re-evaluate: the saved model reproduces the table exactly.
    pol = load_policy(out)
    obs0, _ = gym.make("TetherDeploy-v0").reset(seed=0)
    a1, _ = pol.predict(obs0)
    a2, _ = pol.predict(np.stack([obs0] * 3))
    assert a1.shape == (1,) and a2.shape == (3, 1)
    out2 = tmp_path / "ev"
    assert train.main(["--evaluate", str(out), "--eval-episodes", "2", "--out", str(out2), "--no-progress", "--no-plots",
                       *FAST_SETS]) == 0
    comp2 = json.loads((out2 / "comparison.json").read_text())
    assert comp2["policies"] == comp["policies"]


def test_sac_train_save_resume(tmp_path):
    out = tmp_path / "sac"
    args = ["--algo", "sac", "--env", "TetherRetrieve-v0", "--env-kwargs", "max_time_min=10", "--n-envs", "2",
            "--hyperparams", "learning_starts=100", "batch_size=64", "train_freq=4", "buffer_size=5000", "--val-freq", "0", "--eval-episodes", "2", "--no-progress", "--no-plots",
            "--checkpoint-freq", "200", *FAST_SETS]
    assert train.main([*args, "--timesteps", "600", "--out", str(out)]) == 0
    _check_comparison(out, "sac", 2)
    assert (out / "replay_buffer.pkl").is_file() and (out / "checkpoint" / "model.zip").is_file()
    summ = json.loads((out / "train_summary.json").read_text())
    assert summ["num_timesteps"] == 600
    # Resume: the step count continues, from the saved replay buffer and VecNormalize stats.
    out2 = tmp_path / "resumed"
    assert train.main(["--resume", str(out), "--timesteps", "200", "--out", str(out2), "--no-progress", "--no-plots",
                       "--eval-episodes", "1"]) == 0
    summ2 = json.loads((out2 / "train_summary.json").read_text())
    assert summ2["start_timesteps"] == 600 and summ2["num_timesteps"] == 800


def test_baseline_evaluation_is_deterministic():
    env_id, kw = "TetherRetrieve-v0", {"max_time_min": 30}
    sc = scenario_set(env_id, 3)
    pol = MissionFunctionPolicy(make_params("retrieve", **kw))
    r1 = run_scenarios(pol, env_id, kw, sc)
    r2 = run_scenarios(pol, env_id, kw, sc)
    assert r1.episodes == r2.episodes
    assert r1.history["l_km"] == r2.history["l_km"]
    # Episode 0 is the paper's case; the others are perturbed.
    assert r1.history["l_km"][0] == pytest.approx(100.0)
    assert len({e["return"] for e in r1.episodes}) == 3


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--algo", "nope"], "invalid choice"),
        (["--env", "CartPole-v1"], "invalid choice"),
        (["--env-kwargs", "bogus_key=1"], "bogus_key"),
        (["--env-kwargs", "max_time_min=-5"], "max_time_min"),
        (["--env-kwargs", "noequals"], "key=value"),
        (["--hyperparams", "not_a_param=3"], "unknown hyperparameter"),
        (["--timesteps", "-1"], "--timesteps"),
        (["--evaluate", "/nonexistent/model.zip"], "not found"),
    ],
)
def test_bad_flags_fail_before_training(tmp_path, capsys, argv, message):
    out = tmp_path / "never"
    with pytest.raises(SystemExit) as e:
        train.main([*argv, "--out", str(out), "--no-progress"])
    assert e.value.code != 0
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_bad_config_and_existing_out(tmp_path, capsys):
    cfg = tmp_path / "bad.yml"
    cfg.write_text("TetherRetrieve-v0:\n  learning_rat: 0.001\n")
    with pytest.raises(SystemExit):
        train.main(["--config", str(cfg), "--out", str(tmp_path / "x")])
    assert "learning_rat" in capsys.readouterr().err
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("x")
    with pytest.raises(SystemExit):
        train.main(["--out", str(busy)])
    assert "--force" in capsys.readouterr().err
    if importlib.util.find_spec("tensorboard") is None:
        with pytest.raises(SystemExit):
            train.main(["--tensorboard", str(tmp_path / "tb"), "--out", str(tmp_path / "y")])
        assert "tensorboard" in capsys.readouterr().err


def test_help_lists_flags(capsys):
    with pytest.raises(SystemExit) as e:
        train.main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for flag in ("--algo", "--env", "--env-kwargs", "--timesteps", "--n-envs", "--seed", "--config", "--eval-episodes",
                 "--out", "--tensorboard", "--resume", "--no-progress", "--evaluate", "--force"):
        assert flag in text


def test_sigint_saves_model_and_comparison(tmp_path):
    out = tmp_path / "intr"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "train.py"), "--algo", "ppo", "--env", "TetherRetrieve-v0", "--timesteps", "10000000",
         "--env-kwargs", "max_time_min=10", "--n-envs", "2", "--eval-episodes", "1", "--out", str(out), "--no-progress",
         "--no-plots", *FAST_SETS],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT,
    )
    lines = []
    deadline = time.time() + 60
    try:
        for line in proc.stdout:
            lines.append(line)
            if "validation at step 0" in line:  # the shipped ppo.yml validates first (val_freq)
                break
            assert time.time() < deadline, "".join(lines)
        time.sleep(1.5)
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, "".join(lines) + rest
    assert (out / "model.zip").is_file()
    summ = json.loads((out / "train_summary.json").read_text())
    assert summ["interrupted"] and 0 < summ["num_timesteps"] < 10000000
    _check_comparison(out, "ppo", 1)


def test_action_maps_and_features():
    from agents.action_map import ResidualMixer

    p = make_params("retrieve")
    rng = np.random.default_rng(0)
    import gymnasium as gym

    env = gym.make("TetherRetrieve-v0")
    obs, _ = env.reset(seed=0)
    obs = np.stack([obs, obs * 0.9])
    base, _ = MissionFunctionPolicy(p).predict(obs)
    res = ResidualMixer(p, 1.0, "residual")
    np.testing.assert_allclose(res.combine(obs, np.zeros((2, 1))), base, atol=1e-6)
    eq = ResidualMixer(p, 1.5, "equilibrium", features=True)
    a = eq.combine(obs, np.zeros((2, 1)))
    t_n = (a[:, 0] + 1) / 2 * (p.tension_max_N - p.tension_min_N) + p.tension_min_N
    t_eq = 3 * p.mass_kg * (p.omega_rad_s**2) * obs[:, 0] * max(p.l0_km, p.lm_km) * 1000
    np.testing.assert_allclose(t_n, t_eq, rtol=1e-4)
    aug = eq.augment(obs)
    assert aug.shape == (2, len(obs[0]) + 2) and np.isfinite(aug).all()  # the env obs + 2 features
    assert eq.combine(obs[0], rng.uniform(-1, 1, (1,))).shape == (1,)


@pytest.mark.parametrize("name, kw, warned", [
    ("ppo_TetherDeploy-v0", ["l0_km=100", "lm_km=2"], "flies l0 0.5-100 km and lm 2-150 km (a retrieval: l0 > lm)"),
    ("ppo_TetherDeploy-v0", ["l0_km=2", "lm_km=50", "lm_range_km=[20, 300]"], "flies lm 20-300 km"),
    ("ppo_TetherDeploy-v0", ["l0_km=2", "lm_km=50"], None),
    ("selector_TetherDeploy-v0", ["lm_km=10"], "flies lm 10-150 km"),  # the mission set adds the standard ranges
])
def test_evaluate_warns_once_outside_the_training_missions(tmp_path, monkeypatch, name, kw, warned):
    import warnings

    from agents.harness.experiment import Experiment

    ran = []
    monkeypatch.setattr(Experiment, "evaluate", lambda self, policy=None, **k: ran.append(policy))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert train.main(["--evaluate", str(ROOT / "agents" / "pretrained" / name), "--eval-env-kwargs", *kw,
                           "--out", str(tmp_path / "ev"), "--no-plots"]) == 0
    msgs = [str(w.message) for w in caught if "trained on" in str(w.message)]
    assert len(ran) == 1
    if warned is None:
        assert msgs == []
    else:
        assert len(msgs) == 1 and warned in msgs[0] and "outside what it was trained for" in msgs[0], msgs
