"""Soak of the command lines with malformed input: every CLI (``train.py`` and its subcommands, the
``python -m`` engines) gets corrupt run dirs, bad flag values, bad paths, bad key=value strings and
bad storage URLs, each case one subprocess in a fresh temp dir (its cwd) with ``--out`` inside it.

Run:  python benchmarks/cli_soak.py [--cases N] [--seed S] [--timeout-s T] [--families F ...]

It counts, per case family and in total:

* ``tracebacks``: a Python traceback in the case's stdout or stderr (bad input is refused with a
  one-line ``prog: error: ...`` and a nonzero exit, never a traceback);
* ``hangs``: a case still running after ``--timeout-s`` (default 30 s; its process group is killed);
* ``outside``: files created or changed outside the case's ``--out`` -- in its temp dir (the input
  files the case planted there are watched too) or in this checkout (``git status --ignored``,
  bytecode caches aside);
* ``secrets``: files anywhere in the temp dir or new in the checkout that hold the password of the
  storage URLs the cases pass (``SECRETPW``).

Also shown, for information: how many cases were accepted (exit 0), refused (exit 2) or ended with
another status, and refusals whose last line is not ``...: error: ...``. The exit code is 1 when a
total of the four counts is nonzero. Cases are drawn from a seeded generator: the same ``--seed``
and ``--cases`` give the same command lines. The short form of the test suite
(``tests/test_cli_soak.py``) runs a few cases of every family.
"""

from __future__ import annotations

import argparse
import io
import os
import random
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
import zipfile
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PRETRAINED = ROOT / "agents" / "pretrained"
SECRET = "SECRETPW"
PY = sys.executable

TRAIN = [PY, str(ROOT / "train.py")]
ES = [PY, "-m", "agents.harness.es"]
SELECTOR = [PY, "-m", "agents.harness.selector"]
TUNE = [PY, "-m", "agents.tune_classical"]
RECIPES = [PY, "-m", "agents.harness.recipes"]
RENDER = [PY, "-m", "agents.render_cli"]
OPTIMAL = [PY, "-m", "agents.optimal"]
SUB = {"es": [*TRAIN, "es"], "selector": [*TRAIN, "selector"], "tune-law": [*TRAIN, "tune-law"],
       "recipe": [*TRAIN, "recipe"], "render": [*TRAIN, "render"]}

#: Budgets that keep an accepted case to seconds.
QUICK_TRAIN = ["--env", "TetherDeploy-v0", "--timesteps", "64", "--n-envs", "1", "--eval-episodes", "1",
               "--eval-sets", "paper", "--val-freq", "0", "--no-progress", "--no-plots"]
QUICK_EVAL = ["--eval-sets", "paper", "--eval-episodes", "1", "--no-plots", "--no-progress"]
QUICK_OPTIMIZE = [*QUICK_TRAIN, "--optimize", "--n-trials", "1", "--tune-episodes", "1", "--n-evaluations", "1"]
QUICK_ES = ["--generations", "0", "--no-evaluate", "--validation-missions", "1"]
QUICK_SELECTOR = ["--env", "TetherDeploy-v0", "--episodes", "2", "--paper-starts", "1", "--steps", "1", "--no-evaluate"]
QUICK_TUNE = ["--scenario", "deploy", "--trials", "1", "--missions", "0", "--exact", "1"]
#: A short retrieval (5 -> 1 km, 1-min interval) whose whole solve takes seconds; the cases' flags come after it.
QUICK_OPTIMAL = ["--env", "TetherRetrieve-v0", "--l0-km", "5", "--lm-km", "1", "--control-interval-min", "1", "--quiet"]

