"""Short form of the CLI soak (benchmarks/cli_soak.py): a few seeded cases of every family, each a
subprocess with malformed input; no case may print a traceback, hang, write outside its --out or
leave the storage password on disk. The long form: ``python benchmarks/cli_soak.py --cases N``."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from tests.benchmark_module import load_benchmark

pytest.importorskip("stable_baselines3")

ROOT = Path(__file__).resolve().parents[1]


def test_cli_soak_short_form_finds_nothing():
    soak = load_benchmark("cli_soak")
    cases = soak.generate(10, seed=0)  # two of each family
    assert {c.family for c in cases} == set(soak.FAMILIES)
    rep = soak.soak(cases, timeout_s=60)
    assert sum(r.rc == 2 for r in rep.results) >= 8  # bad input is refused (argparse's exit status)
    flagged = [r.line() + "\n" + r.detail for r in rep.results if r.traceback or r.hang or r.outside or r.secrets]
    assert rep.totals() == {"tracebacks": 0, "hangs": 0, "outside": 0, "secrets": 0}, "\n".join(flagged)


def test_cli_soak_is_deterministic_and_detects(tmp_path):
    soak = load_benchmark("cli_soak")
    assert [c.command(tmp_path) for c in soak.generate(20, seed=4)] == [c.command(tmp_path) for c in soak.generate(20, seed=4)]
    py = sys.executable
    # The counters themselves report what they should: a traceback, a hang, a write beside --out, a secret.
    crash = soak.run_case(soak.Case("t", "traceback", [py, "-c", "raise KeyError(1)"]))
    assert crash.traceback and crash.rc == 1 and crash.unclear
    hang = soak.run_case(soak.Case("t", "hang", [py, "-c", "import time; time.sleep(30)"]), timeout_s=1)
    assert hang.hang and hang.rc is None
    beside = soak.run_case(soak.Case("t", "outside", [py, "-c", "import os; os.makedirs('out'); open('out/a', 'w'); "
                                                      "open('b', 'w').write('SECRETPW')"]))
    assert beside.outside == ["b"] and beside.secrets == ["b"] and not beside.traceback
    inside = soak.run_case(soak.Case("t", "inside", [py, "-c", "import os; os.makedirs('{out}/x'); open('{out}/x/a', 'w')"]))
    assert not (inside.outside or inside.secrets or inside.traceback or inside.hang) and inside.rc == 0
    planted = soak.run_case(soak.Case("t", "planted", [py, "-c", "open('in.txt', 'a').write('more')"],
                                      setup=lambda d: (d / "in.txt").write_text("x")))
    assert planted.outside == ["in.txt"]
