"""Training and reloading a learned gain selector (agents/harness/selector.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from agents import gain_selector
from agents.evaluation import sets as evaluation
from agents.evaluation.seeds import SELECTOR_BLOCK, SELECTOR_SEED, selector_data_seeds
from agents.evaluation.sets import policy_score, validation_score
from agents.harness import cli as train
from agents.harness import selector
from agents.harness.config import SELECTOR_ALGO, RunConfig, UsageError
from agents.loading import SELECTOR_ALGO as LEARNED_SELECTOR_ALGO
from agents.loading import load_policy, read_config


def _small_validation(monkeypatch):
    # A small validation set keeps the test fast; the bookkeeping is the real one.
    monkeypatch.setattr(evaluation, "validation_score",
                        lambda make_policy, env_id: policy_score(make_policy, env_id, 2000, 1, 0, exact=1))


def test_training_seeds_are_disjoint_from_every_other_seed_block():
    cfg = RunConfig(algo="selector", env_id="TetherDeploy-v0", timesteps=0).to_dict()
    blocks = []
    for seed in range(10):
        selector._check_disjoint(seed, SELECTOR_BLOCK, SELECTOR_BLOCK, cfg)
        blocks += list(selector_data_seeds(seed, SELECTOR_BLOCK, SELECTOR_BLOCK))
    starts = sorted(r.start for r in blocks)
    assert np.diff(starts).min() == SELECTOR_BLOCK and starts[0] == SELECTOR_SEED
    with pytest.raises(ValueError, match="mission evaluation set"):
        selector._check_disjoint(0, 100, 0, {**cfg, "eval_mission_seed": SELECTOR_SEED + 50})
    for bad in (dict(seed=-1, n_missions=1, n_paper_starts=0), dict(seed=0, n_missions=SELECTOR_BLOCK + 1, n_paper_starts=0),
                dict(seed=0, n_missions=1, n_paper_starts=1.5)):
        with pytest.raises(ValueError):
            selector_data_seeds(**bad)
    assert SELECTOR_ALGO == LEARNED_SELECTOR_ALGO


def test_train_keeps_the_best_validated_network_resumes_from_its_data_and_reloads(tmp_path, monkeypatch):
    _small_validation(monkeypatch)
    out = tmp_path / "sel"
    kw = dict(seed=0, n_missions=4, n_paper_starts=1, hidden=[8], steps=40, check_every=20, evaluate=False,
              log=lambda m: None)
    s1 = selector.train_selector("TetherDeploy-v0", out, **kw)
    for f in ("selector.json", "config.yaml", "dataset.npz", "selector_log.csv", "train_summary.json"):
        assert (out / f).is_file()
    data = np.load(out / "dataset.npz")
    assert data["cost_min"].shape == (5, s1["gain_sets"]) and s1["gain_sets"] >= 2
    assert list(data["seed"]) == [*range(SELECTOR_SEED, SELECTOR_SEED + 4),
                                  SELECTOR_SEED + SELECTOR_BLOCK]
    cfg = read_config(out / "config.yaml")
    RunConfig.from_dict(cfg)  # an ordinary run config (the record is skipped)
    assert cfg["algo"] == "selector" and cfg["selector_fit"]["best_step"] == s1["best_step"]
    pol = load_policy(out)
    assert isinstance(pol, gain_selector.GainSelectorPolicy) and pol.name == "selector"
    again = evaluation.validation_score(lambda fam: gain_selector.GainSelectorPolicy(fam, pol.selector), "TetherDeploy-v0")
    assert again[0] == s1["validation_score"]
    # --resume reuses the data (no episode is flown again) and refits the same network.
    monkeypatch.setattr(selector, "episode_costs", lambda *a, **k: pytest.fail("the data was flown again"))
    s2 = selector.train_selector("TetherDeploy-v0", out, resume=True, **kw)
    assert s2["validation_score"] == s1["validation_score"] and s2["best_step"] == s1["best_step"]
    with pytest.raises(ValueError, match="other settings"):
        selector.train_selector("TetherDeploy-v0", out, resume=True, **{**kw, "n_missions": 7})


def test_train_py_evaluates_a_saved_selector_and_refuses_to_train_one(tmp_path, monkeypatch):
    _small_validation(monkeypatch)
    out = tmp_path / "sel"
    selector.train_selector("TetherDeploy-v0", out, seed=1, n_missions=4, n_paper_starts=1, hidden=[4], steps=10,
                            check_every=10, evaluate=False, log=lambda m: None)
    ev = tmp_path / "ev"
    assert train.main(["--evaluate", str(out), "--eval-sets", "paper", "--out", str(ev), "--no-progress",
                       "--no-plots"]) == 0
    comp = json.loads((ev / "comparison.json").read_text())
    assert "selector" in comp["policies"] and "rate_tracking" in comp["policies"]
    assert read_config(ev / "config.yaml")["selector_fit"]["seed"] == 1
    with pytest.raises(SystemExit):
        train.main(["--resume", str(out), "--out", str(tmp_path / "r"), "--no-progress"])
    with pytest.raises(UsageError, match="no hyperparameters"):
        RunConfig(algo="selector", hyperparams={"learning_rate": 1e-3})


def test_bad_settings_are_refused_before_any_episode(tmp_path, monkeypatch):
    monkeypatch.setattr(selector, "episode_costs", lambda *a, **k: pytest.fail("an episode was flown"))
    for kw, msg in ((dict(n_missions=0, n_paper_starts=0), ">= 1"), (dict(hidden=[0]), "hidden"),
                    (dict(steps=0), "epochs"), (dict(lr=-1.0), "lr"), (dict(seed=-2), "seed")):
        with pytest.raises(ValueError, match=msg):
            selector.train_selector("TetherDeploy-v0", tmp_path / "x", evaluate=False, **kw)


def test_summary_only_needs_finished_seeds(tmp_path, capsys):
    (tmp_path / "seed0").mkdir()
    with pytest.raises(FileNotFoundError, match="seed0.*comparison.json is missing"):
        selector.write_seed_summary(tmp_path, [0, 1])
    for argv, msg in ((["--seed", "0"], "at least two"), (["--seed", "0", "1"], "has not finished")):
        with pytest.raises(SystemExit):
            selector.main(["--env", "TetherDeploy-v0", "--out", str(tmp_path), "--summary-only", *argv])
        assert msg in capsys.readouterr().err


SHIPPED = Path(__file__).resolve().parents[2] / "agents" / "pretrained" / "selector_TetherDeploy-v0"


def test_the_shipped_selector_reproduces_its_validation_score_and_flies_any_mission(tmp_path):
    rec = read_config(SHIPPED / "config.yaml")["selector_fit"]
    pol = load_policy(SHIPPED)
    score, success = validation_score(lambda fam: gain_selector.GainSelectorPolicy(fam, pol.selector),
                                                 "TetherDeploy-v0")
    assert (score, success) == (rec["validation_score"], rec["validation_success"])
    out = tmp_path / "ev"
    assert train.main(["--evaluate", str(SHIPPED), "--eval-env-kwargs", "l0_km=3", "lm_km=60", "--eval-sets", "paper",
                       "--out", str(out), "--no-plots", "--no-progress"]) == 0
    comp = json.loads((out / "comparison.json").read_text())
    assert comp["env_kwargs"] == {"l0_km": 3, "lm_km": 60} and "selector" in comp["policies"]
