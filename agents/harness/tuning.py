"""Hyperparameter search on Optuna: one study in any SQLAlchemy storage, shared by local worker
processes and by workers on other machines.

The engine is written against an objective callable ``objective(trial) -> float`` (picklable, so
that spawned workers can run it), so it works the same for a real training run
(:mod:`agents.harness.hyperparams_opt`), the classical gains (:mod:`agents.tune_classical`), the
output-layer evolution strategy (:mod:`agents.harness.es`, CMA-ES as the study's sampler) and the
millisecond objectives of the tests. An objective with a ``study_done(study, trials) -> bool`` method
ends the study itself (e.g. after an evolution strategy's last generation).

Rules that hold for every worker, on any machine, on the same storage URL and study name:

* ``n_trials`` is the study's total: a worker starts a trial only while fewer than ``n_trials``
  trials are finished (COMPLETE or PRUNED) or running. Asking happens under a lock shared by all
  workers (:class:`StudyLock`), so no two workers race for the last slot, pop the same waiting
  trial or get the same trial number.
* A worker killed with SIGKILL stops sending heartbeats; after ``grace_period_s`` any worker
  marks its trial FAIL, and Optuna's ``RetryHeartbeatStaleTrialCallback`` (formerly ``RetryFailedTrialCallback``) enqueues a copy
  with the same parameters, which the next free worker runs.
* SIGINT/SIGTERM end the current trial cleanly: it is told FAIL (user attr ``interrupted``), its
  parameters are enqueued again for another worker or a rerun, and the worker exits.
* A rerun of the same command resumes the study (``load_if_exists``).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import multiprocessing as mp
import signal
import threading
import time
import traceback
import warnings
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from agents.evaluation.scores import FAIL_EXTRA_MIN, tuning_score
from agents.evaluation.seeds import HPO_SEED_OFFSET
from agents.harness.config import int_ge
from agents.safe_io import redact_url

log = logging.getLogger(__name__)

SAMPLERS = ("tpe", "random", "cmaes")
PRUNERS = ("median", "halving", "none")
DIRECTIONS = ("minimize", "maximize")
#: SQLAlchemy backends Optuna's RDBStorage supports.
BACKENDS = ("sqlite", "postgresql", "mysql")

Objective = Callable[[Any], float]
#: The longest study name (Optuna's storages keep it in a VARCHAR(512)).
MAX_STUDY_NAME = 512


class StorageUnreachable(ConnectionError):
    """The storage URL is well formed but its database does not answer."""


class WorkersLost(RuntimeError):
    """Worker processes were killed (SIGKILL, out of memory) before the study was done; the same
    command resumes it."""


class TrialInterrupted(KeyboardInterrupt):
    """Raised inside the objective when the worker got SIGINT or SIGTERM."""


@dataclass(frozen=True)
class TuneConfig:
    """Settings of one study and its local workers.

    Attributes:
        storage_url: SQLAlchemy URL (``sqlite:///path/study.db``, ``postgresql+psycopg://u@h/db``).
        study_name: name of the study in the storage; the same name resumes it.
        n_trials: the study's total of finished (COMPLETE + PRUNED) trials.
        direction: ``minimize`` or ``maximize``.
        sampler: ``tpe``, ``random`` or ``cmaes``, seeded from ``seed`` and the trial number.
        sampler_options: ``cmaes`` only: ``x0`` (a dict of starting parameters), ``sigma0`` (the
            step size, in the units of the search space mapped onto [0, 1] per parameter),
            and ``popsize`` (None: CMA-ES's own).
        pruner: ``median``, ``halving`` or ``none``.
        n_evaluations: intermediate reports per trial (the objective's business; stored here so
            the pruner's warm-up can be set from it).
        seed: base seed of the sampler (trial ``n`` samples with a seed derived from ``(seed, n)``).
        workers: local worker processes (spawned).
        heartbeat_interval_s: seconds between a running trial's heartbeats.
        grace_period_s: seconds without a heartbeat after which a trial is stale (default 2x the
            interval).
        max_retry: how often a stale trial's parameters are retried.
        n_startup_trials: random trials before TPE and the median pruner act.
        poll_interval_s: how long a worker waits while the last trials run elsewhere.
        connect_timeout_s: database connect timeout.
        max_consecutive_errors: a worker whose objective raises this often in a row stops with
            the error (a broken objective must not spin forever).
        enqueued_only: run only enqueued trials (fixed parameters, e.g. one per seed) and stop when
            none is waiting or running; a parameter set that is already running or done is not run
            again (two machines may both have enqueued it).
    """

    storage_url: str
    study_name: str
    n_trials: int
    direction: str = "minimize"
    sampler: str = "tpe"
    pruner: str = "median"
    n_evaluations: int = 2
    seed: int = 0
    workers: int = 1
    heartbeat_interval_s: int = 30
    grace_period_s: int | None = None
    max_retry: int = 3
    n_startup_trials: int = 5
    poll_interval_s: float = 0.5
    connect_timeout_s: int = 5
    max_consecutive_errors: int = 3
    enqueued_only: bool = False
    sampler_options: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        def need(ok: bool, msg: str) -> None:
            if not ok:
                raise ValueError(msg)

        need(isinstance(self.study_name, str) and self.study_name.strip() != "", f"study_name must be a non-empty string, got {self.study_name!r}")
        need(len(self.study_name) <= MAX_STUDY_NAME, f"study_name must be at most {MAX_STUDY_NAME} characters (a database "
             f"column's width), got {len(self.study_name)}: {self.study_name[:40]!r}...")
        need(isinstance(self.n_trials, int) and self.n_trials >= 1, f"n_trials must be an integer >= 1, got {self.n_trials!r}")
        need(self.direction in DIRECTIONS, f"direction {self.direction!r} is not one of {DIRECTIONS}")
        need(self.sampler in SAMPLERS, f"sampler {self.sampler!r} is not one of {SAMPLERS}")
        need(self.pruner in PRUNERS, f"pruner {self.pruner!r} is not one of {PRUNERS}")
        need(isinstance(self.n_evaluations, int) and self.n_evaluations >= 1, f"n_evaluations must be an integer >= 1, got {self.n_evaluations!r}")
        need(isinstance(self.workers, int) and self.workers >= 1, f"workers must be an integer >= 1, got {self.workers!r}")
        need(isinstance(self.heartbeat_interval_s, int) and self.heartbeat_interval_s >= 1, f"heartbeat_interval_s must be an integer >= 1, got {self.heartbeat_interval_s!r}")
        need(self.grace_period_s is None or (isinstance(self.grace_period_s, int) and self.grace_period_s > self.heartbeat_interval_s),
             f"grace_period_s must be an integer > heartbeat_interval_s ({self.heartbeat_interval_s}), got {self.grace_period_s!r}")
        need(isinstance(self.max_retry, int) and self.max_retry >= 0, f"max_retry must be an integer >= 0, got {self.max_retry!r}")
        need(isinstance(self.n_startup_trials, int) and self.n_startup_trials >= 0, f"n_startup_trials must be an integer >= 0, got {self.n_startup_trials!r}")
        need(self.poll_interval_s > 0, f"poll_interval_s must be > 0, got {self.poll_interval_s!r}")
        need(isinstance(self.connect_timeout_s, int) and self.connect_timeout_s >= 1, f"connect_timeout_s must be an integer >= 1, got {self.connect_timeout_s!r}")
        need(isinstance(self.max_consecutive_errors, int) and self.max_consecutive_errors >= 1, f"max_consecutive_errors must be an integer >= 1, got {self.max_consecutive_errors!r}")
        need(isinstance(self.seed, int), f"seed must be an integer, got {self.seed!r}")
        check_storage_url(self.storage_url)
        opts = dict(self.sampler_options or {})
        need(self.sampler == "cmaes" or not opts, f"sampler_options are for the cmaes sampler, not {self.sampler!r}")
        if self.sampler == "cmaes":
            need(set(opts) <= {"x0", "sigma0", "popsize"}, f"cmaes sampler_options are x0, sigma0 and popsize, got {sorted(opts)}")
            need(isinstance(opts.get("x0"), Mapping) and opts["x0"], "the cmaes sampler needs sampler_options x0 (a dict of parameters)")
            sig = opts.get("sigma0")
            need(isinstance(sig, (int, float)) and not isinstance(sig, bool) and math.isfinite(sig) and sig > 0,
                 f"cmaes sigma0 must be a positive number, got {sig!r}")
            pop = opts.get("popsize")
            need(pop is None or (isinstance(pop, int) and not isinstance(pop, bool) and pop >= 2), f"cmaes popsize must be None or an integer >= 2, got {pop!r}")

    def __repr__(self) -> str:  # the storage URL's password stays out of logs and tracebacks
        fields = ", ".join(f"{k}={redact_url(v) if k == 'storage_url' else v!r}" for k, v in self.__dict__.items())
        return f"TuneConfig({fields})"

    @property
    def grace_s(self) -> int:
        """The effective grace period in seconds."""
        return self.grace_period_s if self.grace_period_s is not None else 2 * self.heartbeat_interval_s


# ---------------------------------------------------------------------------------------------
# Storage and study
# ---------------------------------------------------------------------------------------------
def default_storage_url(out_dir: str | Path) -> str:
    """The default storage: an SQLite file ``study.db`` in ``out_dir`` (embedded, nothing to start)."""
    return f"sqlite:///{(Path(out_dir).resolve() / 'study.db')}"


#: The old name of :func:`redact_url`.
_safe_url = redact_url


def check_storage_url(url: str) -> str:
    """Validate a storage URL without connecting; returns its backend name.

    Raises:
        ValueError: not a SQLAlchemy URL, an unsupported backend, or an in-memory SQLite
            database (other processes cannot share it).
    """
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    if not isinstance(url, str) or not url:
        raise ValueError(f"storage URL must be a non-empty string, got {url!r}")
    try:
        u = make_url(url)
    except ArgumentError:
        raise ValueError(
            f"bad storage URL {redact_url(url)!r}: expected a SQLAlchemy URL such as sqlite:///runs/tune/study.db "
            "or postgresql+psycopg://user@host:5432/db"
        ) from None
    backend = u.get_backend_name()
    if backend not in BACKENDS:
        raise ValueError(f"storage URL {_safe_url(url)!r}: backend {backend!r} is not one of {BACKENDS}")
    if backend == "sqlite" and (u.database in (None, "", ":memory:")):
        raise ValueError(f"storage URL {redact_url(url)!r} is an in-memory SQLite database, which worker processes cannot share; give a file, e.g. sqlite:///study.db")
    return backend


def _retry_callback(max_retry: int) -> Any:
    """Optuna's retry of stale trials (RetryHeartbeatStaleTrialCallback from 4.9 on; before it,
    the same class was called RetryFailedTrialCallback)."""
    import optuna

    cls = getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", None) or optuna.storages.RetryFailedTrialCallback
    return cls(max_retry=max_retry)


def _sqlite_wal(engine: Any) -> None:
    """SQLite in write-ahead-log mode with ``synchronous=NORMAL`` on every connection: a study writes
    one row per parameter of every trial (65 for the ES) and commits each, and a commit that
    waits for the disk each time made the search's bookkeeping cost more than its episodes. A
    killed process loses nothing it committed (only a power cut can drop the last commits), and
    several processes on one machine still share the file."""
    from sqlalchemy import event

    @event.listens_for(engine, "connect")
    def _pragmas(dbapi_conn: Any, _record: Any) -> None:
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    engine.dispose()  # the connections made before the listener close; new ones get the pragmas


def make_storage(cfg: TuneConfig) -> Any:
    """An :class:`optuna.storages.RDBStorage` with heartbeats and retry of stale trials.

    Raises:
        ValueError: a bad URL or a missing database driver.
        StorageUnreachable: the database does not answer within ``cfg.connect_timeout_s``.
    """
    import optuna
    import sqlalchemy.exc
    from sqlalchemy.engine import make_url

    backend = check_storage_url(cfg.storage_url)
    u = make_url(cfg.storage_url)
    if backend == "sqlite":
        db_dir = Path(u.database).expanduser().resolve().parent
        try:
            db_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ValueError(f"storage URL {redact_url(cfg.storage_url)!r}: cannot create its directory {db_dir} "
                             f"({e.strerror or e})") from None
        # Several processes write one file: wait for its lock instead of failing at once.
        engine_kwargs: dict[str, Any] = {"connect_args": {"timeout": 60}}
    elif backend == "postgresql":
        engine_kwargs = {"connect_args": {"connect_timeout": cfg.connect_timeout_s}, "pool_pre_ping": True}
    else:
        engine_kwargs = {"connect_args": {"connect_timeout": cfg.connect_timeout_s}, "pool_pre_ping": True}
    try:
        engine = sqlalchemy.create_engine(cfg.storage_url, **engine_kwargs)
        with engine.connect() as conn:
            # Reachable; the schema may still be created by several workers at once. SQLite opens any
            # file lazily: reading its schema refuses a file that is no database now, in one line.
            if backend == "sqlite":
                conn.exec_driver_sql("SELECT count(*) FROM sqlite_master")
        engine.dispose()
    except (ImportError, sqlalchemy.exc.NoSuchModuleError) as e:
        hint = " (pip install 'psycopg[binary]', or the extra tether-env[tune])" if backend == "postgresql" else ""
        raise ValueError(f"storage URL {_safe_url(cfg.storage_url)!r}: no database driver for it{hint}: {e}") from None
    except sqlalchemy.exc.DBAPIError as e:
        raise StorageUnreachable(
            f"cannot reach the database at {_safe_url(cfg.storage_url)} within {cfg.connect_timeout_s} s: "
            f"{' '.join(redact_url(e.orig if e.orig is not None else e).split())}"
        ) from None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        for attempt in range(8):
            try:
                storage = optuna.storages.RDBStorage(
                    cfg.storage_url,
                    engine_kwargs=engine_kwargs,
                    heartbeat_interval=cfg.heartbeat_interval_s,
                    grace_period=cfg.grace_s,
                    heartbeat_stale_trial_callback=_retry_callback(cfg.max_retry),
                )
                if backend == "sqlite":
                    _sqlite_wal(storage.engine)
                return storage
            except sqlalchemy.exc.DBAPIError:
                # Two workers creating the tables of a new database at once: one loses the race
                # ("table studies already exists", a duplicate key in pg_type); the tables exist
                # a moment later.
                if attempt == 7:
                    raise
                time.sleep(0.1 * (attempt + 1))
    raise AssertionError("unreachable")


def make_sampler(cfg: TuneConfig, trial_number: int = 0) -> Any:
    """TPE or random sampler for the trial numbered ``trial_number``, seeded from
    ``(cfg.seed, trial_number)``.

    Both samplers keep no state but their random generator (TPE rebuilds its model from the
    stored trials), so a fresh sampler per trial, seeded by the trial number, makes the search
    reproducible for a seed and keeps workers on any number of machines from drawing the same
    points. TPE uses the constant liar, so that running trials repel new suggestions.
    """
    import optuna

    if cfg.sampler == "cmaes":
        # CMA-ES keeps its state in the stored trials (it restores the optimizer at each ask), so a
        # fresh sampler per trial continues the one search; its own seed plus the trial number
        # seeds each ask.
        opts = dict(cfg.sampler_options or {})
        with warnings.catch_warnings():  # optuna >= 4.9 deprecates x0/sigma0; they still set CMA-ES's start
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.samplers.CmaEsSampler(x0=dict(opts["x0"]), sigma0=float(opts["sigma0"]), seed=cfg.seed,
                                                popsize=opts.get("popsize"), n_startup_trials=0, warn_independent_sampling=False)
    seed = int(np.random.SeedSequence([cfg.seed, trial_number]).generate_state(1)[0])
    if cfg.sampler == "tpe":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.samplers.TPESampler(seed=seed, n_startup_trials=cfg.n_startup_trials, constant_liar=True)
    return optuna.samplers.RandomSampler(seed=seed)


def make_pruner(cfg: TuneConfig) -> Any:
    """The pruner: median (after the startup trials, never at the first report), successive
    halving, or none."""
    import optuna

    if cfg.pruner == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=cfg.n_startup_trials, n_warmup_steps=max(0, cfg.n_evaluations // 3))
    if cfg.pruner == "halving":
        return optuna.pruners.SuccessiveHalvingPruner()
    return optuna.pruners.NopPruner()


def open_study(cfg: TuneConfig, storage: Any = None) -> Any:
    """Create the study or load it (a rerun resumes it).

    Raises:
        ValueError: the stored study has another direction or several objectives.
    """
    import optuna

    storage = storage if storage is not None else make_storage(cfg)
    study = optuna.create_study(
        storage=storage,
        study_name=cfg.study_name,
        direction=cfg.direction,
        sampler=make_sampler(cfg),
        pruner=make_pruner(cfg),
        load_if_exists=True,
    )
    dirs = [d.name.lower() for d in study.directions]
    if dirs != [cfg.direction]:
        raise ValueError(
            f"study {cfg.study_name!r} in {_safe_url(cfg.storage_url)} exists with direction(s) {dirs}, "
            f"but this run wants to {cfg.direction}; give another --study-name or the study's direction"
        )
    return study


class StudyLock:
    """A lock shared by every worker of a study, on every machine: taken around asking for a trial
    (and around failing stale ones), so that two workers never pop the same waiting trial, get the
    same trial number, or both fail (and so retry twice) one stale trial.

    Optuna's RDB storage leaves these races open: SQLite ignores ``SELECT ... FOR UPDATE``, and
    trial numbers are counted, not locked. SQLite files are local, so a file lock beside the
    database serves; PostgreSQL gets a session advisory lock, MySQL ``GET_LOCK``.
    """

    def __init__(self, cfg: TuneConfig):
        from sqlalchemy.engine import make_url

        self.backend = check_storage_url(cfg.storage_url)
        self.key = zlib.crc32(f"tether-env optuna study {cfg.study_name}".encode()) & 0x7FFFFFFF
        self._cfg = cfg
        self._conn = None
        self._file = None
        if self.backend == "sqlite":
            db = Path(make_url(cfg.storage_url).database).expanduser().resolve()
            self._path = db.with_name(db.name + ".lock")

    def _connection(self) -> Any:
        if self._conn is None:
            import sqlalchemy
            from sqlalchemy.pool import NullPool

            engine = sqlalchemy.create_engine(self._cfg.storage_url, poolclass=NullPool,
                                              connect_args={"connect_timeout": self._cfg.connect_timeout_s})
            self._conn = engine.connect().execution_options(isolation_level="AUTOCOMMIT")
        return self._conn

    def __enter__(self) -> "StudyLock":
        import sqlalchemy

        if self.backend == "sqlite":
            import fcntl

            self._file = open(self._path, "a")
            fcntl.flock(self._file.fileno(), fcntl.LOCK_EX)
        elif self.backend == "postgresql":
            self._connection().execute(sqlalchemy.text("SELECT pg_advisory_lock(:k)"), {"k": self.key})
        else:
            self._connection().execute(sqlalchemy.text("SELECT GET_LOCK(:k, -1)"), {"k": f"tether-{self.key}"})
        return self

    def __exit__(self, *exc: Any) -> None:
        import sqlalchemy

        if self.backend == "sqlite":
            import fcntl

            fcntl.flock(self._file.fileno(), fcntl.LOCK_UN)
            self._file.close()
            self._file = None
        elif self.backend == "postgresql":
            self._connection().execute(sqlalchemy.text("SELECT pg_advisory_unlock(:k)"), {"k": self.key})
        else:
            self._connection().execute(sqlalchemy.text("SELECT RELEASE_LOCK(:k)"), {"k": f"tether-{self.key}"})

    def close(self) -> None:
        """Drop the lock's database connection."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None


@dataclass
class StudyCounts:
    """Trials of a study by state."""

    finished: int
    running: int
    waiting: int
    failed: int


def study_counts(study: Any, trials: Sequence[Any] | None = None) -> StudyCounts:
    """Count the study's trials by state (finished = COMPLETE + PRUNED); ``trials``: a list read
    from it already (one read of a study with running trials costs tens of ms)."""
    from optuna.trial import TrialState

    n = {s: 0 for s in TrialState}
    for t in study.get_trials(deepcopy=False) if trials is None else trials:
        n[t.state] += 1
    return StudyCounts(n[TrialState.COMPLETE] + n[TrialState.PRUNED], n[TrialState.RUNNING], n[TrialState.WAITING], n[TrialState.FAIL])


# ---------------------------------------------------------------------------------------------
# Workers
# ---------------------------------------------------------------------------------------------
class _Signals:
    """SIGINT/SIGTERM: set ``stop``; inside the objective also raise :class:`TrialInterrupted`, so
    that the trial ends at once and the worker, not the signal, writes its final state."""

    def __init__(self) -> None:
        self.stop = False
        self.in_objective = False
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        self.stop = True
        self.signum = signum
        if self.in_objective:
            self.in_objective = False  # a second signal must not interrupt the clean-up
            raise TrialInterrupted(f"signal {signal.Signals(signum).name}")

    def __enter__(self) -> "_Signals":
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def _is_surplus(trials: Sequence[Any], number: int, n_trials: int) -> bool:
    """True if, among the study's ``trials``, the finished ones plus the running ones numbered below
    ``number`` already fill the study: then two workers raced for the last slot and this one lost."""
    from optuna.trial import TrialState

    done = ahead = 0
    for t in trials:
        if t.state in (TrialState.COMPLETE, TrialState.PRUNED):
            done += 1
        elif t.state == TrialState.RUNNING and t.number < number:
            ahead += 1
    return done + ahead >= n_trials


def _is_duplicate(study: Any, number: int, params: Mapping[str, Any]) -> bool:
    """True if a trial numbered below ``number`` with the same fixed parameters is running,
    waiting or finished (then this one is a second copy of it)."""
    from optuna.trial import TrialState

    for t in study.get_trials(deepcopy=False):
        if t.number < number and t.state != TrialState.FAIL:
            if (t.system_attrs.get("fixed_params") or t.params) == dict(params):
                return True
    return False


def enqueue_fixed(study: Any, param_sets: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Enqueue each parameter set that no trial of the study runs, waits for or has finished
    (failed ones are enqueued again). Returns the sets enqueued."""
    from optuna.trial import TrialState

    have = [t.system_attrs.get("fixed_params") or t.params for t in study.get_trials(deepcopy=False) if t.state != TrialState.FAIL]
    added = []
    for p in param_sets:
        if dict(p) not in have:
            study.enqueue_trial(dict(p))
            added.append(dict(p))
    return added


@dataclass
class WorkerReport:
    """What one worker did: the numbers of the trials it finished, and whether it was stopped."""

    worker_index: int
    finished: list[int]
    interrupted: bool


def run_worker(cfg: TuneConfig, objective: Objective, worker_index: int = 0) -> WorkerReport:
    """Run trials of the study until it holds ``cfg.n_trials`` finished trials.

    Safe to run in any number of processes and machines at once on the same storage.
    """
    import optuna
    from optuna.storages._heartbeat import get_heartbeat_thread
    from optuna.trial import TrialState

    storage = make_storage(cfg)
    study = open_study(cfg, storage)
    lock = StudyLock(cfg)
    finished: list[int] = []
    errors = 0
    with _Signals() as sig, warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        # This loop runs the heartbeat thread itself, as Study.optimize does.
        warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used with Study.optimize")
        batch = int(getattr(objective, "batch_size", 1) or 1) if hasattr(objective, "evaluate_batch") else 1
        while not sig.stop:
            if batch > 1:
                stop = _run_batch(cfg, study, storage, lock, objective, batch, sig, finished)
                if stop == "done":
                    break
                if stop == "wait":
                    time.sleep(cfg.poll_interval_s)
                continue
            with lock:
                trial, done, _ = _next_trial(cfg, study, storage, getattr(objective, "study_done", None))
            if done:
                break
            if trial is None:
                time.sleep(cfg.poll_interval_s)  # the last trials run elsewhere; they may still fail
                continue
            state, value = TrialState.FAIL, None
            notes: dict[str, str] = {}
            with get_heartbeat_thread(trial._trial_id, storage):
                try:
                    sig.in_objective = True
                    value = float(objective(trial))
                    sig.in_objective = False
                    if math.isfinite(value):
                        state = TrialState.COMPLETE
                        errors = 0
                    else:
                        notes["error"] = f"objective returned {value}"
                        log.warning("trial %d: objective returned %s; recorded as FAIL", trial.number, value)
                except optuna.TrialPruned:
                    state = TrialState.PRUNED
                    errors = 0
                except TrialInterrupted as e:
                    notes["interrupted"] = str(e)
                    sig.stop = True  # also when the objective caught the signal itself
                except optuna.exceptions.UpdateFinishedTrialError:
                    state = None  # declared stale meanwhile, see _tell
                except Exception as e:  # noqa: BLE001 - recorded in the study, re-raised if it repeats
                    errors += 1
                    notes["error"] = redact_url(repr(e))[:2000]
                    log.error("trial %d failed:\n%s", trial.number, redact_url(traceback.format_exc()))
                    if errors >= cfg.max_consecutive_errors:
                        _tell(study, trial, TrialState.FAIL, None, notes)
                        raise
                finally:
                    sig.in_objective = False
            if state is not None and _tell(study, trial, state, value, notes):
                if "interrupted" in notes and trial.params:
                    # Another worker (or a rerun) runs these parameters again.
                    study.enqueue_trial(trial.params, user_attrs={"retry_of": trial.number})
                if state in (TrialState.COMPLETE, TrialState.PRUNED):
                    finished.append(trial.number)
    lock.close()
    storage.remove_session()
    return WorkerReport(worker_index, finished, sig.stop)


def _run_batch(cfg: TuneConfig, study: Any, storage: Any, lock: "StudyLock", objective: Objective, batch: int,
               sig: "_Signals", finished: list[int]) -> str:
    """Ask up to ``batch`` trials, run them in one ``objective.evaluate_batch(trials)`` call (a
    value per trial, None for a pruned one) under one heartbeat each, and tell them all. Returns
    ``"done"`` (the study is done), ``"wait"`` (nothing to run here now) or ``"ran"``.

    An objective that flies several candidates at once (the ES's population) defines
    ``batch_size`` and ``evaluate_batch``; an error or a signal fails the whole batch (its
    trials are asked again), as one trial's would."""
    import contextlib

    import optuna
    from optuna.storages._heartbeat import get_heartbeat_thread
    from optuna.trial import TrialState

    trials: list = []
    done = False
    with lock:
        ready = getattr(objective, "ready", None)
        if ready is not None:
            optuna.storages.fail_stale_trials(study)
            seen = study.get_trials(deepcopy=False)
            if not ready(study, seen):  # e.g. the rest of a generation runs elsewhere
                study_done = getattr(objective, "study_done", None)
                ended = study_counts(study, seen).running == 0 and study_done is not None and study_done(study, seen)
                return "done" if ended else "wait"
        before = None  # the study's trials before this batch's first ask
        while len(trials) < batch:
            trial, done, seen = _next_trial(cfg, study, storage, getattr(objective, "study_done", None))
            if trial is None:
                break
            before = seen if before is None else before
            trials.append(trial)
            if getattr(objective, "batch_ends", None) is not None and objective.batch_ends(trials, before):
                break  # e.g. the last candidate of a generation: the next ask would update CMA-ES
    if not trials:
        return "done" if done else "wait"
    notes: dict[str, str] = {}
    values: list[float | None] = []
    with contextlib.ExitStack() as stack:
        for t in trials:
            stack.enter_context(get_heartbeat_thread(t._trial_id, storage))
        try:
            sig.in_objective = True
            values = list(objective.evaluate_batch(trials))
        except TrialInterrupted as e:
            notes["interrupted"] = str(e)
            sig.stop = True
        except Exception as e:  # noqa: BLE001 - recorded in the study, then re-raised
            notes["error"] = redact_url(repr(e))[:2000]
            log.error("trials %s failed:\n%s", [t.number for t in trials], redact_url(traceback.format_exc()))
            for t in trials:
                _tell(study, t, TrialState.FAIL, None, notes)
            raise
        finally:
            sig.in_objective = False
    if notes:  # interrupted: every trial of the batch runs again
        for t in trials:
            if _tell(study, t, TrialState.FAIL, None, notes) and t.params:
                study.enqueue_trial(t.params, user_attrs={"retry_of": t.number})
        return "ran"
    if len(values) != len(trials):
        raise RuntimeError(f"evaluate_batch returned {len(values)} values for {len(trials)} trials")
    for t, v in zip(trials, values):
        if v is None:
            state, val, extra = TrialState.PRUNED, None, {}
        elif math.isfinite(v):
            state, val, extra = TrialState.COMPLETE, float(v), {}
        else:
            state, val, extra = TrialState.FAIL, None, {"error": f"objective returned {v}"}
        try:
            if _tell(study, t, state, val, extra) and state in (TrialState.COMPLETE, TrialState.PRUNED):
                finished.append(t.number)
        except optuna.exceptions.UpdateFinishedTrialError:
            pass
    return "ran"


def _next_trial(cfg: TuneConfig, study: Any, storage: Any,
                study_done: Callable[[Any, Sequence[Any]], bool] | None = None) -> tuple[Any, bool, list]:
    """Under the study lock: ``(trial to run or None, study done, the study's trials before the
    ask)``. ``study_done(study, trials)``: an objective's own end of the study (e.g. an evolution
    strategy's last generation), before ``cfg.n_trials``. The study is read once: under the lock
    only finished trials can change meanwhile, which none of the checks below miscounts."""
    import optuna
    from optuna.trial import TrialState

    optuna.storages.fail_stale_trials(study)  # a killed worker's trial -> FAIL -> retried
    trials = study.get_trials(deepcopy=False)
    c = study_counts(study, trials)
    ended = study_done is not None and study_done(study, trials)
    if c.finished >= cfg.n_trials or (ended and c.running == 0):
        return None, True, trials
    if ended:
        return None, False, trials  # the last trials run elsewhere
    if cfg.enqueued_only and c.waiting == 0:
        # Nothing waiting: done unless something still runs (a stale one comes back as WAITING);
        # failed ones stay failed (a rerun enqueues them again).
        return None, c.running == 0, trials
    if not cfg.enqueued_only and c.finished + c.running >= cfg.n_trials:
        return None, False, trials
    # Under the lock the new trial's number is the number of trials so far.
    study.sampler = make_sampler(cfg, len(trials))
    trial = study.ask()
    # With the lock these cannot happen; they guard a storage whose lock is not honoured.
    if cfg.enqueued_only:
        fixed = storage.get_trial(trial._trial_id).system_attrs.get("fixed_params")
        if fixed is None or _is_duplicate(study, trial.number, fixed):
            trial.set_user_attr("surplus", True)
            study.tell(trial, state=TrialState.FAIL)
            return None, False, trials
    elif _is_surplus(trials, trial.number, cfg.n_trials):
        fixed = storage.get_trial(trial._trial_id).system_attrs.get("fixed_params")
        trial.set_user_attr("surplus", True)
        study.tell(trial, state=TrialState.FAIL)
        if fixed:  # a popped retry: give it back
            study.enqueue_trial(fixed, user_attrs=dict(trial.user_attrs, surplus=False))
        return None, False, trials
    return trial, False, trials


def _tell(study: Any, trial: Any, state: Any, value: float | None, notes: Mapping[str, str]) -> bool:
    """Finish ``trial``; False if another worker had already failed it as stale (its heartbeat
    was late by more than the grace period, e.g. on an overloaded machine). Then its retry is
    already enqueued and this result is dropped, so the study stays consistent."""
    import optuna
    from optuna.trial import TrialState

    try:
        for k, v in notes.items():
            trial.set_user_attr(k, v)
        if state == TrialState.COMPLETE:
            study.tell(trial, value)
        else:
            study.tell(trial, state=state)
        return True
    except optuna.exceptions.UpdateFinishedTrialError:
        log.warning("trial %d was failed as stale by another worker (heartbeat later than the grace period); "
                    "its retry runs it again", trial.number)
        return False


def _worker_entry(cfg: TuneConfig, objective: Objective, worker_index: int, queue: Any) -> None:
    """Body of a spawned worker process: run, then report to the parent."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)  # the parent prints the study's progress
    try:
        rep = run_worker(cfg, objective, worker_index)
        queue.put(("ok", worker_index, asdict(rep)))
    except BaseException as e:  # noqa: BLE001 - the parent reports it
        queue.put(("error", worker_index, redact_url(f"{type(e).__name__}: {e}")))
        raise


def run_study(cfg: TuneConfig, objective: Objective) -> tuple[Any, list[WorkerReport]]:
    """Run ``cfg.workers`` workers on the study (in this process if 1, else spawned processes).

    The study is created (or checked) here first, so that a bad URL, an unreachable database
    or a study of the other direction fails before any worker starts.

    Returns:
        ``(study, reports)``; the study as loaded after all workers ended.

    Raises:
        RuntimeError: a worker process failed (its error is in the message).
    """
    study = open_study(cfg)
    if cfg.workers == 1:
        return study, [run_worker(cfg, objective, 0)]
    ctx = mp.get_context("spawn")  # fork would copy the parent's DB connections and threads
    queue = ctx.Queue()
    procs = [ctx.Process(target=_worker_entry, args=(cfg, objective, i, queue), name=f"tune-worker-{i}") for i in range(cfg.workers)]
    forwarded = {"n": 0}

    def forward(signum: int, frame: Any) -> None:
        forwarded["n"] += 1
        for p in procs:
            if p.is_alive() and p.pid is not None:
                try:
                    import os

                    os.kill(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass

    old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)} if threading.current_thread() is threading.main_thread() else {}
    try:
        for p in procs:
            p.start()
        for p in procs:
            p.join()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    reports: list[WorkerReport] = []
    errors: list[str] = []
    while not queue.empty():
        kind, i, payload = queue.get()
        if kind == "ok":
            reports.append(WorkerReport(**payload))
        else:
            errors.append(f"worker {i}: {payload}")
    killed = []
    for p in procs:
        if p.exitcode not in (0, None) and not any(e.startswith(f"worker {procs.index(p)}:") for e in errors):
            if p.exitcode < 0:  # killed by a signal (SIGKILL, the OOM killer): its trial is retried by the others
                killed.append(f"worker {procs.index(p)} was killed by {signal.Signals(-p.exitcode).name}")
            else:
                errors.append(f"worker {procs.index(p)}: exit code {p.exitcode}")
    if errors and not forwarded["n"]:
        raise RuntimeError("tuning worker(s) failed: " + "; ".join(errors))
    study = open_study(cfg)
    if killed and not forwarded["n"]:
        c = study_counts(study)
        done = getattr(objective, "study_done", None)
        if c.finished < cfg.n_trials and not (done is not None and done(study)):
            raise WorkersLost(f"{'; '.join(killed)}, and the study has {c.finished} of its {cfg.n_trials} trials: "
                              "run the same command again to finish it")
        log.warning("%s; the other workers finished the study", "; ".join(killed))
    return study, sorted(reports, key=lambda r: r.worker_index)


# ---------------------------------------------------------------------------------------------
# Outputs
# ---------------------------------------------------------------------------------------------
def write_trials_csv(study: Any, path: str | Path) -> Path:
    """One row per trial: number, state, value, start/end (ISO), duration_s, params, user attrs."""
    trials = study.get_trials(deepcopy=False)
    pnames = sorted({k for t in trials for k in t.params})
    anames = sorted({k for t in trials for k in t.user_attrs if not isinstance(t.user_attrs[k], (list, dict))})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["number", "state", "value", "datetime_start", "datetime_complete", "duration_s", *[f"params_{k}" for k in pnames], *[f"user_attrs_{k}" for k in anames]])
        for t in sorted(trials, key=lambda t: t.number):
            dur = (t.datetime_complete - t.datetime_start).total_seconds() if t.datetime_complete and t.datetime_start else ""
            w.writerow([
                t.number, t.state.name, "" if t.value is None else repr(float(t.value)),
                t.datetime_start.isoformat() if t.datetime_start else "", t.datetime_complete.isoformat() if t.datetime_complete else "",
                dur, *[t.params.get(k, "") for k in pnames],
                *[redact_url(v) if isinstance(v, str) else v for v in (t.user_attrs.get(k, "") for k in anames)],
            ])
    tmp.replace(path)
    return path


def write_plots(study: Any, out_dir: str | Path) -> dict[str, str]:
    """``optimization_history.png`` and ``param_importances.png`` (optuna.visualization.matplotlib).

    Returns ``{file name: "written" | reason it was skipped}``; fewer than 2 completed trials (or
    no parameter that varied) skip the importances, none skip both, without raising.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna
    from optuna.trial import TrialState

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    status: dict[str, str] = {}
    # optuna's matplotlib plots switch the global style to ggplot: keep that to these figures.
    with warnings.catch_warnings(), matplotlib.rc_context():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        warnings.filterwarnings("ignore", message="Target and region quantiles select the same set of trials")
        for name, fn, need in (
            ("optimization_history.png", optuna.visualization.matplotlib.plot_optimization_history, 1),
            ("param_importances.png", optuna.visualization.matplotlib.plot_param_importances, 2),
        ):
            if len(done) < need:
                status[name] = f"skipped: {len(done)} completed trial(s), need {need}"
                continue
            try:
                ax = fn(study)
                fig = ax.figure if hasattr(ax, "figure") else ax.flat[0].figure
                fig.set_size_inches(7, 4.5)
                fig.tight_layout()
                fig.savefig(out / name, dpi=110)
                plt.close(fig)
                status[name] = "written"
            except (ValueError, RuntimeError, ZeroDivisionError) as e:
                # e.g. every completed trial has the same parameters: no importance to compute.
                status[name] = f"skipped: {e}"
                plt.close("all")
    return status


def write_best_config(study: Any, path: str | Path, to_config: Callable[[dict[str, Any]], dict[str, Any]], header: str = "") -> Path | None:
    """Write the best trial's parameters, converted by ``to_config`` to the mapping the
    ``--config`` flag reads, as YAML. Returns None (and writes nothing) without a completed trial."""
    import yaml
    from optuna.trial import TrialState

    if not study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        return None
    best = study.best_trial
    cfg = to_config(dict(best.params))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [
        f"# Best trial of study {study.study_name!r}: trial {best.number}, value {best.value!r} ({study.direction.name.lower()}).",
        *[f"# {h}" for h in header.splitlines() if h],
        "# Retrain it with: python train.py --config <this file>",
    ]
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text("\n".join(lines) + "\n" + yaml.safe_dump(cfg, sort_keys=False))
    tmp.replace(path)
    return path


def write_outputs(study: Any, out_dir: str | Path, to_config: Callable[[dict[str, Any]], dict[str, Any]], header: str = "") -> dict[str, str]:
    """All outputs of a worker: best_hyperparams.yml, trials.csv and the two PNGs."""
    out = Path(out_dir)
    status = {"trials.csv": str(write_trials_csv(study, out / "trials.csv"))}
    best = write_best_config(study, out / "best_hyperparams.yml", to_config, header)
    status["best_hyperparams.yml"] = str(best) if best else "skipped: no completed trial"
    status.update(write_plots(study, out))
    return status


# ---------------------------------------------------------------------------------------------
# The training objective of train.py --optimize
# ---------------------------------------------------------------------------------------------


def tuning_scenarios(env_id: str, n_episodes: int, seed: int, eval_seed: int, eval_episodes: int,
                     env_kwargs: Mapping[str, Any] | None = None) -> list[dict]:
    """``n_episodes`` randomized starts reset with seeds ``seed, seed + 1, ...``, disjoint from the
    final comparison's (``eval_seed .. eval_seed + eval_episodes - 1``; its paper case is left out
    too, so no scenario of the comparison is tuned on).

    Raises:
        ValueError: the seeds overlap the comparison's, or ``n_episodes < 1``.
    """
    from agents.evaluation.sets import scenario_set

    if isinstance(n_episodes, bool) or not isinstance(n_episodes, int) or n_episodes < 1:
        raise ValueError(f"tuning episodes must be an integer >= 1, got {n_episodes!r}")
    tune = set(range(seed, seed + n_episodes))
    comp = set(range(eval_seed, eval_seed + eval_episodes))
    if tune & comp:
        raise ValueError(f"tuning seeds {seed}..{seed + n_episodes - 1} overlap the comparison's {eval_seed}..{eval_seed + eval_episodes - 1}")
    # Episode 0 of scenario_set is the paper's exact case, also in the comparison: drop it.
    return scenario_set(env_id, n_episodes + 1, seed=seed - 1, env_kwargs=env_kwargs)[1:]


class _ChoiceProbe:
    """Stands in for an Optuna trial to read a search space: records every categorical
    parameter's choices (and returns the first); numeric parameters return their lower bound."""

    def __init__(self) -> None:
        self.choices: dict[str, list[Any]] = {}

    def suggest_categorical(self, name: str, choices: Any) -> Any:
        self.choices[name] = list(choices)
        return self.choices[name][0]

    def suggest_float(self, name: str, low: float, high: float, **kw: Any) -> float:
        return low

    def suggest_int(self, name: str, low: int, high: int, **kw: Any) -> int:
        return low


class TrainingObjective:
    """Train ``base`` with one trial's hyperparameters and score it with :func:`tuning_score` on
    the tuning scenario set (the comparison env kwargs, seeds disjoint from the comparison's).

    ``n_evaluations`` evaluations per trial, evenly spread over the trial's timesteps; all but
    the last are reported early for the pruner, which may stop the trial (PRUNED). A trial's run
    dir is ``out/trials/trial_<number>`` (model, config, episodes.csv).

    Args:
        base: the resolved run config (its ``timesteps`` are per trial).
        out: the worker's --out.
        n_evaluations: evaluations per trial (>= 1).
        tune_episodes: episodes of the tuning scenario set.
        action_map: also tune the action map's scale.
    """

    def __init__(self, base: Any, out: str | Path, n_evaluations: int = 2, tune_episodes: int = 5, action_map: bool = False):
        if n_evaluations < 1:
            raise ValueError(f"n_evaluations must be >= 1, got {n_evaluations}")
        self.base = base.replace(progress=False, plots=False)
        self.out = Path(out)
        self.n_evaluations = int(n_evaluations)
        self.action_map = bool(action_map)
        self.scenarios = tuning_scenarios(base.env_id, tune_episodes, base.eval_seed + HPO_SEED_OFFSET,
                                          base.eval_seed, base.eval_episodes, base.eval_env_kwargs)

    def min_timesteps(self) -> tuple[int, int]:
        """``(steps, largest n_steps)``: the smallest per-trial budget [env steps] the search space
        can honour, one rollout of its largest ``n_steps`` times ``n_envs``. An on-policy trial
        trains whole rollouts, at least one (so a smaller budget would be exceeded, by up to
        that rollout), and from there the budget rounded up to whole rollouts, as plain training
        does; ``(0, 0)`` for a space without ``n_steps`` (off-policy algorithms)."""
        from agents.harness import hyperparams_opt as hpo

        probe = _ChoiceProbe()
        hpo.sample(self.base.algo, probe, self.base_flat(), self.action_map)
        n_steps = max((int(v) for v in probe.choices.get("n_steps", [])), default=0)
        return n_steps * int(self.base.n_envs), n_steps

    def base_flat(self) -> dict[str, Any]:
        """The base config as a flat zoo entry (what --config reads for one env id)."""
        c = self.base
        d: dict[str, Any] = {"n_timesteps": c.timesteps, "n_envs": c.n_envs, "policy": c.policy, "normalize": c.normalize,
                             **c.action_map.as_flat(), **c.hyperparams,
                             "env_kwargs": c.env_kwargs, "eval_env_kwargs": c.eval_env_kwargs,
                             "checkpoint_freq": c.checkpoint_freq, "eval_episodes": c.eval_episodes}
        if c.action_noise_std:
            d["action_noise_std"] = c.action_noise_std
        return d

    def to_config(self, raw: Mapping[str, Any]) -> dict[str, Any]:
        """Raw trial parameters -> the ``--config`` YAML mapping ``{env_id: flat settings}``."""
        from agents.harness import hyperparams_opt as hpo

        return hpo.best_config(self.base.algo, self.base.env_id, self.base_flat(), raw)

    def trial_config(self, raw: Mapping[str, Any]) -> Any:
        """The RunConfig of a trial (UsageError if SB3's checks reject the combination)."""
        from agents.harness import hyperparams_opt as hpo
        from agents.harness.config import apply_overrides

        return apply_overrides(self.base, hpo.to_hyperparams(self.base.algo, raw, self.base_flat()))

    def score(self, exp: Any) -> tuple[float, list[dict]]:
        """The trained policy's tuning score and episodes."""
        from agents.evaluation.rollout import make_eval_env, run_scenarios

        kw = self.base.eval_env_kwargs
        env = make_eval_env(self.base.env_id, kw)
        max_time = float(env.unwrapped.params.max_time_min)
        env.close()
        eps = run_scenarios(exp.learned_policy(kw), self.base.env_id, kw, self.scenarios, record_history=False).episodes
        return tuning_score(eps, max_time), eps

    def __call__(self, trial: Any) -> float:
        import optuna
        from stable_baselines3.common.callbacks import BaseCallback

        from agents.harness import hyperparams_opt as hpo
        from agents.harness.config import UsageError
        from agents.harness.experiment import Experiment

        cpu0 = time.process_time()
        raw = hpo.sample(self.base.algo, trial, self.base_flat(), self.action_map)
        try:
            cfg = self.trial_config(raw)
        except (UsageError, ValueError) as e:
            trial.set_user_attr("rejected", str(e)[:2000])
            raise optuna.TrialPruned(f"rejected: {e}") from None
        out = self.out / "trials" / f"trial_{trial.number:04d}"
        exp = Experiment(cfg, out)
        objective = self
        every = max(1, cfg.timesteps // self.n_evaluations)
        state = {"pruned": False, "step": 0}

        class Report(BaseCallback):
            def _on_step(self) -> bool:
                if state["step"] < objective.n_evaluations - 1 and self.num_timesteps >= (state["step"] + 1) * every:
                    value, _ = objective.score(exp)
                    trial.report(value, state["step"])
                    state["step"] += 1
                    if trial.should_prune():
                        state["pruned"] = True
                        return False  # stop learning; the trial is PRUNED below
                return True

        try:
            summary = exp.train(extra_callbacks=[Report()])
            if summary.get("interrupted"):
                # Experiment turned SIGINT/SIGTERM into a saved, shortened run: not a result.
                raise TrialInterrupted("signal during training")
            if state["pruned"]:
                raise optuna.TrialPruned(f"pruned at evaluation {state['step']}")
            value, eps = self.score(exp)
        finally:
            exp.close()
        trial.report(value, self.n_evaluations - 1)
        trial.set_user_attr("success_rate", float(np.mean([e["success"] for e in eps])))
        trial.set_user_attr("mean_mission_time_min", float(np.mean([e["mission_time_min"] for e in eps])))
        trial.set_user_attr("num_timesteps", int(summary["num_timesteps"]))  # whole rollouts: >= cfg.timesteps
        trial.set_user_attr("run_dir", str(out))
        trial.set_user_attr("cpu_s", round(time.process_time() - cpu0, 3))  # this process's CPU time
        return value


# ---------------------------------------------------------------------------------------------
# Command line (agents/harness/cli.py hands over here)
# ---------------------------------------------------------------------------------------------
def add_arguments(ap: Any) -> None:
    """The --optimize and multi-seed flags of train.py."""

    g = ap.add_argument_group(
        "hyperparameter search and multi-seed runs (Optuna, in the train extra; PostgreSQL needs the tune extra)",
        "--optimize runs a study of --n-trials trials in total, shared by every worker on --storage; "
        "several --seed with --workers > 1 or --storage run the seeds as trials of one study, each once.",
    )
    g.add_argument("--optimize", action="store_true", help="tune hyperparameters (search spaces: agents/harness/hyperparams_opt.py); --timesteps is per trial, "
                   "at least one rollout of the space's largest n_steps x --n-envs for ppo/a2c")
    g.add_argument("--n-trials", type=int_ge(1), default=20, help="the study's total of finished trials, over all workers and machines (default 20)")
    g.add_argument("--storage", default=None, metavar="URL", help="SQLAlchemy URL of the study, e.g. postgresql+psycopg://user@host/db (default: sqlite in --out)")
    g.add_argument("--study-name", default=None, help="study name (default <algo>_<env>, or <algo>_<env>_seeds); the same name resumes it")
    g.add_argument("--workers", type=int_ge(1), default=1, help="local worker processes on the study (default 1)")
    g.add_argument("--sampler", choices=SAMPLERS, default="tpe", help="tpe (seeded from --seed) or random (default tpe)")
    g.add_argument("--pruner", choices=PRUNERS, default="median", help="pruner of the intermediate evaluations (default median)")
    g.add_argument("--n-evaluations", type=int_ge(1), default=2, help="evaluations per trial on the tuning scenario set, the last one is the score (default 2)")
    g.add_argument("--tune-episodes", type=int_ge(1), default=5, help="episodes of the tuning scenario set (seeds disjoint from the comparison's; default 5)")
    g.add_argument("--tune-action-map", action="store_true", help="also tune the action map's residual_scale / equilibrium_scale")
    g.add_argument("--heartbeat-interval", type=int_ge(1), default=30, help="seconds between a trial's heartbeats; a worker silent for twice as long is failed and its trial retried (default 30)")


def uses_study(args: Any, plan: Any) -> bool:
    """True if this run goes through a study: --optimize, or several seeds on workers/--storage.

    Raises:
        ValueError: tuning flags that do not apply to this run.
    """
    seeds = len(plan.configs) > 1
    if args.optimize:
        if plan.mode != "train":
            raise ValueError("--optimize trains new runs; it does not combine with --evaluate or --resume")
        if seeds:
            raise ValueError(f"--optimize takes a single --seed (it seeds the sampler and every trial's training), got {[c.seed for c in plan.configs]}")
        return True
    if seeds and (args.workers > 1 or args.storage is not None):
        if plan.mode != "train":
            raise ValueError("several seeds on workers/--storage train new runs; not with --evaluate or --resume")
        return True
    if args.storage is not None or args.workers > 1:
        raise ValueError("--storage and --workers apply to --optimize or to several --seed values")
    return False


def optimize_main(args: Any, plan: Any) -> int:
    """``train.py --optimize``: run the study with --workers local workers, write the outputs."""
    cfg0, out = plan.configs[0], Path(plan.outs[0])
    objective = TrainingObjective(cfg0, out, args.n_evaluations, args.tune_episodes, args.tune_action_map)
    need, n_steps = objective.min_timesteps()
    if cfg0.timesteps < need:
        raise ValueError(f"--timesteps {cfg0.timesteps} is less than one {cfg0.algo} rollout of the search space "
                         f"(n_steps up to {n_steps} x {cfg0.n_envs} envs), which every such trial would train: "
                         f"give --timesteps >= {need}, or fewer --n-envs")
    tc = TuneConfig(
        storage_url=args.storage or default_storage_url(out),
        study_name=args.study_name or f"{cfg0.algo}_{cfg0.env_id}",
        n_trials=args.n_trials, direction="minimize", sampler=args.sampler, pruner=args.pruner,
        n_evaluations=args.n_evaluations, seed=cfg0.seed, workers=args.workers,
        heartbeat_interval_s=args.heartbeat_interval,
    )
    out.mkdir(parents=True, exist_ok=True)
    print(f"[train.py] optimize {cfg0.algo} on {cfg0.env_id}: study {tc.study_name!r} on {_safe_url(tc.storage_url)}, "
          f"{tc.n_trials} trials in total, {tc.workers} local worker(s), {cfg0.timesteps} timesteps per trial; "
          f"objective: success-weighted mission time [min] on {len(objective.scenarios)} tuning episodes "
          f"(seeds {objective.scenarios[0]['seed']}..{objective.scenarios[-1]['seed']}; a failure counts "
          f"max_time_min + {FAIL_EXTRA_MIN:g}), minimized", flush=True)
    study, reports = run_study(tc, objective)
    try:
        trained = study.best_trial.user_attrs.get("num_timesteps")
    except ValueError:  # no completed trial
        trained = None
    rounded = f" (the best trial trained {trained}: whole rollouts)" if trained not in (None, cfg0.timesteps) else ""
    header = (f"Objective: success-weighted mission time [min] on the tuning scenarios (seeds from "
              f"{objective.scenarios[0]['seed']}), {cfg0.timesteps} timesteps per trial{rounded}; n_timesteps "
              "below is that budget.")
    status = write_outputs(study, out, objective.to_config, header)
    c = study_counts(study)
    print(f"[train.py] study {tc.study_name!r}: {c.finished} finished trials ({c.failed} failed, {c.running} running); "
          f"this machine ran {sum(len(r.finished) for r in reports)}", flush=True)
    if "skipped" not in status["best_hyperparams.yml"]:
        print(f"[train.py] best trial {study.best_trial.number}: {study.best_value:.2f} min; "
              f"retrain with: python train.py --config {status['best_hyperparams.yml']}", flush=True)
    for k, v in status.items():
        print(f"[train.py]   {k}: {v}", flush=True)
    return 130 if any(r.interrupted for r in reports) else 0


# ---------------------------------------------------------------------------------------------
# The command lines of the other engines (classical gains, evolution strategy)
# ---------------------------------------------------------------------------------------------
def add_study_arguments(ap: Any) -> None:
    """``--storage``, ``--study-name``, ``--workers`` and ``--heartbeat-interval``: the study flags
    that every search command shares (the study resumes when the same command runs again)."""
    ap.add_argument("--storage", default=None, metavar="URL",
                    help="SQLAlchemy URL of the study, e.g. postgresql+psycopg://user@host/db, shared by workers on "
                         "several machines (default: sqlite in --out)")
    ap.add_argument("--study-name", default=None, help="study name (default: from the settings); the same name resumes it")
    ap.add_argument("--workers", type=int_ge(1), default=1, help="local worker processes on the study (default 1)")
    ap.add_argument("--heartbeat-interval", type=int_ge(1), default=30,
                    help="seconds between a trial's heartbeats; a worker silent for twice as long is failed and its "
                         "trial retried (default 30)")


def study_config(args: Any, out: Path, default_name: str, **fields: Any) -> TuneConfig:
    """The :class:`TuneConfig` of a search command from its :func:`add_study_arguments` flags;
    ValueError naming a bad storage URL or setting."""
    return TuneConfig(storage_url=args.storage or default_storage_url(out), study_name=args.study_name or default_name,
                      workers=args.workers, heartbeat_interval_s=args.heartbeat_interval, **fields)


def check_resume(study: Any, settings: Mapping[str, Any]) -> None:
    """Record a search's settings in a new study; in a resumed one, ValueError naming each setting
    that differs from the run's own (the study's trials were scored under them)."""
    saved = study.user_attrs.get("settings")
    plain = json.loads(json.dumps(dict(settings), default=str))
    if saved is None:
        study.set_user_attr("settings", plain)
        return
    diff = {k: (saved.get(k), v) for k, v in plain.items() if saved.get(k) != v}
    if diff:
        raise ValueError(f"study {study.study_name!r} ran with other settings (its value, this run's): {diff}; "
                         "repeat the run's own settings to resume it, or give another --out or --study-name")