DEEP_JSON = "[" * 5000 + "]" * 5000
DEEP_YAML = "a: " + "[" * 5000 + "]" * 5000 + "\n"
ALIAS_BOMB = "".join(["a0: &a0 [x, x, x, x, x, x, x, x, x, x]\n"]
                     + [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]\n" for i in range(1, 9)])
BAD_NUMBERS = ["-1", "-999999999999", "0", "1e30", "99999999999999999999999", "nan", "inf", "-inf", "abc", "",
               "0x10", "1.5", "1e400", "--", "٣"]
#: Flags whose value is a budget (generations, trials, episodes, ...): a huge one is no malformed input.
BUDGETS = {"--timesteps", "--es-generations", "--n-trials", "--eval-episodes", "--eval-missions", "--generations",
           "--popsize", "--missions", "--paper-starts", "--validation-missions", "--episodes", "--steps", "--trials",
           "--starts", "--exact", "--constant-guesses", "--max-iter", "--hidden", "--n-evaluations", "--tune-episodes",
           "--checkpoint-freq", "--val-freq", "--check-every"}
BAD_ENV_IDS = ["Foo-v0", "tetherdeploy-v0", "TetherDeploy-v1", "", "../../etc/passwd", "CartPole-v1"]
STORAGE_URLS = [f"postgresql+psycopg://u:{SECRET}@127.0.0.1:1/db", f"mysql+pymysql://u:{SECRET}@127.0.0.1:1/db",
                f"postgresql://u:{SECRET}@127.0.0.1:1/db", "notaurl", "", "sqlite:////proc/nope/study.db",
                "sqlite:///{tmp}/adir", "sqlite:///{tmp}/afile", "foo://x", "postgresql+psycopg://u@[::1:1/db",
                f"redis://:{SECRET}@127.0.0.1:1/0", "sqlite:///{tmp}/" + "d" * 300 + "/s.db"]


@dataclass
class Case:
    family: str
    name: str
    argv: list[str]  # "{tmp}" and "{out}" are filled in per case
    setup: Callable[[Path], None] | None = None
    out: str = "out"  # --out's path relative to the temp dir: the dir whose writes are expected

    def command(self, tmp: Path) -> list[str]:
        return [a.replace("{tmp}", str(tmp)).replace("{out}", str(tmp / self.out)) for a in self.argv]


@dataclass
class Result:
    case: Case
    rc: int | None
    seconds: float
    traceback: bool
    hang: bool
    outside: list[str]
    secrets: list[str]
    unclear: bool
    tail: str
    detail: str = ""  # the last lines of stderr of a flagged case

    def line(self) -> str:
        flags = [k for k, v in (("TRACEBACK", self.traceback), ("HANG", self.hang), ("OUTSIDE", self.outside),
                                ("SECRET", self.secrets), ("unclear", self.unclear)) if v]
        return (f"[{self.case.family}] {self.case.name}: rc={self.rc} {self.seconds:.1f}s {' '.join(flags)} "
                f"{self.outside or ''}{self.secrets or ''} | {self.tail}")


@dataclass
class Report:
    results: list[Result] = field(default_factory=list)

    def totals(self) -> dict[str, int]:
        r = self.results
        return {"tracebacks": sum(x.traceback for x in r), "hangs": sum(x.hang for x in r),
                "outside": sum(bool(x.outside) for x in r), "secrets": sum(bool(x.secrets) for x in r)}

    def table(self) -> str:
        cols = ("cases", "accepted", "refused", "other_rc", "unclear", "tracebacks", "hangs", "outside", "secrets")
        rows: dict[str, Counter] = {}
        for x in self.results:
            c = rows.setdefault(x.case.family, Counter())
            c["cases"] += 1
            c["accepted"] += x.rc == 0
            c["refused"] += x.rc == 2
            c["other_rc"] += x.rc not in (0, 2)
            c["unclear"] += x.unclear
            c["tracebacks"] += x.traceback
            c["hangs"] += x.hang
            c["outside"] += bool(x.outside)
            c["secrets"] += bool(x.secrets)
        total = sum(rows.values(), Counter())
        lines = [f"{'family':<10}" + "".join(f"{h:>11}" for h in cols)]
        for name, c in [*sorted(rows.items()), ("total", total)]:
            lines.append(f"{name:<10}" + "".join(f"{c[h]:>11}" for h in cols))
        return "\n".join(lines)

    def summary(self) -> str:
        t = self.totals()
        return f"cli soak: {len(self.results)} cases; " + ", ".join(f"{k} {v}" for k, v in t.items())


# ---------------------------------------------------------------------------------------------
# Input files
# ---------------------------------------------------------------------------------------------
RUN_FILES = ("policy.npz", "model.zip", "vecnormalize.npz", "config.yaml", "selector.json")
_BOMB: list[bytes] = []


def copy_run(tmp: Path, name: str) -> Path:
    d = tmp / "run"
    d.mkdir()
    for f in RUN_FILES:
        if (PRETRAINED / name / f).is_file():
            shutil.copy2(PRETRAINED / name / f, d / f)
    return d


def _bomb_zip() -> bytes:
    """A zip whose entry ``policy.pth`` inflates to 1 GiB of zeros (about 1 MB), made once (~2 s)."""
    if not _BOMB:
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("data", "{}")
            with z.open("policy.pth", "w") as f:
                chunk = bytes(1 << 20)
                for _ in range(1024):
                    f.write(chunk)
        _BOMB.append(buf.getvalue())
    return _BOMB[0]


def _edit(name: str, fn: Callable[[Path, random.Random], None], rng: random.Random) -> Callable[[Path], None]:
    seed = rng.getrandbits(32)
    return lambda tmp: fn(copy_run(tmp, name), random.Random(seed))


def _garbage(rng: random.Random, n: int | None = None) -> bytes:
    return bytes(rng.getrandbits(8) for _ in range(n if n is not None else rng.randint(0, 4096)))


def _zip_with(entries: dict[str, bytes]) -> Callable[[Path, random.Random], None]:
    def edit(d: Path, rng: random.Random) -> None:  # an SB3-style zip in place of the policy.npz
        (d / "policy.npz").unlink(missing_ok=True)
        with zipfile.ZipFile(d / "model.zip", "w") as z:
            for k, v in entries.items():
                z.writestr(k, v)
    return edit


def _replace_model_entry(entry: str, data: Callable[[random.Random], bytes]):
    # An entry of policy.npz (a zip of .npy files: "meta.npy", "w:<weight>.npy") replaced by data;
    # entry "w:" is the first weight.
    def edit(d: Path, rng: random.Random) -> None:
        src = (d / "policy.npz").read_bytes()
        with zipfile.ZipFile(io.BytesIO(src)) as zin, zipfile.ZipFile(d / "policy.npz", "w") as zout:
            names = zin.namelist()
            target = entry if entry in names else next(n for n in names if n.startswith(entry))
            for info in zin.infolist():
                zout.writestr(info.filename, data(rng) if info.filename == target else zin.read(info.filename))
    return edit


def _npy_text(text: str) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.array(text))
    return buf.getvalue()


