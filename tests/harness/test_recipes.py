"""The recipes rebuild the recommended policies: their settings are the shipped runs' own, and each
recipe runs whole at a toy size and leaves a run dir that train.py --evaluate reads."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("optuna")

from agents.harness import cli, recipes
from agents.loading import PRETRAINED_DIR, RECOMMENDED, load_policy, read_config


def _flags(stage: recipes.Stage) -> dict[str, str]:
    a = list(stage.argv)
    return {f: (a[i + 1] if i + 1 < len(a) and not a[i + 1].startswith("--") else "") for i, f in enumerate(a) if f.startswith("--")}


def test_every_recommended_policy_has_a_recipe():
    assert set(recipes.RECIPES) == set(RECOMMENDED)


def test_the_retrieval_recipe_repeats_the_shipped_lineage():
    ppo, es1, es2 = (_flags(s) for s in recipes.RECIPES["TetherRetrieve-v0"])
    cfg = read_config(PRETRAINED_DIR / RECOMMENDED["TetherRetrieve-v0"] / "config.yaml")
    last, first = cfg["es_finetuned"], cfg["es_finetuned"]["previous"]
    for flags, rec in ((es2, last), (es1, first)):
        assert (int(flags["--seed"]), int(flags["--generations"]), int(flags["--popsize"]), float(flags["--sigma0"]),
                int(flags["--missions"]), int(flags.get("--paper-starts", 8)), int(flags["--validation-missions"])) == \
            (rec["seed"], rec["generations"], rec["popsize"], rec["sigma0"], rec["n_missions"], rec["n_paper_starts"],
             rec["validation_missions"])
    assert (int(ppo["--seed"]), int(ppo["--timesteps"]), ppo["--algo"]) == (cfg["seed"], cfg["n_timesteps"], cfg["algo"])


def test_the_recipe_seed_moves_every_stage_seed_together(tmp_path):
    for env_id, stages in recipes.RECIPES.items():
        base = [_flags(s).get("--seed") for s in stages]
        moved = [recipes.stage_argv(s, tmp_path, tmp_path, seed_shift=5) for s in stages]
        got = [a[a.index("--seed") + 1] if "--seed" in a else None for a in moved]
        assert got == [None if b is None else str(int(b) + 5) for b in base], env_id
        assert _flags(stages[0]).get("--seed") == str(recipes.SHIPPED_SEED[env_id])


def test_the_deployment_recipe_repeats_the_shipped_fit():
    (sel,) = (_flags(s) for s in recipes.RECIPES["TetherDeploy-v0"])
    rec = read_config(PRETRAINED_DIR / RECOMMENDED["TetherDeploy-v0"] / "config.yaml")["selector_fit"]
    assert (int(sel["--seed"]), int(sel["--episodes"]), int(sel["--paper-starts"]), int(sel["--steps"]),
            int(sel["--check-every"])) == (rec["seed"], rec["episodes"], rec["paper_starts"], rec["steps"], rec["check_every"])


@pytest.mark.slow
@pytest.mark.parametrize("env_id", sorted(recipes.RECIPES))
def test_each_recipe_runs_at_toy_size_and_resumes(env_id, tmp_path, capsys):
    out = tmp_path / "recipe"
    assert recipes.main([env_id, "--out", str(out), "--toy"]) == 0
    rec = json.loads((out / "recipe.json").read_text())
    final = Path(rec["policy"])
    assert [s["name"] for s in rec["stages"]] == [s.name for s in recipes.RECIPES[env_id]] and final.parent == out
    load_policy(final)
    # The same command skips the finished stages.
    capsys.readouterr()
    assert recipes.main([env_id, "--out", str(out), "--toy"]) == 0
    assert capsys.readouterr().out.count(": done (") == len(recipes.RECIPES[env_id])
    assert cli.main(["--evaluate", str(final), "--eval-sets", "paper", "--out", str(tmp_path / "ev")]) == 0
    assert (tmp_path / "ev" / "comparison.json").is_file()
