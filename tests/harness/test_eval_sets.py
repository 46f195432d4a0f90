"""Evaluation sets (paper, randomized, missions), their seeds, the vector-env run, the per-set comparison,
and training on the mission distribution."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import tether_env  # noqa: F401
from agents.evaluation.missions import MISSION_RANGES
from agents.evaluation.rollout import run_scenarios
from agents.evaluation.seeds import EVAL_SEEDS, SEED_POLICY
from agents.evaluation.sets import eval_sets, mission_set, parse_eval_sets
from agents.harness import cli
from agents.harness.config import RunConfig, UsageError
from agents.harness.report import build_comparison, comparison_markdown, paired_difference, time_verdict, verdict_lines
from agents.length_rate import LengthRatePolicy
from agents.mission_function import MissionFunctionPolicy

ROOT = Path(__file__).resolve().parents[2]
CLASSICAL = {"mission_function", "length_rate"} | (
    {"rate_tracking"} if importlib.util.find_spec("agents.rate_tracking") is not None else set())


def _single_env_episodes(policy, env_id, kw, scenarios):
    """The reference: one gym.make env per scenario, stepped alone."""
    out = []
    for sc in scenarios:
        env = gym.make(env_id, **kw)
        obs, info = env.reset(seed=sc["seed"], options=sc.get("options"))
        ret, peak = 0.0, 0.0
        while True:
            a, _ = policy.predict(obs[None])
            obs, r, term, trunc, info = env.step(a[0])
            ret, peak = ret + r, max(peak, info["tension_N"])
            if term or trunc:
                break
        env.close()
        out.append(dict(success=bool(info["is_success"]), t_end_min=info["t_min"], reason=info["termination_reason"],
                        l0_km=info["l0_km"], lm_km=info["lm_km"], l_km=info["l_km"], ret=ret, peak=peak))
    return out


@pytest.mark.parametrize("env_id", ["TetherDeploy-v0", "TetherRetrieve-v0"])
def test_sets_and_their_seeds(env_id):
    kw = {"l0_range_km": (0.7, 2.0), "max_time_min": 5} if env_id == "TetherDeploy-v0" else {"max_time_min": 5}
    sets = eval_sets(env_id, kw, n_episodes=4, n_missions=41)
    assert list(sets) == ["paper", "randomized", "missions"]
    paper, rnd, mis = sets["paper"], sets["randomized"], sets["missions"]
    # The paper and randomized sets fly the nominal mission (no ranges); the mission set the ranges.
    assert "l0_range_km" not in paper.env_kwargs and "l0_range_km" not in rnd.env_kwargs
    assert paper.scenarios == rnd.scenarios[:1] and not any(paper.randomize.values())
    sc = "deploy" if env_id == "TetherDeploy-v0" else "retrieve"
    want = {**MISSION_RANGES[sc], **({"l0_range_km": (0.7, 2.0)} if "l0_range_km" in kw else {})}
    assert {k: mis.env_kwargs[k] for k in want} == want and mis.env_kwargs["max_time_min"] == 5
    assert [s["seed"] for s in rnd.scenarios] == list(range(12345, 12349))
    assert [s["seed"] for s in mis.scenarios] == list(range(54321, 54321 + 41))
    # Disjoint from training (the run's --seed s, envs s + i: small ints) and classical tuning (1000..).
    eval_seeds = {s["seed"] for s in rnd.scenarios + mis.scenarios}
    assert min(eval_seeds) >= EVAL_SEEDS["randomized"] and not eval_seeds & set(range(0, 2000))
    assert "12345" in SEED_POLICY and "54321" in SEED_POLICY and "1000" in SEED_POLICY
    # The env draws 41 distinct missions inside the ranges, log-uniformly (both halves of ln l0 are hit).
    venv = gym.make_vec(env_id, num_envs=len(mis.scenarios), **mis.env_kwargs)
    venv.reset(seed=[s["seed"] for s in mis.scenarios], options=mis.scenarios[0]["options"])
    missions = [(m.l0_km, m.lm_km) for m in venv.unwrapped.mission_params]
    venv.close()
    assert len(set(missions)) == 41
    (a0, b0), (a1, b1) = want["l0_range_km"], want["lm_range_km"]
    l0 = np.array([m[0] for m in missions])
    assert all(a0 <= x <= b0 and a1 <= y <= b1 for x, y in missions)
    mid = np.sqrt(a0 * b0)
    assert 5 < (l0 < mid).sum() < 36


def test_parse_eval_sets_and_config():
    assert parse_eval_sets("missions,paper") == ("paper", "missions")
    assert parse_eval_sets(["randomized"]) == ("randomized",)
    for bad in ("", "paper,box", [], "all"):
        with pytest.raises(ValueError, match="eval set"):
            parse_eval_sets(bad)
    cfg = RunConfig(eval_sets="paper,missions", eval_missions=7)
    assert cfg.eval_sets == ("paper", "missions")
    again = RunConfig.from_yaml(cfg.to_yaml())
    assert again.eval_sets == ("paper", "missions") and again.eval_missions == 7 and again.eval_mission_seed == 54321
    with pytest.raises(UsageError, match="eval_sets"):
        RunConfig(eval_sets="papers")
    with pytest.raises(UsageError, match="eval_missions"):
        RunConfig(eval_missions=0)
    with pytest.raises(ValueError, match="at least one mission"):
        mission_set("TetherDeploy-v0", 0)


@pytest.mark.parametrize("backend", ["envs", "vector"])
@pytest.mark.parametrize("env_id", ["TetherDeploy-v0", "TetherRetrieve-v0"])
def test_lockstep_run_matches_single_envs(env_id, backend):
    """The lockstep run (single envs or one vector env) gives each episode a lone gym.make env gives
    (missions included)."""
    sets = eval_sets(env_id, {"max_time_min": 8}, names="randomized,missions", n_episodes=3, n_missions=3)
    for es in sets.values():
        fam = gym.make(env_id, **es.env_kwargs)
        for pol in (MissionFunctionPolicy(fam), LengthRatePolicy(fam)):
            got = run_scenarios(pol, env_id, es.env_kwargs, es.scenarios, backend=backend).episodes
            ref = _single_env_episodes(pol, env_id, es.env_kwargs, es.scenarios)
            for g, r in zip(got, ref):
                assert (g["success"], g["t_end_min"], g["termination_reason"], g["l0_km"], g["lm_km"]) == (
                    r["success"], r["t_end_min"], r["reason"], r["l0_km"], r["lm_km"])
                assert g["peak_tension_N"] == r["peak"]
                assert g["final_length_error_km"] == pytest.approx(abs(r["l_km"] - r["lm_km"]), rel=1e-12)
                assert g["return"] == pytest.approx(r["ret"], rel=1e-12, abs=1e-12)
        if es.name == "missions":
            assert len({(e["l0_km"], e["lm_km"]) for e in got}) == 3


def test_run_scenarios_resets_each_options_group():
    """Episodes with different options (widths, a mission) in one vector env each get their own."""
    env_id = "TetherRetrieve-v0"
    zero = {k: 0.0 for k in ("l_km", "ldot_km_per_min", "theta_deg", "thetadot_deg_per_min", "phi_deg", "phidot_deg_per_min")}
    sc = [{"seed": 3, "options": {"randomize": zero}},
          {"seed": 4, "options": {"randomize": {**zero, "theta_deg": 5.0}}},
          {"seed": 5, "options": {"randomize": zero, "mission": {"l0_km": 50.0, "lm_km": 2.0}}}]
    kw = {"max_time_min": 3}
    pol = MissionFunctionPolicy(gym.make(env_id, **kw))
    got = run_scenarios(pol, env_id, kw, sc, backend="vector").episodes
    alone = run_scenarios(pol, env_id, kw, sc).episodes
    assert [{k: v for k, v in e.items() if k != "return"} for e in got] == [
        {k: v for k, v in e.items() if k != "return"} for e in alone]
    ref = _single_env_episodes(pol, env_id, kw, sc)
    assert [(e["l0_km"], e["lm_km"]) for e in got] == [(100.0, 1.0), (100.0, 1.0), (50.0, 2.0)]
    assert [e["return"] for e in got] == pytest.approx([r["ret"] for r in ref], rel=1e-12)
    assert got[0]["paper_case"] and not got[1]["paper_case"]


def test_comparison_layout():
    ep = {"success": True, "mission_time_min": 10.0, "t_end_min": 10.0, "termination_reason": "success",
          "final_mission_function": 0.1, "final_abs_theta_deg": 1.0, "final_abs_phi_deg": 2.0,
          "final_length_error_km": 0.3, "peak_tension_N": 5.0, "return": 1.0, "paper_case": True}
    fail = {**ep, "success": False, "mission_time_min": 30.0, "t_end_min": 4.0, "termination_reason": "collapse",
            "paper_case": False}
    info = {"description": "d", "env_kwargs": {}, "n_episodes": 2, "seeds": [12345, 12346], "randomize": {"l_km": 1.0}}
    comp = build_comparison("TetherDeploy-v0", {}, {"randomized": info, "missions": {**info, "seeds": [54321, 54322]}},
                            {"randomized": {"a": [ep, fail]}, "missions": {"a": [fail, fail]}}, seed_policy="s")
    r = comp["sets"]["randomized"]["policies"]["a"]
    assert comp["policies"]["a"] is r and comp["policies_set"] == "randomized" and comp["seed"] == 12345
    assert r["success_rate"] == 0.5 and r["n_successes"] == 1
    assert r["mean_mission_time_successes_min"] == 10.0
    assert r["success_weighted_mission_time_min"] == r["mean_mission_time_min"] == 20.0
    m = comp["sets"]["missions"]["policies"]["a"]
    assert m["success_rate"] == 0.0 and m["mean_mission_time_successes_min"] is None
    md = comparison_markdown(comp)
    assert "## randomized" in md and "## missions" in md and "1/2" in md and "0/2" in md
    json.dumps(comp, allow_nan=False)
    only = build_comparison("TetherDeploy-v0", {}, {"missions": info}, {"missions": {"a": [ep]}})
    assert only["policies_set"] == "missions"


def test_paired_difference_is_the_paired_t_interval():
    # By hand: d = a - b = [1, 2, 3, 4]; mean 2.5, s = sqrt(5/3), t(0.975, 3) = 3.182446305 (tables).
    pd = paired_difference([11.0, 12.0, 13.0, 14.0], [10.0, 10.0, 10.0, 10.0])
    half = 3.182446305 * math.sqrt(5.0 / 3.0) / 2.0
    assert pd["n"] == 4 and pd["mean"] == pytest.approx(2.5) and pd["sd"] == pytest.approx(math.sqrt(5.0 / 3.0))
    assert (pd["ci_low"], pd["ci_high"]) == pytest.approx((2.5 - half, 2.5 + half), rel=1e-9)
    # 90 %: t(0.95, 3) = 2.353363435.
    pd90 = paired_difference([11.0, 12.0, 13.0, 14.0], [10.0] * 4, confidence=0.9)
    assert pd90["ci_high"] == pytest.approx(2.5 + 2.353363435 * math.sqrt(5.0 / 3.0) / 2.0, rel=1e-9)
    same = paired_difference([3.0, 3.0], [1.0, 1.0])
    assert (same["ci_low"], same["ci_high"]) == (2.0, 2.0)
    for a, b, conf, msg in (([1.0], [2.0], 0.95, "at least 2 pairs"), ([1.0, 2.0], [1.0], 0.95, "equal length"),
                            ([1.0, math.nan], [1.0, 2.0], 0.95, "finite"), ([1.0, 2.0], [1.0, 3.0], 1.0, "confidence")):
        with pytest.raises(ValueError, match=msg):
            paired_difference(a, b, conf)


def _ep(seed: int, t: float) -> dict:
    """A successful synthetic episode of mission time ``t`` [min] on reset seed ``seed``."""
    return {"seed": seed, "success": True, "mission_time_min": t, "t_end_min": t, "termination_reason": "success",
            "final_mission_function": 0.1, "final_abs_theta_deg": 1.0, "final_abs_phi_deg": 2.0,
            "final_length_error_km": 0.3, "peak_tension_N": 5.0, "return": 1.0, "paper_case": False}


@pytest.mark.parametrize("shift, want", [(-3.0, "faster"), (3.0, "slower"), (0.2, "no difference shown")])
def test_verdict_words_on_paired_data(shift, want):
    """The learned policy's times are the law's plus ``shift`` plus noise of spread 1 min (40 missions)."""
    rng = np.random.default_rng(7)
    law = rng.uniform(80.0, 160.0, 40)
    learned = law + shift + rng.normal(0.0, 1.0, 40)
    assert time_verdict(paired_difference(learned, law)) == want
    # The same data through the comparison: paired episode by episode with the tuned law.
    eps = {p: [_ep(54321 + i, float(t)) for i, t in enumerate(ts)]
           for p, ts in (("ppo", learned), ("rate_tracking", law), ("length_rate", law + 50.0))}
    info = {"n_episodes": 40, "seeds": [54321, 54360], "randomize": {}}
    comp = build_comparison("TetherDeploy-v0", {}, {"missions": info}, {"missions": eps}, learned="ppo")
    p = comp["sets"]["missions"]["paired"]
    assert (p["learned"], p["law"], p["n"], p["verdict"]) == ("ppo", "rate_tracking", 40, want)
    assert p["mean"] == pytest.approx(float(np.mean(learned - law)))
    line, = verdict_lines(comp, "runs/x/comparison.md")
    assert line.startswith("verdict (missions, 40 paired): ppo ") and line.endswith("(see runs/x/comparison.md)")
    assert {"faster": "is faster than the tuned law by", "slower": "is slower than the tuned law by",
            "no difference shown": "against the tuned law: no difference shown"}[want] in line
    assert "## Verdict" in comparison_markdown(comp) and line.split(" (see ")[0] in comparison_markdown(comp)


def test_verdict_falls_back_to_the_best_law_and_needs_the_same_episodes():
    eps = {"sac": [_ep(1, 10.0), _ep(2, 12.0), _ep(3, 11.0)], "mission_function": [_ep(1, 30.0), _ep(2, 31.0), _ep(3, 29.0)],
           "length_rate": [_ep(1, 20.0), _ep(2, 21.0), _ep(3, 22.0)]}
    info = {"n_episodes": 3, "seeds": [1, 3], "randomize": {}}
    comp = build_comparison("TetherRetrieve-v0", {}, {"randomized": info, "paper": {**info, "n_episodes": 1}},
                            {"randomized": eps, "paper": {k: v[:1] for k, v in eps.items()}}, learned="sac")
    p = comp["sets"]["randomized"]["paired"]
    assert p["law"] == "length_rate" and p["mean"] == pytest.approx(-10.0) and p["verdict"] == "faster"
    assert "paired" not in comp["sets"]["paper"]  # one episode: nothing to pair
    assert "length_rate (the best classical law here)" in verdict_lines(comp)[0]
    assert "paired" not in build_comparison("TetherRetrieve-v0", {}, {"randomized": info}, {"randomized": eps})["sets"]["randomized"]
    eps["length_rate"][2] = _ep(4, 22.0)
    with pytest.raises(ValueError, match="different episodes"):
        build_comparison("TetherRetrieve-v0", {}, {"randomized": info}, {"randomized": eps}, learned="sac")


def test_evaluate_shipped_retrieval_on_all_sets(tmp_path, capsys):
    """train.py --evaluate with the three sets: the learned residual policy flies a batch of missions."""
    out = tmp_path / "ev"
    assert cli.main(["--evaluate", str(ROOT / "agents" / "pretrained" / "ppo_TetherRetrieve-v0"), "--eval-env-kwargs", "max_time_min=6",
                     "--eval-episodes", "2", "--eval-missions", "3", "--out", str(out), "--no-plots"]) == 0
    comp = json.loads((out / "comparison.json").read_text())
    assert list(comp["sets"]) == ["paper", "randomized", "missions"]
    for name, s in comp["sets"].items():
        assert set(s["policies"]) == CLASSICAL | {"ppo"}
        for pol in s["policies"].values():
            for k in ("success_rate", "mean_mission_time_successes_min", "success_weighted_mission_time_min",
                      "mean_final_abs_theta_deg", "mean_final_abs_phi_deg", "mean_final_length_error_km",
                      "mean_peak_tension_N", "mean_return"):
                assert k in pol
            assert len(pol["episodes"]) == s["n_episodes"]
    mis = comp["sets"]["missions"]
    assert mis["seeds"] == [54321, 54323] and mis["env_kwargs"]["l0_range_km"] == [20.0, 150.0]
    eps = mis["policies"]["ppo"]["episodes"]
    assert len({(e["l0_km"], e["lm_km"]) for e in eps}) == 3
    assert all(20 <= e["l0_km"] <= 150 and 0.5 <= e["lm_km"] <= 5 for e in eps)
    assert comp["policies"]["ppo"]["success_rate"] == comp["sets"]["randomized"]["policies"]["ppo"]["success_rate"]
    assert "## missions: 3 episodes" in (out / "comparison.md").read_text()
    # The output ends with the verdicts: ppo against the tuned law on each set of 2 or more episodes.
    tail = capsys.readouterr().out.strip().splitlines()[-2:]
    for line, name in zip(tail, ("randomized", "missions")):
        s = comp["sets"][name]
        assert line.startswith(f"verdict ({name}, {s['n_episodes']} paired): ppo ")
        assert line.endswith(f"(see {out / 'comparison.md'})")
        want = paired_difference([e["mission_time_min"] for e in s["policies"]["ppo"]["episodes"]],
                                 [e["mission_time_min"] for e in s["policies"]["rate_tracking"]["episodes"]])
        assert s["paired"]["law"] == "rate_tracking" and s["paired"]["ci_low"] == want["ci_low"]
        assert s["paired"]["verdict"] in line
    assert "paired" not in comp["sets"]["paper"]


def test_train_on_the_mission_distribution_and_resume(tmp_path):
    """--env-kwargs with list/tuple mission ranges trains, is recorded in config.yaml, and --resume keeps it."""
    import yaml

    out = tmp_path / "m"
    args = ["--algo", "ppo", "--env", "TetherDeploy-v0", "--env-kwargs", "l0_range_km=[0.5,5]", "lm_range_km=(20,150)",
            "max_time_min=3", "--hyperparams", "n_steps=32", "batch_size=32", "--n-envs", "2", "--eval-episodes", "1",
            "--eval-sets", "paper", "--val-freq", "0", "--no-progress", "--no-plots"]
    assert cli.main([*args, "--timesteps", "64", "--out", str(out)]) == 0
    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert saved["env_kwargs"]["l0_range_km"] == [0.5, 5] and saved["env_kwargs"]["lm_range_km"] == [20, 150]
    assert "l0_range_km" not in saved["eval_env_kwargs"]  # the comparison flies fixed missions
    # The training VecEnv draws a mission per env.
    from agents.harness.experiment import make_training_vec_env

    venv = make_training_vec_env("TetherDeploy-v0", 3, 0, saved["env_kwargs"])
    obs = venv.reset()
    assert len({tuple(r) for r in obs[:, -2:]}) == 3
    venv.close()
    out2 = tmp_path / "r"
    assert cli.main(["--resume", str(out), "--timesteps", "64", "--out", str(out2), "--no-progress", "--no-plots"]) == 0
    resumed = yaml.safe_load((out2 / "config.yaml").read_text())
    assert resumed["env_kwargs"] == saved["env_kwargs"] and resumed["eval_sets"] == ["paper"]
    assert json.loads((out2 / "train_summary.json").read_text())["num_timesteps"] == 128


@pytest.mark.parametrize("flag, want", [([], 1), (["--torch-threads", "3"], 3)])
def test_evaluate_follows_torch_threads_not_the_callers(tmp_path, monkeypatch, flag, want):
    """--evaluate runs the policy on --torch-threads (default 1), whatever the process had set: float32
    matmuls round differently with another thread count, which changed a shipped comparison's 7th digit."""
    import torch

    from agents.harness.experiment import Experiment

    seen = []
    monkeypatch.setattr(Experiment, "evaluate", lambda self, policy: seen.append(torch.get_num_threads()))
    before = torch.get_num_threads()
    torch.set_num_threads(2 if want == 1 else 1)
    try:
        assert cli.main(["--evaluate", str(ROOT / "agents" / "pretrained" / "ppo_TetherRetrieve-v0"), "--out", str(tmp_path / "ev"),
                         "--no-plots", *flag]) == 0
    finally:
        torch.set_num_threads(before)
    assert seen == [want]