def _write(file: str, data: Callable[[random.Random], bytes | str]):
    def edit(d: Path, rng: random.Random) -> None:
        v = data(rng)
        (d / file).write_bytes(v.encode() if isinstance(v, str) else v)
    return edit


def _yaml_set(key: str, value: str):
    """config.yaml with top-level ``key`` set to the YAML text ``value`` (added when absent)."""
    def edit(d: Path, rng: random.Random) -> None:
        lines = (d / "config.yaml").read_text().splitlines()
        out, done = [], False
        skip = False
        for ln in lines:
            if skip and (ln.startswith(" ") or ln.startswith("- ")):
                continue
            skip = False
            if ln.startswith(f"{key}:"):
                out.append(f"{key}: {value}")
                done, skip = True, True
            else:
                out.append(ln)
        if not done:
            out.append(f"{key}: {value}")
        (d / "config.yaml").write_text("\n".join(out) + "\n")
    return edit


def _npz(make: Callable[[random.Random], dict]):
    def edit(d: Path, rng: random.Random) -> None:
        import numpy as np

        with open(d / "vecnormalize.npz", "wb") as f:
            np.savez(f, **make(rng))
    return edit


def _unlink(*files: str):
    def edit(d: Path, rng: random.Random) -> None:
        for f in files:
            (d / f).unlink(missing_ok=True)
    return edit


def _npz_cases():
    import numpy as np

    return [
        ("npz wrong length", _npz(lambda r: {"obs_mean": np.zeros(r.randint(1, 30)), "obs_var": np.ones(5), "obs_count": 1.0})),
        ("npz NaN stats", _npz(lambda r: {"obs_mean": np.full(13, np.nan), "obs_var": np.full(13, -1.0), "obs_count": np.nan})),
        ("npz object array", _npz(lambda r: {"obs_mean": np.array([{"a": 1}], dtype=object), "obs_var": np.ones(13),
                                             "obs_count": 1.0})),
        ("npz no keys", _npz(lambda r: {"x": np.zeros(3)})),
        ("npz 2-d stats", _npz(lambda r: {"obs_mean": np.zeros((13, 2)), "obs_var": np.ones((13, 2)), "obs_count": 1.0})),
        ("npz string count", _npz(lambda r: {"obs_mean": np.zeros(13), "obs_var": np.ones(13), "obs_count": np.array("x")})),
    ]


