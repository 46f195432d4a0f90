"""Model selection on the validation set (val_freq): the saved model is the best-validated one."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

from agents.evaluation import sets as evaluation
from agents.evaluation.seeds import EVAL_SEEDS, TUNING_SEED, VALIDATION_MISSIONS, VALIDATION_SEED
from agents.evaluation.sets import make_params, validation_score
from agents.harness import cli as train
from agents.harness.config import RunConfig, UsageError
from agents.loading import load_policy
from agents.rate_tracking import RateTrackingPolicy


def _paper_obs() -> np.ndarray:
    import gymnasium as gym

    import tether_env  # noqa: F401

    return gym.make("TetherDeploy-v0").reset(seed=0)[0][None]


def test_val_freq_is_a_config_key_and_a_flag():
    cfg = RunConfig(val_freq=4096)
    assert RunConfig.from_dict(cfg.to_dict()).val_freq == 4096
    assert "val_freq" not in RunConfig().to_dict()  # off by default, and old configs stay as they were
    with pytest.raises(UsageError, match="val_freq"):
        RunConfig(val_freq=-1)


def test_validation_set_is_disjoint_from_the_comparison_and_scores_the_law():
    assert VALIDATION_SEED not in EVAL_SEEDS.values()

    assert TUNING_SEED + 1000 <= VALIDATION_SEED  # the tuner's seeds run 1000..1503
    assert VALIDATION_MISSIONS <= 500  # mission seeds 2000.. stay below the paper starts' 2500..
    val, succ = validation_score(lambda fam: RateTrackingPolicy(fam), "TetherRetrieve-v0")
    assert 0.0 < val < 400.0 and 0.0 <= succ <= 1.0
    # Deterministic: the same policy scores the same.
    assert validation_score(lambda fam: RateTrackingPolicy(fam), "TetherRetrieve-v0") == (val, succ)


def test_the_best_validated_weights_are_saved(tmp_path, monkeypatch):
    """A stub score ranks the second validation best; the saved model carries that step's weights."""
    seen = []

    def fake_score(make_policy, env_id):
        pol = make_policy(make_params("deploy", l0_range_km=(0.5, 5.0), lm_range_km=(20.0, 150.0)))
        obs = _paper_obs()
        seen.append(pol.predict(obs)[0].copy())
        return [10.0, 5.0, 7.0, 9.0][min(len(seen) - 1, 3)], 1.0

    monkeypatch.setattr(evaluation, "validation_score", fake_score)
    out = tmp_path / "run"
    rc = train.main(["--algo", "ppo", "--env", "TetherDeploy-v0", "--timesteps", "1536", "--n-envs", "2",
                     "--hyperparams", "n_steps=256", "batch_size=256", "--val-freq", "512", "--eval-sets", "paper",
                     "--eval-episodes", "1", "--out", str(out), "--no-progress", "--no-plots"])
    assert rc == 0
    summary = json.loads((out / "train_summary.json").read_text())["validation"]
    steps = [h[0] for h in summary["history"]]
    assert steps[0] == 0 and len(steps) == len(seen) >= 3
    assert summary["best_step"] == steps[1] and summary["best_score_min"] == 5.0
    assert not np.array_equal(seen[1], seen[-1])  # training moved the policy after the best step
    # The saved model (weights and observation statistics) acts as it did at the best step.
    pol = load_policy(out)
    obs = _paper_obs()
    np.testing.assert_array_equal(pol.predict(obs)[0], seen[1])


def test_a_signal_stops_training_at_the_next_step_and_a_second_one_raises():
    from agents.harness.callbacks import StopOnSignal

    cb = StopOnSignal()
    assert cb._on_step() is True
    cb.handle(2, None)
    assert cb.signum == 2 and cb._on_step() is False
    with pytest.raises(KeyboardInterrupt):
        cb.handle(15, None)
