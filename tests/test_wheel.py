"""The wheel: built from the checkout and installed outside it, it flies the same law and the same
recommended policies as the checkout (the gains, hyperparameters and shipped policies are package data)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CHECK = r"""
import json, sys
from pathlib import Path
import gymnasium as gym
import agents, tether_env
from agents.loading import PRETRAINED_DIR, RECOMMENDED, load_pretrained
from agents.harness.config import HYPERPARAMS_DIR
site = Path(sys.argv[1]).resolve()
assert Path(agents.__file__).resolve().is_relative_to(site), agents.__file__
assert Path(tether_env.__file__).resolve().is_relative_to(site), tether_env.__file__
assert (HYPERPARAMS_DIR / "ppo.yml").is_file(), HYPERPARAMS_DIR

def fly(policy, env_id):
    env = gym.make(env_id)
    obs, info = env.reset(seed=0)
    while True:
        obs, _, term, trunc, info = env.step(policy.predict(obs, deterministic=True)[0])
        if term or trunc:
            return [bool(info["is_success"]), float(info["t_min"])]

out = {}
for env_id, name in RECOMMENDED.items():
    out[env_id] = {"learned": fly(load_pretrained(env_id), env_id),
                   "rate_tracking": fly(agents.RateTrackingPolicy(gym.make(env_id)), env_id)}
print(json.dumps(out))
"""


def _shipped(name: str) -> dict[str, list]:
    comp = json.loads((ROOT / "agents" / "pretrained" / name / "comparison.json").read_text())
    pol = comp["sets"]["paper"]["policies"]
    learned = [k for k in pol if k not in ("mission_function", "length_rate", "rate_tracking")][0]
    return {k: [pol[p]["episodes"][0]["success"], pol[p]["episodes"][0]["t_end_min"]]
            for k, p in (("learned", learned), ("rate_tracking", "rate_tracking"))}


@pytest.mark.slow
def test_the_wheel_flies_the_shipped_paper_cases_outside_the_checkout(tmp_path):
    wheels, site, src = tmp_path / "wheels", tmp_path / "site", tmp_path / "src"
    # Built from a copy: setuptools writes build/ and *.egg-info beside the sources, and the
    # checkout is not this test's to change (other tests watch it).
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", ".venv*", "build", "dist", "runs", "__pycache__", "*.egg-info", ".pytest_cache", ".ruff_cache"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", str(src), "--no-deps", "--no-build-isolation", "-w", str(wheels)],
                   check=True, capture_output=True, cwd=tmp_path)
    (whl,) = wheels.glob("tether_env-*.whl")
    subprocess.run([*pip, "install", "--no-deps", "--target", str(site), str(whl)], check=True, capture_output=True)
    env = {**os.environ, "PYTHONPATH": str(site)}
    r = subprocess.run([sys.executable, "-c", CHECK, str(site)], capture_output=True, text=True, cwd=tmp_path, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    from agents.loading import RECOMMENDED

    for env_id, name in RECOMMENDED.items():
        assert got[env_id] == _shipped(name), (env_id, got[env_id], _shipped(name))