# ---------------------------------------------------------------------------------------------
# Families: each a list of case makers rng -> Case
# ---------------------------------------------------------------------------------------------
def _rundir_cases(rng: random.Random) -> Case:
    ppo = rng.choice(["ppo_TetherDeploy-v0", "ppo_TetherRetrieve-v0", "ppo_es_TetherDeploy-v0"])
    edits: list[tuple[str, str, Callable]] = [
        (ppo, "no policy.npz", _unlink("policy.npz")),
        (ppo, "no config.yaml", _unlink("config.yaml")),
        (ppo, "no vecnormalize.npz", _unlink("vecnormalize.npz")),
        (ppo, "no files", _unlink(*RUN_FILES)),
        (ppo, "truncated policy.npz", lambda d, r: (d / "policy.npz").write_bytes((d / "policy.npz").read_bytes()[: r.randint(0, 4000)])),
        (ppo, "garbage policy.npz", _write("policy.npz", _garbage)),
        (ppo, "empty policy.npz", _write("policy.npz", lambda r: b"")),
        (ppo, "zip without entries", _zip_with({})),
        (ppo, "zip of garbage entries", lambda d, r: _zip_with({"data": _garbage(r, 64), "policy.pth": _garbage(r, 256)})(d, r)),
        (ppo, "npz meta not JSON", _replace_model_entry("meta.npy", lambda r: _npy_text("{not json" + _garbage(r, 8).hex()))),
        (ppo, "npz meta deep JSON", _replace_model_entry("meta.npy", lambda r: _npy_text(DEEP_JSON))),
        (ppo, "npz meta garbage", _replace_model_entry("meta.npy", lambda r: _garbage(r, 256))),
        (ppo, "npz weight garbage", _replace_model_entry("w:", lambda r: _garbage(r, 512))),
        (ppo, "zip bomb policy.npz", lambda d, r: (d / "policy.npz").write_bytes(_bomb_zip())),
        (ppo, "policy.npz is a dir", lambda d, r: ((d / "policy.npz").unlink(), (d / "policy.npz").mkdir())),
        (ppo, "config.yaml garbage", _write("config.yaml", _garbage)),
        (ppo, "config.yaml not a mapping", _write("config.yaml", lambda r: r.choice(["[1, 2]", "5", "null", "'x'", ""]))),
        (ppo, "config.yaml deep nesting", _write("config.yaml", lambda r: DEEP_YAML)),
        (ppo, "config.yaml alias bomb", lambda d, r: (d / "config.yaml").write_text((d / "config.yaml").read_text() + ALIAS_BOMB)),
        (ppo, "config.yaml python tag", _yaml_set("algo", "!!python/object/apply:os.system ['echo hi']")),
        (ppo, "config.yaml unknown key", _yaml_set("zzz_unknown", "1")),
        (ppo, "config.yaml env_id bad", _yaml_set("env_id", rng.choice(["5", "Foo-v0", "[a]", "null"]))),
        (ppo, "config.yaml algo bad", _yaml_set("algo", rng.choice(["7", "foo", "{a: 1}", "null"]))),
        (ppo, "config.yaml obs_dim bad", _yaml_set("obs_dim", rng.choice(["-3", "0", "1e9", "x", ".nan", "[11]"]))),
        (ppo, "config.yaml n_envs bad", _yaml_set("n_envs", rng.choice(["-1", "0", "abc", "1e12", "true"]))),
        (ppo, "config.yaml env_kwargs bad", _yaml_set("env_kwargs", rng.choice(["5", "[1]", "{l0_km: -1}", "{zz: 1}",
                                                                                    "{max_time_min: .nan}"]))),
        (ppo, "config.yaml eval_env_kwargs bad", _yaml_set("eval_env_kwargs", rng.choice(["x", "{lm_km: 1e9}", "{randomize: 7}"]))),
        (ppo, "config.yaml action_map bad", _yaml_set("action_map", rng.choice(["7", "{residual_scale: -1}", "{zz: 1}"]))),
        (ppo, "config.yaml obs_features bad", _yaml_set("obs_features", rng.choice(["7", "[zz]", "{a: 1}", "[[1]]"]))),
        (ppo, "config.yaml eval_sets bad", _yaml_set("eval_sets", rng.choice(["7", "[zz]", "''", "{a: 1}"]))),
        (ppo, "config.yaml hyperparams bad", _yaml_set("hyperparams", rng.choice(["7", "{learning_rate: x}", "{n_steps: -5}"]))),
        (ppo, "config.yaml es record bad", _yaml_set("es_finetune", rng.choice(["7", "{generations: -1}", "{popsize: x}"]))),
        (ppo, "config.yaml huge", _write("config.yaml", lambda r: "a: " + "x" * (3 << 20) + "\n")),
        *[(ppo, n, e) for n, e in _npz_cases()],
        (ppo, "vecnormalize.npz garbage", _write("vecnormalize.npz", _garbage)),
        (ppo, "vecnormalize.npz huge", _write("vecnormalize.npz", lambda r: b"PK" + bytes(2 << 20))),
        ("selector_TetherDeploy-v0", "selector.json garbage", _write("selector.json", _garbage)),
        ("selector_TetherDeploy-v0", "selector.json deep", _write("selector.json", lambda r: DEEP_JSON)),
        ("selector_TetherDeploy-v0", "selector.json wrong types", _write("selector.json", lambda r: r.choice(
            ['{"layers": 5}', '[]', '{"entries": "x", "layers": [[1]]}', '{}', 'null', '{"weights": [NaN]}']))),
        ("selector_TetherDeploy-v0", "selector.json field tampered", lambda d, r: (d / "selector.json").write_text(
            (d / "selector.json").read_text().replace("[", "[\"x\", ", 1))),
        ("selector_TetherDeploy-v0", "selector.json truncated", lambda d, r: (d / "selector.json").write_text(
            (d / "selector.json").read_text()[: r.randint(0, 2000)])),
        ("selector_TetherDeploy-v0", "selector no config", _unlink("config.yaml")),
    ]
    name, what, edit = rng.choice(edits)
    user = rng.choice(["evaluate", "evaluate", "evaluate", "es", "render", "resume"])
    if name.startswith("selector") and user in ("es", "resume"):
        user = "evaluate"
    if user == "evaluate":
        argv = [*TRAIN, "--evaluate", "{tmp}/run", "--out", "{out}", *QUICK_EVAL]
    elif user == "resume":
        argv = [*TRAIN, "--resume", "{tmp}/run", "--out", "{out}", "--timesteps", "0", "--n-envs", "1", *QUICK_EVAL[:4],
                "--no-plots", "--no-progress", "--val-freq", "0"]
    elif user == "es":
        argv = [*rng.choice([ES, SUB["es"]]), "--model", "{tmp}/run", "--out", "{out}", *QUICK_ES]
    else:
        argv = [*rng.choice([RENDER, SUB["render"]]), "--model", "{tmp}/run", "--out", "{out}/e.gif", "--every", "100000"]
    return Case("rundir", f"{user} {name}: {what}", argv, _edit(name, edit, rng))


