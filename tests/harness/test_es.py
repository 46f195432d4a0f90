"""CMA-ES fine-tuning of a saved policy's output layer (agents/harness/es.py)."""

from __future__ import annotations

import csv
import io
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")
pytest.importorskip("cmaes")

from agents.evaluation.seeds import ES_SEED, check_clear, es_train_seed, reserved_seeds
from agents.evaluation.sets import validation_score
from agents.harness import es
from agents.harness.config import RunConfig
from agents.harness.rundir import signals_held, sigterm_as_ctrl_c
from agents.loading import load_policy, read_config

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "agents" / "pretrained" / "ppo_TetherDeploy-v0"


def test_training_seeds_are_disjoint_from_every_other_seed_block():
    cfg = read_config(MODEL / "config.yaml")
    for seed in range(3):  # the default sizes, every allowed generation
        es.check_disjoint(seed, 100, 40, 8, cfg)
    firsts = [es_train_seed(s, g) for s in range(10) for g in range(100)]
    assert len(set(firsts)) == len(firsts) and min(firsts) >= ES_SEED
    assert np.diff(sorted(firsts)).min() >= 1000  # a generation's 500 + 500 seeds never reach the next one's
    # 500 missions from seed 0 reach the randomized evaluation set (12345..) at generation 8.
    with pytest.raises(ValueError, match="generation 8.*randomized evaluation set"):
        es.check_disjoint(0, 20, 500, 8, cfg)
    with pytest.raises(ValueError, match="mission evaluation set"):
        es.check_disjoint(0, 100, 400, 0, {**cfg, "eval_mission_seed": 4100})
    with pytest.raises(ValueError, match="seed"):
        es_train_seed(-1, 0)


def test_output_layer_round_trip_changes_the_action_and_refuses_bad_vectors():
    pol = load_policy(MODEL)
    layer = es.OutputLayer(pol.model)
    x = layer.get()
    assert x.shape == (65,) and x.dtype == np.float64
    zero = np.zeros((1, pol.model.observation_space.shape[0]), np.float32)
    a0 = pol.model.predict(zero, deterministic=True)[0]
    y = x.copy()
    y[-1] += 0.3  # the bias moves the mean action by exactly 0.3 (inside the clip)
    layer.set(y)
    a1 = pol.model.predict(zero, deterministic=True)[0]
    assert float(a1[0, 0] - a0[0, 0]) == pytest.approx(0.3, abs=1e-6)
    np.testing.assert_array_equal(layer.get(), y.astype(np.float32).astype(np.float64))
    with pytest.raises(ValueError, match="65 parameters"):
        layer.set(x[:-1])
    bad = x.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        layer.set(bad)


def _rows(out):
    return list(csv.DictReader(io.StringIO((out / "es_log.csv").read_text())))


