"""Short form of the fuzz soak (benchmarks/fuzz_soak.py): seeded, a few seconds.

Random actions, random valid kwargs and randomize widths, adversarial starts and the known
reproductions, single and vector envs; every returned value must be finite, every observation
inside the declared space, and nothing may raise. The long form: ``python
benchmarks/fuzz_soak.py --steps N``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tests.benchmark_module import load_benchmark

ROOT = Path(__file__).resolve().parents[1]


def test_fuzz_soak_short_form_finds_nothing():
    fuzz = load_benchmark("fuzz_soak")
    rep = fuzz.soak(steps=1500, vector_steps=150, num_envs=6, seed=0, max_episode_steps=250)
    # The audit's phi-through-90 reproduction now ends as phi_limit at step 459 (it used to run to 1105).
    assert rep.single_steps >= 1500 + 459 and rep.vector_steps >= 150
    # The samplers draw valid kwargs, bar a few edges that the constructor may refuse.
    assert rep.starts > 10 and rep.refused_kwargs <= max(3, rep.constructed // 5)
    assert not rep.findings, "\n".join([rep.summary()] + [f.line() for f in rep.findings[:30]])


def test_fuzz_soak_is_deterministic_and_detects():
    fuzz = load_benchmark("fuzz_soak")
    a = fuzz.soak(steps=300, vector_steps=30, num_envs=4, seed=3, fixed=False, max_episode_steps=100)
    b = fuzz.soak(steps=300, vector_steps=30, num_envs=4, seed=3, fixed=False, max_episode_steps=100)
    assert a.summary() == b.summary() and [f.line() for f in a.findings] == [f.line() for f in b.findings]
    # The checks themselves report what they should.
    rep = fuzz.Report()
    space = fuzz.core.observation_space()
    ok = np.zeros(fuzz.core.OBS_DIM, np.float32)
    ok[0], ok[4] = 0.5, 1.0
    fuzz._check_obs(rep, "t", ok, space, {})
    assert not rep.findings
    bad = ok.copy()
    bad[2], bad[5] = 5e3, np.nan
    fuzz._check_obs(rep, "t", bad, space, {})
    fuzz._check_obs(rep, "t", np.zeros(fuzz.core.OBS_DIM, np.float32), space, {})  # an all-zero env
    fuzz._check_scalar(rep, "t", "reward", float("inf"), {})
    fuzz._check_info(rep, "t", {"l_km": float("nan"), "termination_reason": "", "is_success": False}, {})
    kinds = [f.kind for f in rep.findings]
    assert kinds == ["non_finite", "out_of_bounds", "out_of_bounds", "non_finite", "non_finite"]