def _numbers_cases(rng: random.Random) -> Case:
    v = rng.choice(BAD_NUMBERS)
    flags = {
        "train": (TRAIN, QUICK_TRAIN, ["--timesteps", "--n-envs", "--seed", "--eval-episodes", "--eval-missions",
                                       "--eval-seed", "--eval-mission-seed", "--checkpoint-freq", "--val-freq",
                                       "--es-generations", "--torch-threads", "--verbose"]),
        "optimize": (TRAIN, QUICK_OPTIMIZE, ["--n-trials", "--workers", "--n-evaluations", "--tune-episodes",
                                             "--heartbeat-interval"]),
        "es": (ES, ["--model", str(PRETRAINED / "ppo_TetherDeploy-v0"), *QUICK_ES, "--popsize", "4", "--missions", "1",
                    "--paper-starts", "0"],
               ["--seed", "--generations", "--popsize", "--sigma0", "--missions", "--paper-starts",
                "--validation-missions", "--residual-finish", "--workers", "--heartbeat-interval"]),
        "selector": (SELECTOR, QUICK_SELECTOR, ["--seed", "--episodes", "--paper-starts", "--hidden", "--steps",
                                                "--check-every", "--lr"]),
        "tune": (TUNE, QUICK_TUNE, ["--trials", "--missions", "--starts", "--paper-starts", "--exact", "--sigma0",
                                    "--seed", "--l0-min-km", "--deadline-min", "--popsize", "--sampler-seed",
                                    "--workers", "--heartbeat-interval"]),
        "recipe": (RECIPES, ["TetherDeploy-v0", "--dry-run"], ["--workers", "--seed"]),
        "render": (RENDER, [], ["--every", "--seed"]),
        "optimal": (OPTIMAL, QUICK_OPTIMAL, ["--l0-km", "--lm-km", "--seed", "--control-interval-min",
                                             "--theta-max-deg", "--constant-guesses", "--max-iter"]),
    }
    cli = rng.choice(sorted(flags))
    exe, base, names = flags[cli]
    flag = rng.choice(names)
    if flag in BUDGETS and v == "99999999999999999999999":  # a huge budget is valid input that runs for long
        v = "-" + v
    if cli in ("es", "selector", "tune", "recipe", "render") and rng.random() < 0.3:
        exe = SUB[{"tune": "tune-law"}.get(cli, cli)]
    out = ["--out", "{out}/e.gif"] if cli == "render" else ["--out", "{out}"]
    return Case("numbers", f"{cli} {flag} {v!r}", [*exe, *base, flag, v, *out])


