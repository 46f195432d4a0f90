"""Loading policies: the recommended ones by env id, any run dir, and the law's gains as package data."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import agents
import tether_env  # noqa: F401
from agents import rate_tracking
from agents.loading import PRETRAINED_DIR, RECOMMENDED, load_policy, load_pretrained, read_config, shipped_policy_names

ROOT = Path(__file__).resolve().parents[1]


def _paper_time(policy, env_id: str) -> tuple[bool, float]:
    env = gym.make(env_id)
    obs, info = env.reset(seed=0)
    while True:
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            return bool(info["is_success"]), float(info["t_min"])


def _shipped_paper(name: str) -> tuple[bool, float]:
    comp = json.loads((PRETRAINED_DIR / name / "comparison.json").read_text())
    ep = comp["sets"]["paper"]["policies"]
    learned = [k for k in ep if k not in ("mission_function", "length_rate", "rate_tracking")][0]
    e = ep[learned]["episodes"][0]
    return e["success"], e["t_end_min"]


@pytest.mark.parametrize("env_id", sorted(RECOMMENDED))
def test_load_pretrained_flies_the_shipped_paper_case(env_id):
    ok, t = _paper_time(load_pretrained(env_id), env_id)
    assert (ok, t) == _shipped_paper(RECOMMENDED[env_id])


def test_the_laws_are_exported_at_the_top():
    env = gym.make("TetherDeploy-v0")
    for cls in (agents.MissionFunctionPolicy, agents.LengthRatePolicy, agents.RateTrackingPolicy):
        action, _ = cls(env).predict(env.reset(seed=0)[0])
        assert np.shape(action) == (1,)


def test_load_pretrained_refuses_an_unknown_name():
    with pytest.raises(ValueError, match="no shipped policy 'Foo-v0'.*TetherDeploy-v0"):
        load_pretrained("Foo-v0")


def test_a_missing_gains_file_is_an_error_not_the_default_gains(monkeypatch, tmp_path):
    monkeypatch.setattr(rate_tracking, "GAINS_FILE", tmp_path / "nope.json")
    with pytest.raises(FileNotFoundError, match="tuned gains file .*nope.json is missing"):
        rate_tracking.RateTrackingPolicy(gym.make("TetherDeploy-v0"))
    (tmp_path / "nope.json").write_text(json.dumps({"deploy": {}}))
    with pytest.raises(ValueError, match="no tuned 'retrieve' gains"):
        rate_tracking.load_tuned_schedule("retrieve")


def test_a_residual_keeps_the_gains_it_was_trained_on(monkeypatch, tmp_path):
    """A retune of the shipped gains file leaves a shipped residual's actions as they were; a run dir
    without the record follows the file (the old behaviour, which the record replaces)."""
    name = RECOMMENDED["TetherRetrieve-v0"]
    env = gym.make("TetherRetrieve-v0")
    obs = np.array([env.reset(seed=s)[0] for s in range(8)])
    before = load_policy(PRETRAINED_DIR / name).predict(obs)[0]
    retuned = json.loads(rate_tracking.GAINS_FILE.read_text())
    retuned["retrieve"]["gains"]["c"] *= 3.0
    retuned["retrieve"]["regions"] = []
    f = tmp_path / "gains.json"
    f.write_text(json.dumps(retuned))
    monkeypatch.setattr(rate_tracking, "GAINS_FILE", f)
    assert np.array_equal(load_policy(PRETRAINED_DIR / name).predict(obs)[0], before)
    # the same run without its record flies the retuned law
    run = tmp_path / "run"
    shutil.copytree(PRETRAINED_DIR / name, run)
    cfg = (run / "config.yaml").read_text()
    assert "residual_base_gains" in read_config(run / "config.yaml")
    import yaml

    d = yaml.safe_load(cfg)
    del d["residual_base_gains"]
    (run / "config.yaml").write_text(yaml.safe_dump(d, sort_keys=False))
    assert not np.array_equal(load_policy(run).predict(obs)[0], before)


def test_every_shipped_residual_records_its_base_gains():
    for d in (PRETRAINED_DIR / n for n in shipped_policy_names()):
        cfg = read_config(d / "config.yaml")
        if cfg.get("residual_base") == "rate_tracking":
            rate_tracking.law_from_record(cfg["residual_base_gains"])  # a valid record


@pytest.mark.parametrize("env_id, kw, outside", [
    ("TetherDeploy-v0", {"l0_km": 100.0, "lm_km": 2.0}, "l0 100 km and lm 2 km (a retrieval: l0 > lm)"),
    ("TetherDeploy-v0", {"lm_km": 200.0}, "lm 200 km"),
    ("TetherRetrieve-v0", {"l0_range_km": (10.0, 150.0)}, "l0 10-150 km"),
])
def test_load_pretrained_warns_once_outside_the_training_missions(env_id, kw, outside):
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        load_pretrained(env_id, env_kwargs=kw)
    msgs = [str(w.message) for w in caught if "trained" in str(w.message)]
    assert len(msgs) == 1, msgs
    assert f"flies {outside}: its results there are outside what it was trained for" in msgs[0]
    assert "l0 " in msgs[0] and RECOMMENDED[env_id] in msgs[0]


def test_load_pretrained_inside_the_training_missions_does_not_warn():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_pretrained("TetherDeploy-v0", env_kwargs={"l0_km": 2.0, "lm_km": 50.0})
        load_pretrained("TetherRetrieve-v0", env_kwargs={"l0_km": 60.0, "lm_km": 2.0})
        load_pretrained("TetherRetrieve-v0")
