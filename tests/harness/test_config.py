"""RunConfig resolution, validation and the literal parser (unit tests, no training)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from agents.harness import cli
from agents.harness.config import (
    RunConfig,
    UsageError,
    apply_overrides,
    from_zoo,
    load_zoo_config,
    parse_kv,
    parse_policy_kwargs,
    resume_changes,
)

ROOT = Path(__file__).resolve().parents[2]


def test_yaml_round_trip_and_shipped_configs():
    cfg = from_zoo("ppo", "TetherRetrieve-v0", load_zoo_config("ppo", "TetherRetrieve-v0"))
    assert RunConfig.from_yaml(cfg.to_yaml()) == cfg
    assert cfg.hyperparams["policy_kwargs"] == {"net_arch": [64, 64], "log_std_init": -2.0}
    assert cfg.action_map.residual_base == "rate_tracking" and cfg.action_map.obs_features
    assert cfg.env_kwargs["l0_range_km"] == [20.0, 150.0] and cfg.env_kwargs["lm_range_km"] == [0.5, 5.0]
    dep = from_zoo("ppo", "TetherDeploy-v0", load_zoo_config("ppo", "TetherDeploy-v0"))
    assert dep.action_map.residual_units == "law" and RunConfig.from_yaml(dep.to_yaml()) == dep
    for d in ("ppo_TetherDeploy-v0", "ppo_TetherRetrieve-v0", "selector_TetherDeploy-v0", "ppo_es_TetherRetrieve-v0"):
        saved = RunConfig.from_yaml(ROOT / "agents" / "pretrained" / d / "config.yaml")
        assert RunConfig.from_yaml(saved.to_yaml()) == saved
    with pytest.raises(Exception):
        cfg.seed = 3  # frozen


def test_overrides_go_to_their_fields():
    cfg = from_zoo("ppo", "TetherDeploy-v0", {})
    new = apply_overrides(cfg, {"learning_rate": 1e-4, "n_timesteps": "2e4", "residual_scale": 0.5})
    assert new.hyperparams["learning_rate"] == 1e-4 and new.timesteps == 20000 and new.action_map.residual_scale == 0.5
    assert cfg.timesteps != 20000  # the original is unchanged


@pytest.mark.parametrize("hp, word", [
    ({"learning_rate": -1}, "learning_rate"), ({"n_steps": 0}, "n_steps"), ({"gamma": 2}, "gamma"),
    ({"gamma": "x"}, "gamma"), ({"batch_size": 1.5}, "batch_size"), ({"n_epochs": True}, "n_epochs"),
    ({"learning_rate": float("nan")}, "learning_rate"), ({"nope": 1}, "unknown hyperparameter"),
])
def test_bad_hyperparams_are_usage_errors(hp, word):
    with pytest.raises(UsageError, match=word):
        apply_overrides(from_zoo("ppo", "TetherDeploy-v0", {}), hp)


@pytest.mark.parametrize("argv, word", [
    (["--hyperparams", "learning_rate=-1"], "learning_rate"),
    (["--hyperparams", "n_steps=0"], "n_steps"),
    (["--hyperparams", "gamma=2"], "gamma"),
    (["--seed", "-1"], "--seed"),
    (["--env-kwargs", "l0_km="], "l0_km"),
    (["--eval-env-kwargs", "lm_km="], "lm_km"),
    (["--hyperparams", "policy_kwargs=__import__('os').system('true')"], "not allowed"),
])
def test_cli_refuses_bad_values(tmp_path, capsys, argv, word):
    with pytest.raises(SystemExit) as e:
        cli.main([*argv, "--out", str(tmp_path / "never"), "--no-progress"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert word in err and "Traceback" not in err
    assert not (tmp_path / "never").exists()


def test_non_dict_env_entry(tmp_path, capsys):
    cfg = tmp_path / "c.yml"
    cfg.write_text("TetherRetrieve-v0: 5\n")
    with pytest.raises(SystemExit):
        cli.main(["--config", str(cfg), "--out", str(tmp_path / "x")])
    assert "must be a dict" in capsys.readouterr().err
    cfg.write_text("default: [1, 2]\nTetherRetrieve-v0: {}\n")
    with pytest.raises(UsageError, match="default"):
        load_zoo_config("ppo", "TetherRetrieve-v0", cfg)


def test_policy_kwargs_literal_parser():
    assert parse_policy_kwargs("dict(net_arch=[64, 64], activation_fn=nn.Tanh, log_std_init=-1.0)") == {
        "net_arch": [64, 64], "activation_fn": "Tanh", "log_std_init": -1.0}
    assert parse_policy_kwargs("{'net_arch': dict(pi=[32], vf=[32]), 'activation_fn': torch.nn.ReLU}")["activation_fn"] == "ReLU"
    for bad in ("os.system('x')", "dict(a=open('f'))", "[1] * 10**9", "lambda: 0", "dict(activation_fn=os.ReLU)",
                "().__class__.__bases__[0].__subclasses__()", "dict(**{'a': 1})", "1"):
        with pytest.raises(UsageError):
            parse_policy_kwargs(bad)
    with pytest.raises(UsageError, match="activation_fn"):
        parse_policy_kwargs({"activation_fn": "Softmax2d"})


def test_escape_attempt_in_a_run_config_runs_nothing(tmp_path, capsys):
    """The string that escaped the old eval sandbox (a subclass walk to os.system) via --evaluate."""
    run = tmp_path / "run"
    run.mkdir()
    marker = tmp_path / "pwned"
    payload = ("[c for c in ().__class__.__base__.__subclasses__() if c.__name__ == 'catch_warnings'][0]()"
               f"._module.__builtins__['__import__']('os').system('touch {marker}')")
    cfg = RunConfig.from_yaml(ROOT / "agents" / "pretrained" / "ppo_TetherDeploy-v0" / "config.yaml").to_dict()
    cfg["hyperparams"]["policy_kwargs"] = payload
    import yaml

    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    (run / "policy.npz").write_bytes((ROOT / "agents" / "pretrained" / "ppo_TetherDeploy-v0" / "policy.npz").read_bytes())
    with pytest.raises(SystemExit):
        cli.main(["--evaluate", str(run), "--out", str(tmp_path / "ev"), "--no-plots"])
    assert "not allowed" in capsys.readouterr().err
    assert not marker.exists()


def test_parse_kv_empty_value():
    with pytest.raises(UsageError, match="empty value"):
        parse_kv(["l0_km="], "--env-kwargs")
    assert parse_kv(["l0_km=2", "randomize={l_km: 5}"], "x") == {"l0_km": 2, "randomize": {"l_km": 5}}


def test_resume_changes():
    saved = from_zoo("ppo", "TetherDeploy-v0", load_zoo_config("ppo", "TetherDeploy-v0"))
    assert resume_changes(saved, apply_overrides(saved, {"learning_rate": 1e-5})) == {"learning_rate": 1e-5}
    with pytest.raises(UsageError, match="policy_kwargs"):
        resume_changes(saved, apply_overrides(saved, {"policy_kwargs": "dict(net_arch=[8])"}))
    with pytest.raises(UsageError, match="TetherRetrieve-v0"):
        resume_changes(saved, saved.replace(env_id="TetherRetrieve-v0"))
    with pytest.raises(UsageError, match="action map"):
        resume_changes(saved, apply_overrides(saved, {"residual_scale": 0.3}))


def test_help_without_the_train_extra():
    """--help imports neither yaml nor torch nor SB3 (they are blocked here)."""
    code = (
        "import sys, importlib.abc\n"
        "class B(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path, target=None):\n"
        "        if name.split('.')[0] in ('yaml', 'torch', 'stable_baselines3', 'tqdm'): raise ImportError(name)\n"
        "sys.meta_path.insert(0, B())\n"
        "sys.argv = ['train.py', '--help']\n"
        "import runpy; runpy.run_path('train.py', run_name='__main__')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "--seed" in r.stdout and "training seed" in r.stdout