def _paths_cases(rng: random.Random) -> Case:
    def files(tmp: Path) -> None:
        (tmp / "afile").write_text("x\n")
        (tmp / "adir").mkdir()
        (tmp / "adir" / "x").write_text("x\n")
        (tmp / "empty.yml").write_text("")
        (tmp / "garbage.yml").write_bytes(b"\x00\xff: [\n")
        (tmp / "deep.yml").write_text("TetherDeploy-v0: " + "[" * 5000 + "]" * 5000 + "\n")
        (tmp / "bad.yml").write_text(rng.choice(["TetherDeploy-v0: {n_steps: -4}\n", "TetherDeploy-v0: 5\n",
                                                 "TetherDeploy-v0: {learning_rate: abc}\n", "Other-v0: {}\n",
                                                 "TetherDeploy-v0: {policy: NoSuchPolicy}\n", "[1, 2]\n",
                                                 "TetherDeploy-v0: {n_timesteps: 1e99}\n"]))
        (tmp / "alias.yml").write_text(ALIAS_BOMB + "TetherDeploy-v0: *a8\n")
        os.symlink("/dev/zero", tmp / "zero.yml")
        os.symlink(tmp / "loop", tmp / "loop")

    bad = ["{tmp}/afile", "{tmp}/adir", "/proc/x", "/proc/x/y", "/dev/null", "{tmp}/afile/sub", "{tmp}/nope/deeper",
           "", "{tmp}/loop", "/etc/passwd", "{tmp}/" + "n" * 300]
    cfg = ["{tmp}/empty.yml", "{tmp}/garbage.yml", "{tmp}/deep.yml", "{tmp}/bad.yml", "{tmp}/alias.yml", "{tmp}/zero.yml",
           "{tmp}/adir", "{tmp}/nope.yml", "/proc/self/mem", "{tmp}/loop"]
    kind = rng.choice(["train --out", "train --config", "train --evaluate", "train --resume", "train --tensorboard",
                       "es --model", "es --out", "selector --out", "tune --out", "recipe --out", "render --out",
                       "render --track", "render --model", "optimal --out", "env id", "env id", "env id"])
    p = rng.choice({"train --config": cfg, "train --evaluate": [*bad, "{tmp}/adir/x"], "train --resume": [*bad, "{tmp}/adir/x"],
                    "es --model": [*bad, "{tmp}/adir/x", "{tmp}/{seed}"], "render --model": [*bad, "{tmp}/adir/x"]}.get(kind, bad))
    if kind == "train --out":
        argv = [*TRAIN, *QUICK_TRAIN, "--out", p]
    elif kind == "train --config":
        argv = [*TRAIN, *QUICK_TRAIN, "--config", p, "--out", "{out}"]
    elif kind in ("train --evaluate", "train --resume"):
        argv = [*TRAIN, kind.split()[1], p, *QUICK_EVAL, "--out", "{out}"]
    elif kind == "train --tensorboard":
        argv = [*TRAIN, *QUICK_TRAIN, "--tensorboard", p, "--out", "{out}"]
    elif kind == "es --model":
        argv = [*ES, "--model", p, *QUICK_ES, "--out", "{out}"]
    elif kind == "es --out":
        argv = [*ES, "--model", str(PRETRAINED / "ppo_TetherDeploy-v0"), *QUICK_ES, "--out", p]
    elif kind == "selector --out":
        argv = [*SELECTOR, *QUICK_SELECTOR, "--out", p]
    elif kind == "tune --out":
        argv = [*TUNE, *QUICK_TUNE, "--out", p]
    elif kind == "recipe --out":
        argv = [*RECIPES, "TetherDeploy-v0", "--toy", "--out", p]
    elif kind == "render --out":
        argv = [*RENDER, "--out", p]
    elif kind == "render --track":
        argv = [*RENDER, "--out", "{out}/e.gif", "--track", p]
    elif kind == "render --model":
        argv = [*RENDER, "--model", p, "--out", "{out}/e.gif"]
    elif kind == "optimal --out":
        argv = [*OPTIMAL, *QUICK_OPTIMAL, "--out", p]
    else:
        e = rng.choice(BAD_ENV_IDS)
        argv = rng.choice([[*TRAIN, "--env", e, "--out", "{out}"], [*SELECTOR, *QUICK_SELECTOR, "--env", e, "--out", "{out}"],
                           [*RECIPES, e, "--dry-run", "--out", "{out}"], [*RENDER, "--env", e, "--out", "{out}/e.gif"],
                           [*OPTIMAL, *QUICK_OPTIMAL, "--env", e, "--out", "{out}"],
                           [*TUNE, *QUICK_TUNE, "--scenario", e, "--out", "{out}"]])
        return Case("paths", f"env id {e!r}: {' '.join(argv[1:3])}", argv, files)
    o = argv[argv.index("--out") + 1]
    out = o[len("{tmp}/"):] if o.startswith("{tmp}/") else ("out" if o.startswith("{out}") else "")
    return Case("paths", f"{kind} {p!r}", argv, files, out=out or "out")


KV_ENV = ["foo", "=1", "max_time_min=", "max_time_min", "zz_unknown=1", "max_time_min=nan", "max_time_min=-1",
          "max_time_min=1e308", "l0_km=abc", "l0_km=[1,2]", "lm_km=1e-9", "randomize=[1,2]", "randomize={l_km: nan}",
          "randomize={zz: 1}", "randomize=5", "randomize=" + "{a: " * 200 + "1" + "}" * 200, f"randomize={DEEP_JSON}",
          "l0_range_km=[5, 1]", "l0_range_km=abc", "render_mode=human", "control_interval_min=0",
          "max_time_min=!!python/object/apply:os.system ['echo hi']", "x=" + "9" * 5000, "l0_km=1e400",
          "lm_km=&a [*a]", "max_time_min=0x10", "a=1=2", "max_time_min=1_0", "l0_km=True"]