def test_finetune_keeps_the_best_validated_weights_resumes_and_reloads(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(MODEL, src)
    out = tmp_path / "es"
    kw = dict(seed=0, popsize=4, sigma0=0.01, n_missions=0, n_paper_starts=1, evaluate=False, validation_missions=1,
              log=lambda m: None)
    s1 = es.finetune(src, out, generations=1, **kw)
    rows = _rows(out)
    assert [int(r["generation"]) for r in rows] == [-1, 0]
    assert s1["validation_score"] == min(float(r["validation_score"]) for r in rows) <= float(rows[0]["validation_score"])
    # The same call with more generations continues the study; the first generation is not run again.
    s2 = es.finetune(src, out, generations=2, **kw)
    rows2 = _rows(out)
    assert [int(r["generation"]) for r in rows2] == [-1, 0, 1] and rows2[:2] == rows
    assert s2["validation_score"] == min(float(r["validation_score"]) for r in rows2)
    # A resume with other settings is refused, and changes nothing.
    for key, other in (("validation_missions", 2), ("n_paper_starts", 2), ("popsize", 5), ("n_missions", 3), ("sigma0", 0.02)):
        with pytest.raises(ValueError, match=f"ran with other settings.*'{key}'"):
            es.finetune(src, out, generations=3, **{**kw, key: other})
    assert _rows(out) == rows2
    # The run dir is an ordinary run: its config reads back and its model reloads with the kept weights.
    cfg = read_config(out / "config.yaml")
    rec = cfg[es.RECORD_KEY]
    assert rec["best_generation"] == s2["best_generation"] and rec["validation_missions"] == 1
    RunConfig.from_dict(cfg)
    pol = load_policy(out)
    assert pol.name == "ppo_es" and load_policy(src).name == "ppo"  # tables tell them apart
    import optuna

    study = optuna.load_study(study_name="es_seed0", storage=f"sqlite:///{out / 'study.db'}")
    x_start = es.OutputLayer(load_policy(src).model).get()
    kept = x_start if s2["best_generation"] == -1 else es.generation_means(study, x_start)[s2["best_generation"]][0]
    np.testing.assert_allclose(es.OutputLayer(pol.model).get(), kept, rtol=0, atol=1e-7)
    again = validation_score(lambda fam: es._Candidate(out)(fam), cfg["env_id"], 1)
    assert again[0] == pytest.approx(s2["validation_score"])


def test_the_kept_mean_is_cma_es_s_own_weighted_recombination(tmp_path):
    """The mean read back from the stored optimizer is the log-weighted mean of a generation's
    best half (CMA-ES's update with c_m = 1, Hansen 2016 eq. 49-53), in the layer's own units."""
    import optuna

    out = tmp_path / "es"
    es.finetune(MODEL, out, generations=1, popsize=4, sigma0=0.01, n_missions=0, n_paper_starts=1, evaluate=False,
                validation_missions=1, log=lambda m: None)
    study = optuna.load_study(study_name="es_seed0", storage=f"sqlite:///{out / 'study.db'}")
    names = sorted(study.trials[0].params)
    x_start = np.array([study.trials[0].params[n] for n in names])
    mean, sigma = es.generation_means(study, x_start)[0]
    best = sorted((t for t in study.trials if t.user_attrs.get("generation") == 0), key=lambda t: t.value)[:2]
    w = np.log(2.5) - np.log([1.0, 2.0])
    want = (w / w.sum()) @ np.array([[t.params[n] for n in names] for t in best])
    np.testing.assert_allclose(mean, want, rtol=0, atol=1e-12)
    assert 0 < sigma < 0.05 and not np.allclose(mean, x_start)


def test_ctrl_c_ends_the_run_cleanly_and_the_same_call_resumes(tmp_path, monkeypatch):
    calls = {"n": 0}
    real = es._Candidate.score_batch

    def score(self, *a):
        calls["n"] += 1
        if calls["n"] == 2:  # the start, then generation 0's candidates
            os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C inside the candidates' episodes
        return real(self, *a)

    monkeypatch.setattr(es._Candidate, "score_batch", score)
    out = tmp_path / "es"
    kw = dict(popsize=4, n_missions=0, n_paper_starts=1, evaluate=False, validation_missions=1, log=lambda m: None)
    with pytest.raises(KeyboardInterrupt):
        es.finetune(MODEL, out, generations=1, **kw)
    assert not (out / "policy.npz").exists()  # nothing half-made to load as a policy
    monkeypatch.setattr(es._Candidate, "score_batch", real)
    s = es.finetune(MODEL, out, generations=1, **kw)
    assert [int(r["generation"]) for r in _rows(out)] == [-1, 0] and s["generations"] == 1
    load_policy(out)


def test_bad_arguments_are_refused_with_the_value(tmp_path):
    with pytest.raises(ValueError, match="popsize"):
        es.finetune(MODEL, tmp_path / "x", popsize=3)
    with pytest.raises(ValueError, match="sigma0"):
        es.finetune(MODEL, tmp_path / "x", sigma0=float("nan"))
    with pytest.raises(ValueError, match=">= 1"):
        es.finetune(MODEL, tmp_path / "x", n_missions=0, n_paper_starts=0)
    for bad in (0, 501, 64.0, True):
        with pytest.raises(ValueError, match=r"validation missions must be an integer in 1\.\.500.*got"):
            es.finetune(MODEL, tmp_path / "x", validation_missions=bad)
    with pytest.raises(ValueError, match="storage"):
        es.finetune(MODEL, tmp_path / "x", storage="notaurl")


def test_the_whole_validation_block_is_reserved():
    # A validation set of up to 500 missions uses reset seeds 2000..2499: no other block may touch them.
    reserved = reserved_seeds({})
    assert reserved["validation missions"] == range(2000, 2500)
    with pytest.raises(ValueError, match="validation missions"):
        check_clear([range(2400, 2410)], {}, "test")


def test_cli_reports_a_missing_model_or_a_bad_flag_as_a_usage_error(tmp_path, capsys):
    for argv, msg in ((["--model", str(tmp_path / "nope"), "--out", str(tmp_path / "o")], "not found"),
                      (["--model", str(MODEL), "--out", str(tmp_path / "o"), "--popsize", "2"], "popsize"),
                      (["--model", str(MODEL), "--out", str(tmp_path / "o"), "--seed", "1", "1"], "distinct")):
        with pytest.raises(SystemExit) as e:
            es.main(argv)
        assert e.value.code == 2 and msg in capsys.readouterr().err



SHIPPED_RETRIEVE = ROOT / "agents" / "pretrained" / "ppo_es_TetherRetrieve-v0"


def test_the_shipped_retrieval_es_model_reproduces_its_validation_score():
    from agents.action_map import ResidualMixer
    from agents.learned import LearnedPolicy

    cfg = read_config(SHIPPED_RETRIEVE / "config.yaml")
    rec = cfg[es.RECORD_KEY]
    RunConfig.from_dict(cfg)
    pol = load_policy(SHIPPED_RETRIEVE)
    assert pol.name == "ppo_es" and rec["validation_missions"] == 400
    # ES v6 seed 5 (from v5 seed 2, itself from the PPO seed 2), 40 paper starts a generation.
    assert (rec["seed"], rec["n_missions"], rec["n_paper_starts"]) == (5, 340, 40) and rec["previous"]["seed"] == 2
    score = validation_score(lambda fam: LearnedPolicy(pol.model, pol.obs_norm, obs_dim=pol.obs_dim,
                                                                  residual=ResidualMixer.from_config(fam, cfg)),
                                        "TetherRetrieve-v0", rec.get("validation_missions", 64))
    assert score == (rec["validation_score"], rec["validation_success"])


def test_residual_finish_is_set_recorded_and_kept_on_resume(tmp_path):
    """--residual-finish with 0 generations validates and writes the start with the gate; the run dir
    flies it, the record keeps the source's ES record, and a resume with another gate is refused."""
    src = tmp_path / "src"
    shutil.copytree(ROOT / "agents" / "pretrained" / "ppo_es_TetherDeploy-v0", src)
    out = tmp_path / "gated"
    kw = dict(seed=0, popsize=4, sigma0=0.01, n_missions=0, n_paper_starts=1, evaluate=False, validation_missions=1,
              log=lambda m: None)
    s = es.finetune(src, out, generations=0, residual_finish=1.25, **kw)
    cfg = read_config(out / "config.yaml")
    assert cfg["residual_finish"] == 1.25 and RunConfig.from_dict(cfg).action_map.residual_finish == 1.25
    rec = cfg[es.RECORD_KEY]
    assert rec["residual_finish"] == 1.25 and rec["generations"] == 0 and rec["best_generation"] == -1
    assert rec["previous"] == read_config(src / "config.yaml")[es.RECORD_KEY]
    pol = load_policy(out)
    assert pol.residual.finish == 1.25 and load_policy(src).residual.finish is None
    np.testing.assert_array_equal(es.OutputLayer(pol.model).get(), es.OutputLayer(load_policy(src).model).get())
    again = validation_score(lambda fam: es._Candidate(out)(fam), cfg["env_id"], 1)
    assert again[0] == pytest.approx(s["validation_score"])
    with pytest.raises(ValueError, match="ran with other settings.*'residual_finish': \\(1.25, 1.5\\)"):
        es.finetune(src, out, generations=1, residual_finish=1.5, **kw)
    with pytest.raises(ValueError, match="residual_finish must be a finite length ratio"):
        es.finetune(src, tmp_path / "bad", generations=0, residual_finish=0.9, **kw)


def test_sigterm_raises_keyboard_interrupt_only_inside_the_block():
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
        with sigterm_as_ctrl_c():
            os.kill(os.getpid(), signal.SIGTERM)
    assert signal.getsignal(signal.SIGTERM) is before


def test_kill_ends_the_es_run_cleanly_and_the_same_command_resumes(tmp_path):
    """SIGTERM to the CLI (as ``kill`` does to a background run, which ignores SIGINT) ends the running
    trial cleanly (exit 130, no model yet); the same command then finishes the run."""
    out = tmp_path / "es"
    argv = [sys.executable, "-m", "agents.harness.es", "--model", str(MODEL), "--out", str(out), "--generations", "1",
            "--popsize", "4", "--missions", "0", "--paper-starts", "1", "--validation-missions", "1", "--no-evaluate"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("[es] seed 0 gen 0 trial 2"):
                break
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "".join(lines) + rest
    assert proc.returncode == 130, text
    assert "interrupted" in text and not (out / "policy.npz").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temp files left
    r = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert [int(x["generation"]) for x in _rows(out)] == [-1, 0]
    load_policy(out)


def test_signals_held_delivers_a_signal_after_the_block_not_inside_it():
    seen = []
    with pytest.raises(KeyboardInterrupt):
        with sigterm_as_ctrl_c():
            with signals_held():
                os.kill(os.getpid(), signal.SIGTERM)
                seen.append("inside")  # the signal waits
            seen.append("after")  # not reached: delivered as the block ends
    assert seen == ["inside"]


@pytest.mark.parametrize("model", [MODEL, ROOT / "agents" / "pretrained" / "ppo_es_TetherRetrieve-v0"],
                         ids=["deploy", "retrieve"])
def test_candidates_flown_in_one_batch_score_as_they_do_alone(model):
    # A generation flies in one batch (each candidate its own output layer on its own rows); each
    # candidate's score and success rate are those of its own run, bit for bit.
    cand = es._Candidate(model)
    x0 = cand.layer.get()
    rng = np.random.default_rng(3)
    xs = [x0] + [x0 + 0.005 * rng.standard_normal(x0.size) for _ in range(3)]
    alone = [cand.score(x, es_train_seed(1, 0), 4, 1) for x in xs]
    assert cand.score_batch(xs, es_train_seed(1, 0), 4, 1) == alone
    assert len(set(alone)) > 1  # the candidates differ, so a mixed-up row would show
    assert cand.validate_batch(xs[:2], 1) == [cand.validate(x, 1) for x in xs[:2]]


def test_the_batched_search_is_deterministic_and_asks_a_generation_at_once(tmp_path):
    kw = dict(popsize=4, n_missions=1, n_paper_starts=1, evaluate=False, validation_missions=1, log=lambda m: None,
              verbose=False)
    for run in ("a", "b"):
        es.finetune(MODEL, tmp_path / run, generations=2, **kw)
    assert (tmp_path / "a" / "es_log.csv").read_text() == (tmp_path / "b" / "es_log.csv").read_text()
    import optuna

    study = optuna.load_study(study_name="es_seed0", storage=f"sqlite:///{tmp_path / 'a' / 'study.db'}")
    gens = [t.system_attrs.get("cma:generation") for t in study.trials if t.state.name == "COMPLETE"]
    assert gens == [None] + [0] * 4 + [1] * 4  # the start, then popsize candidates a generation, no surplus


def test_a_run_killed_in_its_final_save_leaves_no_model_to_load(tmp_path, monkeypatch):
    kw = dict(popsize=4, n_missions=1, n_paper_starts=0, evaluate=False, validation_missions=1, log=lambda m: None,
              verbose=False)
    out = tmp_path / "es"
    es.finetune(MODEL, out, generations=0, **kw)
    real = es.atomic_write

    def killed(path, write):  # the process dies while policy.npz is written
        if Path(path).name == "policy.npz":
            raise KeyboardInterrupt
        return real(path, write)

    monkeypatch.setattr(es, "atomic_write", killed)
    with pytest.raises(KeyboardInterrupt):
        es.finetune(MODEL, out, generations=1, **kw)  # extends the finished run, then dies in its save
    assert not (out / "policy.npz").exists()  # no model left beside the new config and statistics
    with pytest.raises((FileNotFoundError, ValueError)):
        load_policy(out)
    monkeypatch.setattr(es, "atomic_write", real)
    es.finetune(MODEL, out, generations=1, **kw)  # the same call writes the run again
    assert read_config(out / "config.yaml")["es_finetuned"]["generations"] == 1
    load_policy(out)
