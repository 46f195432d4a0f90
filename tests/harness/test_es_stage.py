"""The ES stage after training (config ``es_finetune``, ``--es-generations``): the main job's second
stage, its settings checked, and a toy run that leaves the fine-tuned run dir in ``<out>/es``."""

from __future__ import annotations

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("optuna")

from agents.harness import cli
from agents.harness.config import ES_STAGE_DEFAULTS, RunConfig, UsageError, check_es_stage, from_zoo, load_zoo_config
from agents.loading import load_policy, read_config


def test_defaults_fill_the_stage_and_generations_zero_is_off():
    assert check_es_stage(None) == ES_STAGE_DEFAULTS and ES_STAGE_DEFAULTS["generations"] == 0
    assert check_es_stage({"generations": 3})["popsize"] == ES_STAGE_DEFAULTS["popsize"]
    cfg = RunConfig()
    assert cfg.es_finetune["generations"] == 0 and "es_finetune" not in cfg.to_dict()


@pytest.mark.parametrize("bad, word", [
    ({"generation": 3}, "unknown es_finetune key"),
    ({"popsize": 2}, "es_finetune.popsize"),
    ({"sigma0": float("nan")}, "es_finetune.sigma0"),
    ({"sigma0": 1.5}, "es_finetune.sigma0"),
    ({"validation_missions": 0}, "es_finetune.validation_missions"),
    ([1, 2], "es_finetune must be a mapping"),
])
def test_bad_stage_settings_are_refused_by_name(bad, word):
    with pytest.raises(UsageError, match=word):
        check_es_stage(bad)


def test_the_main_job_config_has_the_stage_and_a_200_mission_verdict():
    # python train.py: PPO on TetherRetrieve-v0, then the ES stage; its verdict pairs 200 missions.
    cfg = from_zoo("ppo", "TetherRetrieve-v0", load_zoo_config("ppo", "TetherRetrieve-v0"))
    assert cfg.es_finetune["generations"] > 0 and cfg.eval_missions >= 200
    assert RunConfig.from_dict(cfg.to_dict()).es_finetune == cfg.es_finetune  # survives config.yaml
    deploy = from_zoo("ppo", "TetherDeploy-v0", load_zoo_config("ppo", "TetherDeploy-v0"))
    assert deploy.es_finetune["generations"] == 0


def test_the_flag_overrides_the_config():
    plan = cli.resolve(cli.build_parser().parse_args(["--es-generations", "0", "--out", "/tmp/never-written"]))
    assert plan.configs[0].es_finetune["generations"] == 0
    plan = cli.resolve(cli.build_parser().parse_args(["--es-generations", "4", "--out", "/tmp/never-written"]))
    es = plan.configs[0].es_finetune
    argv = cli.es_stage_argv(plan.configs[0], plan.outs[0])
    assert es["generations"] == 4 and argv[argv.index("--generations") + 1] == "4"
    assert argv[argv.index("--out") + 1].endswith("never-written/es")


@pytest.mark.slow
def test_a_toy_run_trains_then_fine_tunes_into_out_es(tmp_path, capsys):
    out = tmp_path / "run"
    stage = "es_finetune={'generations': 1, 'popsize': 4, 'missions': 1, 'paper_starts': 0, 'validation_missions': 1}"
    assert cli.main(["--timesteps", "4096", "--val-freq", "0", "--eval-sets", "paper", "--no-progress", "--no-plots",
                     "--hyperparams", stage, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    es_cfg = read_config(out / "es" / "config.yaml")
    assert "es_finetune" not in es_cfg and es_cfg["es_finetuned"]["generations"] == 1
    assert read_config(out / "config.yaml")["es_finetune"]["generations"] == 1
    load_policy(out / "es")
    # The job ends with the fine-tuned policy's verdict, naming its comparison.
    last = [ln for ln in text.splitlines() if ln.startswith("verdict")][-1]
    assert str(out / "es" / "comparison.md") in last