KV_HP = ["learning_rate=abc", "learning_rate=-1", "learning_rate=nan", "n_steps=0", "n_steps=-64", "batch_size=0",
         "batch_size=1e30", "gamma=2", "gamma=nan", "n_epochs=-3", "policy_kwargs=dict(activation_fn=os.system)",
         "policy_kwargs=__import__('os').system('echo hi')", "policy_kwargs=dict(net_arch=[0])",
         "policy_kwargs=dict(net_arch='x')", "policy_kwargs=5", "zz_unknown=1", "policy=NoSuchPolicy", "ent_coef=abc",
         "n_timesteps=-5", "normalize=maybe", "clip_range=-1", "=", "foo", f"policy_kwargs={DEEP_JSON}",
         "learning_rate=lin_abc", "env_wrapper=os.system", "gae_lambda=1e400", "max_grad_norm=inf",
         "action_map={residual_scale: nan}", "obs_features=[zz]"]
EVAL_SETS = ["", ",", "zz", "paper,zz", "paper,,missions", "PAPER", "paper paper", "a" * 5000]
X0 = ["{", "[]", "5", "null", '{"zz": 1}', '{"c": "x"}', '{"c": NaN}', '{"c": 1e400}', DEEP_JSON, '{"c": -1e9}', "'x'"]
REGION = ["abc", "1:2", "1:2,3", "2:1,30:40", "nan:1,2:3", "1:inf,2:3", "1:2,3:4,5:6", ":,:", "-1:0,0:1", "1e400:2,3:4"]


def _kwargs_cases(rng: random.Random) -> Case:
    kind = rng.choice(["--env-kwargs", "--eval-env-kwargs", "--hyperparams", "--hyperparams", "--eval-sets",
                       "--x0", "--region", "eval --eval-env-kwargs"])
    if kind == "--hyperparams":
        v = rng.choice(KV_HP)
        algo = rng.choice(["ppo", "sac", "td3", "a2c", "ddpg"])
        argv = [*TRAIN, *QUICK_TRAIN, "--algo", algo, "--hyperparams", v, "--out", "{out}"]
    elif kind in ("--env-kwargs", "--eval-env-kwargs"):
        v = rng.choice(KV_ENV)
        argv = [*TRAIN, *QUICK_TRAIN, kind, v, "--out", "{out}"]
    elif kind == "eval --eval-env-kwargs":
        v = rng.choice(KV_ENV)
        argv = [*TRAIN, "--evaluate", str(PRETRAINED / rng.choice(["ppo_TetherDeploy-v0", "selector_TetherDeploy-v0"])),
                *QUICK_EVAL, "--eval-env-kwargs", v, "--out", "{out}"]
    elif kind == "--eval-sets":
        v = rng.choice(EVAL_SETS)
        argv = [*TRAIN, *QUICK_TRAIN, "--eval-sets", v, "--out", "{out}"]
    elif kind == "--x0":
        v = rng.choice(X0)
        argv = [*TUNE, *QUICK_TUNE, "--x0", v, "--out", "{out}"]
    else:
        v = rng.choice(REGION)
        argv = [*TUNE, "--scenario", "deploy", "--trials", "1", "--missions", "1", "--region", v, "--out", "{out}"]
    return Case("kwargs", f"{kind} {v[:60]!r}", argv)


def _storage_cases(rng: random.Random) -> Case:
    url = rng.choice(STORAGE_URLS)

    def files(tmp: Path) -> None:
        (tmp / "afile").write_text("x\n")
        (tmp / "adir").mkdir()

    kind = rng.choice(["train --optimize", "train --workers", "es", "tune", "tune-law"])
    if kind == "train --optimize":
        argv = [*TRAIN, *QUICK_OPTIMIZE, "--storage", url, "--out", "{out}"]
    elif kind == "train --workers":
        argv = [*TRAIN, *QUICK_TRAIN, "--seed", "0", "1", "--workers", "2", "--storage", url, "--out", "{out}"]
    elif kind == "es":
        argv = [*ES, "--model", str(PRETRAINED / "ppo_TetherDeploy-v0"), "--generations", "1", "--popsize", "4",
                "--missions", "1", "--paper-starts", "0", "--validation-missions", "1", "--no-evaluate", "--storage", url,
                "--out", "{out}"]
    else:
        argv = [*(TUNE if kind == "tune" else SUB["tune-law"]), *QUICK_TUNE, "--storage", url, "--out", "{out}"]
    return Case("storage", f"{kind} {url[:70]!r}", argv, files)


FAMILIES: dict[str, Callable[[random.Random], Case]] = {
    "rundir": _rundir_cases, "numbers": _numbers_cases, "paths": _paths_cases, "kwargs": _kwargs_cases,
    "storage": _storage_cases,
}


def generate(n: int, seed: int, families: list[str] | None = None) -> list[Case]:
    """``n`` cases, round-robin over ``families`` (all by default), drawn from ``random.Random(seed)``."""
    fams = list(families or FAMILIES)
    rng = random.Random(seed)
    return [FAMILIES[fams[i % len(fams)]](rng) for i in range(n)]


