"""Run-directory input and output: what a run writes, atomically, and how a checkpoint stays one unit.

A run dir holds ``model.zip``, ``vecnormalize.npz`` (observation statistics, a data file),
``replay_buffer.pkl`` (off-policy), ``config.yaml``, ``command.txt``, ``episodes.csv``,
``train_summary.json``, the comparison and the figures, and ``checkpoint/``.

``checkpoint/`` is written as a unit: the pieces go into a hidden temp dir beside it, which is
then swapped in by two renames (``checkpoint`` -> ``.checkpoint.old``, temp -> ``checkpoint``)
before the old one is removed. Whatever the moment of a kill, either ``checkpoint/`` or
``.checkpoint.old/`` is a complete, consistent checkpoint (:func:`checkpoint_dir` finds it), and
leftover temp dirs are removed by the next save.

Reading a run (``find_run_files``, ``load_policy``) lives with the policy in
:mod:`agents.learned`.

``python -m agents.harness.rundir --convert-pickle runs/x/vecnormalize.pkl`` converts the pickled
statistics of an older run (only for files you made: unpickling can run code).
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import signal
import sys
import tempfile
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import Any, Iterator

from agents.loading import RunFiles, detect_algo, find_run_files, load_model
from agents.obs_stats import LEGACY_NORMALIZER_FILE, NORMALIZER_FILE, ObsNormalizer
from agents.safe_io import check_out_dir, check_out_file, redact_url
from agents.safe_model import SAFE_MODEL_FILE, save_policy_npz
from tether_env.atomic import atomic_write, write_text_atomic

__all__ = [
    "CHECKPOINT",
    "RunFiles",
    "check_out_dir",
    "check_out_file",
    "checkpoint_dir",
    "default_out",
    "find_run_files",
    "save_checkpoint",
    "save_run",
    "write_command",
    "write_text",
]

CHECKPOINT = "checkpoint"
_OLD = ".checkpoint.old"
_TMP_PREFIX = ".checkpoint.tmp-"


def in_main_thread() -> bool:
    """Signal handlers can only be set from the main thread."""
    import threading

    return threading.current_thread() is threading.main_thread()


@contextmanager
def sigterm_as_ctrl_c() -> Iterator[None]:
    """Within this block SIGTERM raises KeyboardInterrupt, so a CLI whose Ctrl-C path saves its work
    (the ES engine, the selector fit) saves on ``kill`` too. Why: a job started with ``cmd &`` from a
    non-interactive shell ignores SIGINT, so SIGTERM is the only polite signal it gets. Main thread
    only (elsewhere a no-op); the old handler is restored on exit."""
    if not in_main_thread():
        yield
        return

    def handle(signum, frame):
        raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")

    old = signal.signal(signal.SIGTERM, handle)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextmanager
def signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM that arrive in the block are raised again as it ends (so they are delayed,
    not lost), so a record that must be written whole is. The handlers are swapped rather than the
    thread's signal mask, because torch's threads would take a masked signal. Main thread only
    (elsewhere a no-op)."""
    if not in_main_thread():
        yield
        return
    pending: list[int] = []
    old = {s: signal.signal(s, lambda signum, frame: pending.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if pending:
            signal.raise_signal(pending[0])


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    write_text_atomic(path, text)


def write_command(out: Path, argv: list[str] | None = None) -> None:
    """``command.txt``: the command line that made the run, with the password of any URL in it
    masked (:func:`agents.safe_io.redact_url`)."""

    args = [sys.executable, *(sys.argv if argv is None else argv)]
    write_text(out / "command.txt", " ".join(shlex.quote(redact_url(a)) for a in args) + "\n")


def _remove_stale_temps(d: Path) -> None:
    # Atomic-write temp files (".model.abc.zip") a SIGKILL left behind; never a run's pieces.
    if not d.is_dir():
        return
    for p in d.iterdir():
        if p.name.startswith(".") and p.is_file() and any(p.name.startswith(f".{s}.") for s in ("model", "policy", "vecnormalize", "replay_buffer", "step", "config", "train_summary", "comparison", "command")):
            p.unlink(missing_ok=True)


def _write_pieces(model: Any, venv: Any, d: Path, with_buffer: bool, safe: bool = True) -> None:
    from stable_baselines3.common.vec_env import VecNormalize

    if isinstance(venv, VecNormalize):
        atomic_write(d / NORMALIZER_FILE, lambda t: ObsNormalizer.from_vecnormalize(venv).save(t))
    if with_buffer and getattr(model, "replay_buffer", None) is not None:
        atomic_write(d / "replay_buffer.pkl", lambda t: model.save_replay_buffer(t))
    # The pickle-free policy (what loading reads; not in a checkpoint, which --resume reads), then
    # model.zip last: a reader that finds it finds its companions of the same save.
    if safe:
        atomic_write(d / SAFE_MODEL_FILE, lambda t: save_policy_npz(model, t))
    atomic_write(d / "model.zip", lambda t: model.save(t))


def save_run(model: Any, venv: Any, out: Path, with_buffer: bool) -> None:
    """``policy.npz``, ``model.zip``, ``vecnormalize.npz`` (if the venv normalizes), ``replay_buffer.pkl``
    (if asked), each atomically."""
    out.mkdir(parents=True, exist_ok=True)
    _remove_stale_temps(out)
    _write_pieces(model, venv, out, with_buffer)


def save_checkpoint(model: Any, venv: Any, out: Path, with_buffer: bool, step: int) -> Path:
    """Write ``out/checkpoint/`` as one unit (model, statistics, buffer and ``step.txt`` of one save)."""
    out.mkdir(parents=True, exist_ok=True)
    for p in out.glob(f"{_TMP_PREFIX}*"):
        shutil.rmtree(p, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=_TMP_PREFIX, dir=out))
    try:
        _write_pieces(model, venv, tmp, with_buffer, safe=False)
        write_text(tmp / "step.txt", f"{int(step)}\n")
        os.chmod(tmp, 0o777 & ~_umask())
        final, old = out / CHECKPOINT, out / _OLD
        if old.exists() and final.is_dir():
            shutil.rmtree(old)  # a previous swap completed; ``final`` is the good one
        if final.exists():
            os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
        _fsync_dir(out)
        return final
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def checkpoint_dir(out: Path) -> Path | None:
    """The complete checkpoint of a run dir: ``checkpoint/``, or ``.checkpoint.old/`` if a kill hit between the renames."""
    for d in (out / CHECKPOINT, out / _OLD):
        if (d / "model.zip").is_file():
            return d
    return None


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def default_out(root: Path, algo: str, env_id: str, seed: int) -> Path:
    """``root/runs/<algo>_<env>_seed<S>_<YYYYmmdd-HHMMSS>`` (suffixed ``_1``, ... if it exists)."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = root / "runs" / f"{algo}_{env_id}_seed{seed}_{stamp}"
    p, i = base, 1
    while p.exists():
        p = base.with_name(f"{base.name}_{i}")
        i += 1
    return p


def convert_pickle(pkl: Path) -> Path:
    """Write ``vecnormalize.npz`` beside a trusted ``vecnormalize.pkl`` and return its path."""
    dst = pkl.with_name(pkl.name.replace(LEGACY_NORMALIZER_FILE, NORMALIZER_FILE)) if pkl.name.endswith(LEGACY_NORMALIZER_FILE) else pkl.with_suffix(".npz")
    stats = ObsNormalizer.from_trusted_pickle(pkl)
    atomic_write(dst, lambda t: stats.save(t))
    return dst


def convert_model(run: Path) -> Path:
    """Write ``policy.npz`` beside a trusted run's ``model.zip`` (it is unpickled) and return its path."""
    z = run / "model.zip" if run.is_dir() else run
    if not z.is_file():
        raise ValueError(f"no model.zip in {run}")
    model = load_model(z, detect_algo(z))
    dst = z.with_name(SAFE_MODEL_FILE)
    atomic_write(dst, lambda t: save_policy_npz(model, t))
    return dst


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m agents.harness.rundir", description="Run-dir tools.")
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--convert-pickle", type=Path, nargs="+", metavar="PKL",
                   help="convert vecnormalize.pkl files you made yourself to vecnormalize.npz (unpickles them)")
    g.add_argument("--convert-model", type=Path, nargs="+", metavar="RUN",
                   help="write policy.npz (no pickle) beside the model.zip of each run dir; needs --trust")
    ap.add_argument("--trust", action="store_true", help="the zips of --convert-model come from a source you trust")
    args = ap.parse_args(argv)
    if args.convert_model and not args.trust:
        ap.error("--convert-model unpickles each model.zip, which can run code; add --trust if you trust their source")
    try:
        for p in args.convert_pickle or []:
            print(f"{p} -> {convert_pickle(p)}")
        for p in args.convert_model or []:
            print(f"{p} -> {convert_model(p)}")
    except ValueError as e:
        ap.exit(2, f"{ap.prog}: error: {e}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
