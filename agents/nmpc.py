"""A receding-horizon (NMPC) reference controller on :mod:`agents.optimal`'s transcription.

A shrinking-horizon, deadline-tightening controller of one exact start:

* at the episode's start it flies the tuned rate-tracking law from the start
  (:func:`agents.optimal.fly_law`): its actions are the first plan and its mission time the first
  deadline;
* every ``resolve_every`` control intervals it re-solves, from the exact current state, the
  feasibility NLP of :func:`agents.optimal.solve_horizon` with a deadline some intervals (the
  tightening step) shorter than the plan's remaining time, warm-started from the plan's remaining part
  time-compressed to that deadline (:func:`agents.optimal.resample_guess`), IPOPT capped at
  ``max_iter`` iterations per NLP;
* it adopts the new plan only if IPOPT converged and the actions flown so far followed by the new
  plan fly, on a fresh env from the start, to a success with every constraint margin >= 0;
  otherwise it keeps its plan, which stays feasible because the env is deterministic;
* the tightening step starts at ``tighten`` intervals and is multiplied by ``growth`` after each
  adopted plan and divided by it (down to one interval) after each refused one, and is at most
  half the plan's remaining approach (its time less the hold): with a fixed step
  the planned time falls by only ``tighten`` intervals per re-solve, and the state commits to a
  slow approach before the deadline gets near the optimum (retrieval 5 -> 1 km at a 1-min
  interval: 56 min with a fixed 2-interval step every 3 intervals, the optimum 33 min), and a
  step that cannot fall below its first value stops short of the optimum (the deploy paper case:
  37.2 min with steps of at least 10 intervals, the optimum 36.7 min);
* a re-solve step is a short line search of up to ``max_tries`` NLPs from the same state, each
  after the last with the step grown (adopted) or shrunk (refused): the early states leave the most
  room, and a step changed only ``resolve_every`` intervals later meets a state committed to the
  plan (the deploy paper case: with one NLP per re-solve step every 20 intervals it kept 37.2 min
  from step 20 on, every later deadline, down to one interval shorter, infeasible);
* between re-solves it applies its plan's actions.

The exact state: the controller is an episode runner over a ``gym.make`` env of its own, and the
state it re-solves from is the env's own internal state (``env.unwrapped.state``, nondimensional),
not one reconstructed from the observation. The NLP's start is that state as reached by replaying
the actions flown so far from the start on a fresh env (``solve_horizon(prefix=...)``); after every
step the running env's state is checked to be, bit for bit, the state the adopted plan's flight
reached (a RuntimeError otherwise), so the plan's feasibility check is the flight that happens.

Every re-solve's wall time (s, the guess, IPOPT and the flown checks) is recorded, so that the
compute per control step can be reported. The controller uses the env's full state: it is a
reference (how close a state-feedback re-planner gets to the bound at what compute), not a policy
of the observation.

Needs the ``optimal`` extra (``casadi``, IPOPT bundled).
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from agents import optimal
from agents.loading import NMPC_ALGO, NMPC_MODEL_FILE
from agents.optimal import THETA_MAX_DEG, FlownOutcome, MissionStart

__all__ = ["NMPCFlight", "NMPCSolve", "NMPCController", "NMPCPolicy", "fly_nmpc", "NMPC_ALGO", "NMPC_MODEL_FILE"]

#: Version of that file's format.
NMPC_FILE_VERSION = 1
#: The most bytes an NMPC file may have (a retrieval flight is ~40 KB of actions).
MAX_NMPC_BYTES = 64 << 20


@dataclass(frozen=True)
class NMPCSolve:
    """One re-solve: at control step ``step`` (intervals flown), the deadline ``N`` (intervals from
    that step) tried, IPOPT's status and iterations, whether the plan was adopted, its wall time
    (s) and, if adopted, the planned mission time (min)."""

    step: int
    N: int
    status: str
    iterations: int
    adopted: bool
    seconds: float
    planned_t_min: float | None


@dataclass
class NMPCFlight:
    """The NMPC's episode from one start.

    ``actions`` (K,) in [-1, 1], ``states`` (6, K+1) nondimensional, ``t_end_min`` the env's time
    (min) at the end, ``reason`` the env's termination reason; ``law_t_min`` / ``law_success``: the
    tuned law's own flight from the start (the first plan); ``solves``: every re-solve in order;
    ``law_seconds``: the wall time (s) of the law's flight; ``flown``: the actions replayed on a
    fresh env (:func:`agents.optimal.fly_schedule`), with the per-step constraint margins.
    """

    env_id: str
    start: MissionStart
    success: bool
    reason: str
    steps: int
    t_end_min: float
    actions: np.ndarray
    states: np.ndarray
    law_success: bool
    law_t_min: float
    law_seconds: float
    solves: list[NMPCSolve]
    flown: FlownOutcome
    settings: dict = field(default_factory=dict)

    @property
    def solve_seconds(self) -> float:
        """Total wall time (s) of the re-solves."""
        return float(sum(s.seconds for s in self.solves))

    @property
    def seconds_per_solve(self) -> float:
        """Mean wall time (s) of one re-solve (NaN without one)."""
        return self.solve_seconds / len(self.solves) if self.solves else math.nan

    @property
    def seconds_per_step(self) -> float:
        """Wall time (s) per control step: the law's flight and every re-solve over the steps flown."""
        return (self.law_seconds + self.solve_seconds) / max(1, self.steps)

    def summary(self) -> dict:
        return {"env_id": self.env_id, "key": self.start.key(), "success": self.success, "reason": self.reason,
                "steps": self.steps, "t_end_min": self.t_end_min, "law_success": self.law_success,
                "law_t_min": self.law_t_min, "n_solves": len(self.solves),
                "n_adopted": sum(s.adopted for s in self.solves), "seconds_per_solve": self.seconds_per_solve,
                "seconds_per_step": self.seconds_per_step, "min_margin": self.flown.min_margin,
                "settings": self.settings}