# ---------------------------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------------------------
def _snapshot(d: Path) -> dict[str, tuple[int, int]]:
    snap = {}
    for dirpath, dirnames, filenames in os.walk(d):
        for f in filenames + [x for x in dirnames if os.path.islink(os.path.join(dirpath, x))]:
            p = os.path.join(dirpath, f)
            try:
                st = os.lstat(p)
            except OSError:
                continue
            snap[p] = (st.st_size, st.st_mtime_ns)
    return snap


def _checkout_changes() -> set[str]:
    try:
        r = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--ignored", "--untracked-files=all"],
                           capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return set()
    return {ln for ln in r.stdout.splitlines()
            if not any(s in ln for s in ("__pycache__", ".pyc", ".pytest_cache", ".egg-info"))}


def _holds_secret(p: Path) -> bool:
    """Whether the regular file ``p`` holds the password (symlinks, e.g. the planted /dev/zero, are not followed)."""
    try:
        if not stat.S_ISREG(os.lstat(p).st_mode):
            return False
        with open(p, "rb") as f:
            while chunk := f.read(1 << 20):
                if SECRET.encode() in chunk:
                    return True
    except OSError:
        pass
    return False


def run_case(case: Case, timeout_s: float = 30.0, keep: bool = False) -> Result:
    tmp = Path(tempfile.mkdtemp(prefix="cli-soak-"))
    try:
        if case.setup is not None:
            case.setup(tmp)
        before = _snapshot(tmp)
        git_before = _checkout_changes()
        env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               "PYTHONDONTWRITEBYTECODE": "1", "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
               "OPENBLAS_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
        t0 = time.perf_counter()
        p = subprocess.Popen(case.command(tmp), cwd=tmp, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             stdin=subprocess.DEVNULL, start_new_session=True)
        hang = False
        try:
            so, se = p.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            hang = True
            os.killpg(p.pid, signal.SIGKILL)
            so, se = p.communicate()
        seconds = time.perf_counter() - t0
        text = so.decode(errors="replace") + "\n" + se.decode(errors="replace")
        out_dir = str(tmp / case.out)
        after = _snapshot(tmp)
        outside = sorted(os.path.relpath(f, tmp) for f, st in after.items()
                         if before.get(f) != st and not (f == out_dir or f.startswith(out_dir + os.sep)))
        outside += [f"checkout: {ln}" for ln in sorted(_checkout_changes() - git_before)]
        secrets = sorted(os.path.relpath(f, tmp) for f in after if _holds_secret(Path(f)))
        secrets += [ln for ln in outside if ln.startswith("checkout: ") and _holds_secret(ROOT / ln.split()[-1])]
        err_lines = se.decode(errors="replace").rstrip("\n").splitlines()
        rc = None if hang else p.returncode
        unclear = bool(rc) and not hang and not (err_lines and ": error: " in err_lines[-1])
        tail = (err_lines[-1] if err_lines else so.decode(errors="replace").strip()[-200:])[:240]
        tb = "Traceback (most recent call last)" in text
        detail = "\n".join(err_lines[-12:]) if tb or hang or outside or secrets else ""
        return Result(case, rc, seconds, tb, hang, outside, secrets, unclear, tail, detail)
    finally:
        if not keep:
            shutil.rmtree(tmp, ignore_errors=True)


def soak(cases: list[Case], timeout_s: float = 30.0, log: Callable[[str], None] | None = None) -> Report:
    rep = Report()
    for i, c in enumerate(cases):
        r = run_case(c, timeout_s)
        rep.results.append(r)
        if log is not None:
            log(f"{i + 1:>4}/{len(cases)} {r.line()}")
    return rep


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=200, help="number of cases (default 200)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the case generator (default 0)")
    ap.add_argument("--timeout-s", type=float, default=30.0, help="a case running longer is a hang (default 30)")
    ap.add_argument("--families", nargs="+", choices=sorted(FAMILIES), default=None, help="case families (default all)")
    ap.add_argument("--quiet", action="store_true", help="print only the flagged cases, the table and the totals")
    args = ap.parse_args(argv)
    if args.cases < 1 or not args.timeout_s > 0:
        ap.error(f"--cases must be >= 1 and --timeout-s > 0, got {args.cases} and {args.timeout_s}")
    t0 = time.perf_counter()
    cases = generate(args.cases, args.seed, args.families)
    rep = soak(cases, args.timeout_s, log=None if args.quiet else lambda m: print(m, flush=True))
    bad = [r for r in rep.results if r.traceback or r.hang or r.outside or r.secrets]
    for r in bad:
        print(r.line())
        print("    " + " ".join(r.case.argv).replace(str(ROOT), "<checkout>"))
        print("\n".join("    | " + ln for ln in r.detail.splitlines()))
    for r in rep.results:
        if r.unclear and r not in bad:
            print(r.line())
    print(rep.table())
    print(f"{rep.summary()}; {time.perf_counter() - t0:.0f} s")
    return 1 if any(rep.totals().values()) else 0


if __name__ == "__main__":
    sys.exit(main())
