"""benchmarks/rollout_speed.py and benchmarks/time_to_solve.py: they run on the current layout
(rollout_speed.py once imported names that had moved), --help runs nothing, bad flags are refused."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.benchmark_module import load_benchmark

ROOT = Path(__file__).resolve().parents[1]


def _run(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, f"benchmarks/{script}", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("script", ["rollout_speed.py", "time_to_solve.py"])
def test_help_runs_nothing_and_a_bad_flag_is_refused(script):
    r = _run(script, "--help")
    assert r.returncode == 0 and "usage" in r.stdout.lower()
    bad = _run(script, "--repeats", "0")
    assert bad.returncode == 2 and "--repeats must be >= 1" in bad.stderr


@pytest.mark.parametrize("env_id", ["TetherDeploy-v0", "TetherRetrieve-v0"])
def test_measure_replays_the_recommended_policy_on_the_same_episodes(env_id):
    import torch

    from agents.loading import PRETRAINED_DIR, RECOMMENDED

    mod = load_benchmark("rollout_speed")
    before = torch.get_num_threads()
    mod.set_torch_threads(1)
    try:
        res = mod.measure(env_id, PRETRAINED_DIR / RECOMMENDED[env_id], 2, 1, 1, law=False)
    finally:
        torch.set_num_threads(before)
    assert set(res) == {"env", "policy"}
    assert res["env"][0] == res["policy"][0] > 0  # the replay flew the policy's episodes, step for step
    assert all(t > 0 for _, t in res.values())
    with pytest.raises(ValueError, match="--missions >= 1"):
        mod.measure(env_id, PRETRAINED_DIR / RECOMMENDED[env_id], 0, 1, 1)


def test_the_es_generation_row_times_the_batch_against_the_candidates_alone():
    mod = load_benchmark("time_to_solve")
    what, setting, figure = mod.es_generation_row(2, 1, 1)  # raises if the batch's scores differ
    assert what.startswith("ES generation") and "batched against" in figure and "the same scores" in setting