def _int_arg(name: str, v: object, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    return int(v)


class NMPCController:
    """The shrinking-horizon, deadline-tightening NMPC (see the module docstring).

    ``resolve_every``: control intervals between re-solves (>= 1; an interval is the env's
    ``control_interval_min``, 0.1 min by default); ``tighten``: the first tightening step, intervals by
    which a re-solve's deadline undercuts the plan's remaining time (>= 1); ``max_iter``: IPOPT iterations per NLP
    (>= 1); ``growth``: the factor (>= 1; 1 is a fixed step) of the tightening step after an
    adopted plan (and its divisor after a refused one); ``max_recounts``: re-solves per NLP while its
    RK4 counts change (>= 0, see :func:`agents.optimal.solve_horizon`); ``max_tries``: NLPs per re-solve
    step (>= 1), each with the step grown or shrunk by the last one's outcome; ``theta_max_deg``: the no-tumbling bound (deg, in (0, 180]).
    """

    def __init__(self, resolve_every: int = 10, tighten: int = 4, max_iter: int = 100, growth: float = 2.0,
                 max_recounts: int = 2, theta_max_deg: float = THETA_MAX_DEG, max_tries: int = 3) -> None:
        self.max_tries = _int_arg("max_tries", max_tries, 1)
        self.resolve_every = _int_arg("resolve_every", resolve_every, 1)
        self.tighten = _int_arg("tighten", tighten, 1)
        self.max_iter = _int_arg("max_iter", max_iter, 1)
        try:
            g = float(growth)
        except (TypeError, ValueError):
            g = math.nan
        if not (math.isfinite(g) and g >= 1.0):
            raise ValueError(f"growth must be a factor >= 1, got {growth!r}")
        self.growth = g
        self.max_recounts = _int_arg("max_recounts", max_recounts, 0)
        try:
            th = float(theta_max_deg)
        except (TypeError, ValueError):
            th = math.nan
        if not (math.isfinite(th) and 0.0 < th <= 180.0):
            raise ValueError(f"theta_max_deg must be an angle in (0, 180] deg, got {theta_max_deg!r}")
        self.theta_max_deg = th

    def settings(self) -> dict:
        return {"resolve_every": self.resolve_every, "tighten": self.tighten, "max_iter": self.max_iter,
                "growth": self.growth, "max_recounts": self.max_recounts, "theta_max_deg": self.theta_max_deg,
                "max_tries": self.max_tries}

    def fly(self, start: MissionStart, log: Callable[[str], None] | None = None) -> NMPCFlight:
        """Run one episode from ``start`` (:func:`agents.optimal.mission_start`) under the NMPC;
        ``log`` (if given) is called with a line per re-solve."""
        if not isinstance(start, MissionStart):
            raise ValueError(f"start must be an agents.optimal.MissionStart, got {type(start).__name__}")
        if start.env_id not in optimal.ENV_IDS:
            raise ValueError(f"start.env_id must be one of {optimal.ENV_IDS}, got {start.env_id!r}")
        t0 = time.perf_counter()
        X_law, A_law, law_info = optimal.fly_law(start)
        law_seconds = time.perf_counter() - t0
        p = start.params
        # The plan: the actions still to fly and the exact env states they reach (from the current one).
        plan_X, plan_A = np.asarray(X_law, dtype=np.float64), np.asarray(A_law, dtype=np.float64)
        solves: list[NMPCSolve] = []
        applied: list[float] = []
        env = optimal._make_env(start.env_id, start.env_kwargs)
        try:
            env.reset(seed=start.seed, options=start.options)
            u = env.unwrapped
            if tuple(u.state) != tuple(start.state):
                raise ValueError(f"the env's start {u.state} is not the given start {start.state}")
            states = [tuple(u.state)]
            info: dict = {"t_min": 0.0, "termination_reason": "", "is_success": False}
            k = 0
            step = float(self.tighten)
            while plan_A.size:
                for _ in range(self.max_tries if k % self.resolve_every == 0 else 0):
                    M = plan_A.size
                    # at most half the remaining approach at once (a warm start from a plan compressed
                    # further rarely converges), and never below the hold (N > hold_steps)
                    cut = min(int(round(step)), max(self.tighten, (M - p.hold_steps) // 2))
                    N = M - cut
                    if N >= M or N <= p.hold_steps:
                        break
                    plan_X, plan_A = self._resolve(start, applied, plan_X, plan_A, N, k, solves)
                    if log is not None:
                        s = solves[-1]
                        log(f"step {k}: deadline {N} intervals: {s.status}, {s.iterations} it, {s.seconds:.1f} s, "
                            f"{'adopted, plan ' + format(s.planned_t_min, '.1f') + ' min' if s.adopted else 'refused'}")
                    if solves[-1].adopted:
                        step *= self.growth
                        continue
                    # shrink from the cut tried (the step may exceed its cap); the same deadline
                    # again from the same state would be refused again (determinism)
                    step = max(1.0, cut / self.growth)
                    if int(round(step)) >= cut:
                        break
                a = float(plan_A[0])
                _, _, term, trunc, info = env.step(np.array([a], dtype=np.float64))  # float64: the exact action
                applied.append(a)
                states.append(tuple(u.state))
                plan_X, plan_A = plan_X[:, 1:], plan_A[1:]
                k += 1
                # Determinism: the running env is where the adopted plan's own flight went.
                if tuple(u.state) != tuple(plan_X[:, 0]):
                    raise RuntimeError(f"step {k}: the env's state {u.state} is not the plan's {tuple(plan_X[:, 0])}")
                if term or trunc:
                    break
        finally:
            env.close()
        acts = np.array(applied, dtype=np.float64)
        flown = optimal.fly_schedule(start.env_id, start, acts, self.theta_max_deg)
        return NMPCFlight(start.env_id, start, bool(info["is_success"]), str(info["termination_reason"]), len(acts),
                          float(info["t_min"]), acts, np.array(states, dtype=np.float64).T, bool(law_info["is_success"]),
                          float(law_info["t_min"]), law_seconds, solves, flown, self.settings())

    def _resolve(self, start: MissionStart, applied: list[float], plan_X: np.ndarray, plan_A: np.ndarray, N: int,
                 k: int, solves: list[NMPCSolve]) -> tuple[np.ndarray, np.ndarray]:
        # One re-solve at step k: the new plan (its flown states from the current state) if adopted,
        # else the current plan unchanged.
        p = start.params
        t0 = time.perf_counter()
        Xg, Ag = optimal.resample_guess(plan_X, plan_A, N, p.hold_steps)
        r = optimal.solve_horizon(start, N, Xg, Ag, guess_name=f"plan_step{k}", theta_max_deg=self.theta_max_deg,
                                  max_iter=self.max_iter, max_recounts=self.max_recounts, prefix=applied)
        # feasible: converged, and prefix + plan flew to a success with every margin >= 0
        adopted = bool(r.feasible)
        if adopted:
            steps = r.flown.steps - len(applied)  # a success before the deadline ends the plan there
            new_X, new_A = r.flown.states[:, len(applied):], r.A[:steps].copy()
            planned = r.flown.t_end_min
        secs = time.perf_counter() - t0
        solves.append(NMPCSolve(k, N, r.status, r.iterations, adopted, secs, planned if adopted else None))
        return (new_X, new_A) if adopted else (plan_X, plan_A)


def fly_nmpc(start: MissionStart, resolve_every: int = 10, tighten: int = 4, max_iter: int = 100, growth: float = 2.0,
             max_recounts: int = 2, theta_max_deg: float = THETA_MAX_DEG, max_tries: int = 3) -> NMPCFlight:
    """One episode from ``start`` under :class:`NMPCController` with these settings."""
    return NMPCController(resolve_every, tighten, max_iter, growth, max_recounts, theta_max_deg, max_tries).fly(start)


class NMPCPolicy:
    """The NMPC as a policy of :func:`agents.evaluation.rollout.run_scenarios` (``train.py
    --evaluate`` of an NMPC run dir).

    The controller re-plans from the env's exact state, which an observation does not hold, so the
    policy flies each episode's start with :class:`NMPCController` before the episodes begin
    (``begin_episodes``: the start of every scenario, :func:`agents.optimal.mission_start`) and then
    replays that flight's actions row by row. The env is deterministic, so the replay is the flight,
    bit for bit; the actions are float64 (``action_dtype``), as the controller stepped them.

    ``flights`` maps a start's key (:meth:`agents.optimal.MissionStart.key`) to ``{"actions": [...],
    "summary": {...}}`` (:meth:`NMPCFlight.summary`); a start already there is not flown again. With
    ``save_to``, the settings and every flight are written there (:data:`NMPC_MODEL_FILE`'s format)
    after each new flight and once the starts are known, atomically, so a killed evaluation keeps
    every flight it finished. ``log`` (if given) gets a line per new flight. ``workers`` processes
    fly the missing starts at once (each flight is single-threaded and deterministic, so the flights
    are those of one process, bit for bit); it is not a setting and is not saved.
    """

    name = NMPC_ALGO
    action_dtype = np.float64

    def __init__(self, env_id: str, controller: NMPCController, flights: Mapping[str, Mapping[str, Any]] | None = None,
                 save_to: str | os.PathLike | None = None, log: Callable[[str], None] | None = None,
                 workers: int = 1) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        if env_id not in optimal.ENV_IDS:
            raise ValueError(f"env_id must be one of {optimal.ENV_IDS}, got {env_id!r}")
        if not isinstance(controller, NMPCController):
            raise ValueError(f"controller must be an NMPCController, got {type(controller).__name__}")
        self.env_id = env_id
        self.controller = controller
        self.flights: dict[str, dict[str, Any]] = {k: {"actions": list(v["actions"]), "summary": dict(v["summary"])}
                                                   for k, v in (flights or {}).items()}
        self.save_to = None if save_to is None else Path(save_to)
        self.log = log
        self.workers = workers
        self._actions: list[np.ndarray] = []
        self._k = np.zeros(0, dtype=np.int64)
        self._rows: np.ndarray | None = None

    @classmethod
    def load(cls, path: str | os.PathLike, save_to: str | os.PathLike | None = None,
             log: Callable[[str], None] | None = None, workers: int = 1) -> "NMPCPolicy":
        """The policy of an NMPC file (``nmpc.json``, or a run dir holding one); ValueError naming the
        file for anything malformed."""
        from agents.safe_io import read_json_limited

        p = Path(path)
        if p.is_dir():
            p = p / NMPC_MODEL_FILE
        if not p.is_file():
            raise ValueError(f"{p} is not a regular file (an NMPC run dir holds {NMPC_MODEL_FILE})")
        d = read_json_limited(p, MAX_NMPC_BYTES)
        if not isinstance(d, dict) or d.get("format") != NMPC_FILE_VERSION:
            raise ValueError(f"{p}: not an NMPC file of format {NMPC_FILE_VERSION} (a JSON object with 'format', "
                             f"'env_id', 'settings' and 'flights')")
        settings, flights = d.get("settings"), d.get("flights")
        if not isinstance(settings, dict) or not isinstance(flights, dict):
            raise ValueError(f"{p}: 'settings' and 'flights' must be JSON objects")
        try:
            ctl = NMPCController(**settings)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{p}: bad settings {settings}: {e}") from None
        for key, f in flights.items():
            acts = f.get("actions") if isinstance(f, dict) else None
            if not isinstance(f, dict) or not isinstance(f.get("summary"), dict) or not isinstance(acts, list) or not acts:
                raise ValueError(f"{p}: flight {key!r} must be an object with a non-empty 'actions' list and a 'summary'")
            a = np.asarray(acts, dtype=object)
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and -1.0 <= x <= 1.0 for x in a):
                raise ValueError(f"{p}: flight {key!r}: every action must be a number in [-1, 1]")
        try:
            return cls(d.get("env_id"), ctl, flights, save_to, log, workers)
        except ValueError as e:
            raise ValueError(f"{p}: {e}") from None

    def to_dict(self) -> dict[str, Any]:
        return {"format": NMPC_FILE_VERSION, "env_id": self.env_id, "settings": self.controller.settings(),
                "flights": self.flights}

    def save(self, path: str | os.PathLike) -> Path:
        """Write :meth:`to_dict` to ``path`` atomically (floats by repr: the actions round-trip exactly)."""
        from tether_env.atomic import write_text_atomic

        write_text_atomic(path, json.dumps(self.to_dict()) + "\n")
        return Path(path)

    def begin_episodes(self, env_id: str, env_kwargs: Mapping[str, Any] | None, scenarios: Sequence[Mapping[str, Any]]) -> None:
        """Know the episodes about to run (env ``i`` reset with ``scenarios[i]``), flying every start
        not yet flown."""
        if env_id != self.env_id:
            raise ValueError(f"this NMPC flies {self.env_id}, not {env_id}")
        kw = {k: v for k, v in (env_kwargs or {}).items() if k != "render_mode"}
        todo: dict[str, tuple[int, MissionStart]] = {}  # key -> (first episode, start) of each start to fly
        keys = []
        for i, sc in enumerate(scenarios):
            st = optimal.mission_start(env_id, seed=int(sc["seed"]), options=sc.get("options"), **kw)
            keys.append(st.key())
            if keys[-1] not in self.flights:
                todo.setdefault(keys[-1], (i, st))
        settings = self.controller.settings()
        jobs = [(settings, st) for _, st in todo.values()]
        if self.workers == 1 or len(jobs) < 2:
            self._keep(map(_fly_start, jobs), todo)
        else:
            import multiprocessing as mp

            # spawn: a fresh interpreter per worker (no forked solver or torch state)
            with mp.get_context("spawn").Pool(min(self.workers, len(jobs)), initializer=_ignore_sigint) as pool:
                self._keep(pool.imap_unordered(_fly_start, jobs), todo)
        if self.save_to is not None:
            self.save(self.save_to)
        acts = [np.asarray(self.flights[key]["actions"], dtype=np.float64) for key in keys]
        self._actions = acts
        self._k = np.zeros(len(acts), dtype=np.int64)
        self._rows = None

    def _keep(self, flown, todo: Mapping[str, tuple[int, MissionStart]]) -> None:
        # Store (and save, and log) each flight as it ends.
        def num(v, fmt):
            return "n/a" if v is None else format(v, fmt)

        for key, flight, wall_s in flown:
            self.flights[key] = flight
            if self.log is not None:
                (i, st), s = todo[key], flight["summary"]
                self.log(f"[nmpc] episode {i} ({st.params.l0_km:g} -> {st.params.lm_km:g} km): {s['reason']} at "
                         f"{num(s['t_end_min'], '.1f')} min (the law {num(s['law_t_min'], '.1f')}), "
                         f"{s['n_adopted']}/{s['n_solves']} plans adopted, {num(s['seconds_per_step'], '.3f')} s a "
                         f"step, {wall_s:.0f} s")
            if self.save_to is not None:
                self.save(self.save_to)

    def set_rows(self, idx: np.ndarray) -> None:
        """The episodes (indices into ``begin_episodes``' scenarios) of the next ``predict``'s rows."""
        self._rows = np.asarray(idx, dtype=np.int64)

    def predict(self, obs: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """``(N, 1)`` float64 actions: each row's episode's next NMPC action (the observation is not
        read: the flight was planned from the exact state)."""
        obs = np.asarray(obs)
        n = 1 if obs.ndim == 1 else obs.shape[0]
        rows = self._rows
        if rows is None or rows.shape != (n,):
            raise RuntimeError("NMPCPolicy.predict needs begin_episodes and then set_rows for its rows "
                               "(it replays flights planned from each episode's exact start)")
        out = np.empty((n, 1), dtype=np.float64)
        for j, i in enumerate(rows):
            k = int(self._k[i])
            if k >= self._actions[i].size:
                raise RuntimeError(f"episode {int(i)} runs past the {self._actions[i].size} actions of its NMPC flight: "
                                   f"the env is not the one the flight was planned on")
            out[j, 0] = self._actions[i][k]
        self._k[rows] += 1
        self._rows = None
        return out, None


def _ignore_sigint() -> None:
    # A flight worker leaves Ctrl-C to the parent, which keeps the finished flights and stops the pool.
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _fly_start(job: tuple[dict[str, Any], MissionStart]) -> tuple[str, dict[str, Any], float]:
    """Fly one start (``(settings, start)``): its key, its flight as :class:`NMPCPolicy` stores it
    and the wall seconds (a worker of ``NMPCPolicy.workers``)."""
    settings, st = job
    t0 = time.perf_counter()
    f = NMPCController(**settings).fly(st)
    summary = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in f.summary().items()}
    return st.key(), {"actions": f.actions.tolist(), "summary": summary}, time.perf_counter() - t0
