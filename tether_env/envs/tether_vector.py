"""Batched TetherDeploy-v0 / TetherRetrieve-v0: N tethers advanced by one numpy step.

:class:`TetherBatch` holds the state of N tethers of one task and implements the task's step,
reset and info on the whole batch (the physics and the task stay in the pure ``_batch``
functions of :mod:`tether_env.dynamics` and :mod:`tether_env.envs.core`). Two thin layers use it:
:class:`TetherVectorEnv` (Gymnasium's ``VectorEnv``, ``gymnasium.make_vec``) and
:class:`tether_env.sb3.TetherSB3VecEnv` (Stable-Baselines3's ``VecEnv``).

Env ``i`` of a batch reproduces a single :class:`~tether_env.envs.tether.TetherEnv` (through
``gymnasium.make``) whose generator is seeded like Gymnasium's ``SyncVectorEnv`` seeds its
sub-envs: ``reset(seed=s)`` gives env ``i`` the seed ``s + i``, and each env draws its reset
perturbations from its own generator exactly as ``TetherEnv.reset`` does. Same seeds and same
actions give the same trajectories as N single envs, to rounding (numpy's and :mod:`math`'s
sin/cos may differ in the last bit), through autoresets too.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from tether_env import dynamics
from tether_env.envs import core
from tether_env.envs.core import TERMINATION_REASONS, TaskParams, clip_array, make_params
from tether_env.mission import mission_function_batch, state_to_physical

__all__ = ["TetherBatch", "TetherVectorEnv", "INFO_KEYS"]

#: The info keys of every step, in TetherEnv's order.
INFO_KEYS = (
    "t_min", "l_km", "ldot_km_per_min", "theta_deg", "thetadot_deg_per_min", "phi_deg",
    "phidot_deg_per_min", "tension_N", "mission_function", "is_success", "termination_reason",
    "l0_km", "lm_km", "host_lat_deg", "host_lon_deg", "host_alt_km", "sub_lat_deg", "sub_lon_deg", "sub_alt_km",
)

_REASONS = np.array(TERMINATION_REASONS, dtype=object)
_SUCCESS, _TIME_LIMIT, _NON_FINITE = 1, 6, 5
_TWO_PI = 2.0 * math.pi
_R2D = 180.0 / math.pi


def _remainder_2pi(x: np.ndarray) -> np.ndarray:
    """``math.remainder(x, 2 pi)`` elementwise, exactly: fmod is exact, and so is the one shift
    into [-pi, pi] (Sterbenz). Ties (|r| = pi) keep fmod's sign."""
    r = np.fmod(x, _TWO_PI)
    r = np.where(r > math.pi, r - _TWO_PI, r)
    return np.where(r < -math.pi, r + _TWO_PI, r)


def check_num_envs(num_envs: Any) -> int:
    if isinstance(num_envs, (bool, np.bool_)) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive int, got {num_envs!r}")
    return int(num_envs)


def check_max_episode_steps(max_episode_steps: Any) -> int | None:
    if max_episode_steps is None:
        return None
    if (isinstance(max_episode_steps, (bool, np.bool_)) or not isinstance(max_episode_steps, (int, np.integer))
            or max_episode_steps < 1):
        raise ValueError(f"max_episode_steps must be a positive int or None, got {max_episode_steps!r}")
    return int(max_episode_steps)


def check_actions(actions: Any, num_envs: int) -> np.ndarray:
    """Actions as a float64 ``(N,)`` array clipped to [-1, 1]; ValueError for a non-real type (str,
    bytes, bool, complex), a wrong shape or NaN/inf."""
    try:
        a = np.asarray(actions)
    except (TypeError, ValueError):  # e.g. ragged lists
        a = None
    if a is None or a.dtype.kind not in "fiu":
        raise ValueError(f"actions must be real numbers of shape ({num_envs}, 1) or ({num_envs},), got {actions!r}")
    a = a.astype(np.float64, copy=False)
    if a.shape not in ((num_envs, 1), (num_envs,)):
        raise ValueError(f"actions must have shape ({num_envs}, 1) or ({num_envs},), got {a.shape}")
    a = a.reshape(num_envs)
    bad = ~np.isfinite(a)
    if bad.any():
        idx = np.flatnonzero(bad)
        raise ValueError(f"actions must be finite, got {a[idx[:8]].tolist()} at env indices {idx[:8].tolist()}")
    return clip_array(a, -1.0, 1.0)


class TetherBatch:
    """N tethers of one task: batched state, per-env generators, and the task's step/reset/info.

    Attributes (arrays over the N envs): ``state`` (6, N) nondimensional, ``steps`` control steps
    since reset, ``obs`` (N, OBS_DIM) float32 current (last finite) observation, ``tension_N``,
    ``success``, ``reason`` (index into TERMINATION_REASONS). ``rngs`` holds one
    ``np.random.Generator`` per env.

    Args:
        params: the task.
        num_envs: N.
        max_episode_steps: an extra step limit, as Gymnasium's ``TimeLimit`` applies it to the
            single env (``truncated`` once ``steps >= max_episode_steps``); None for the task's own
            ``max_steps`` only.
    """

    def __init__(self, params: TaskParams, num_envs: int, max_episode_steps: int | None = None):
        self.params = params
        self.num_envs = n = check_num_envs(num_envs)
        self.max_episode_steps = check_max_episode_steps(max_episode_steps)
        space = core.observation_space()
        self._obs_low, self._obs_high = space.low, space.high
        self.state = np.zeros((6, n))
        self.steps = np.zeros(n, dtype=np.int64)
        self.hold = np.zeros(n, dtype=np.int64)
        self.pot = np.zeros(n)
        self.tension_N = np.zeros(n)
        self.success = np.zeros(n, dtype=bool)
        self.reason = np.zeros(n, dtype=np.int64)
        self.obs = np.zeros((n, core.OBS_DIM), dtype=np.float32)
        self.rngs: list[np.random.Generator | None] = [None] * n
        self.seeds: list[int | None] = [None] * n
        self._track = None
        #: Each env's current mission; ``mp`` is what the step path uses: the family's own
        #: TaskParams while every env flies it (scalars, as fast as before), else a MissionBatch.
        own = core.params_for_mission(params, params.l0_km, params.lm_km)
        self.mission_list: list[TaskParams] = [own] * n
        self.mp: TaskParams | core.MissionBatch = own
        #: ``(idx, mp.take(idx))`` of the last step on a subset: kept until the rows or a mission change.
        self._rows_mp: tuple[np.ndarray, core.MissionBatch] | None = None

    # -- seeding and reset ---------------------------------------------------------------------
    def seed_envs(self, idx: Sequence[int], seeds: Sequence[int | None]) -> None:
        """Seed env ``idx[j]`` with ``seeds[j]`` as ``Env.reset(seed=...)`` would; None keeps the
        env's generator (made from fresh entropy if it has none)."""
        for i, s in zip(idx, seeds):
            if s is not None or self.rngs[i] is None:
                self.rngs[i], self.seeds[i] = seeding.np_random(s)

    def reset_envs(self, idx: Sequence[int], ranges: Mapping[str, float] | Sequence[Mapping] | None = None,
                   missions: Mapping[str, float] | Sequence[Mapping | None] | None = None) -> None:
        """Start new episodes for envs ``idx``, each as ``TetherEnv.reset`` does.

        ``ranges``: randomize half-widths (already validated), one dict for all or one per env;
        None for the task's ``randomize``. ``missions``: the ``options["mission"]`` override, one
        dict for all or one per env (None: draw).
        """
        fam = self.params
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        check = ranges is not None or missions is not None
        if ranges is None or isinstance(ranges, Mapping):
            ranges = [fam.randomize if ranges is None else ranges] * idx.size
        if missions is None or isinstance(missions, Mapping):
            missions = [missions] * idx.size
        new: dict[int, TaskParams] = {}
        try:
            for i, rg, ms in zip(idx.tolist(), ranges, missions):
                if self.rngs[i] is None:
                    self.seed_envs([i], [None])
                p = core.resolve_mission(self.rngs[i], fam, ms)
                if check:
                    core.check_start(p, rg)
                new[i] = p
                pert = core.sample_perturbation(self.rngs[i], rg)
                try:
                    s = dynamics.validate_state(p.initial_state(pert), "initial state")
                except ValueError as e:
                    raise ValueError(f"{e} (perturbation {pert}); reduce the randomize ranges") from None
                if core.failure_code(s, p):
                    raise ValueError(f"initial state {s} is outside the failure limits; check l0_km/l_min_km/l_max_km")
                self.state[:, i] = s
                self.pot[i] = core.potential(s, p)
                self.obs[i] = core.observe(s, 0.0, p)
        finally:
            self._set_missions(new)
        self.steps[idx] = 0
        self.hold[idx] = 0
        self.tension_N[idx] = 0.0
        self.success[idx] = False
        self.reason[idx] = 0

    def _set_missions(self, new: Mapping[int, TaskParams]) -> None:
        """Give envs ``i`` the missions ``new[i]``: one update of the batch per reset. ``mp`` stays the
        family's TaskParams until an env flies another mission, then is a MissionBatch."""
        changed = {i: p for i, p in new.items() if p is not self.mission_list[i]}
        if not changed:
            return
        for i, p in changed.items():
            self.mission_list[i] = p
        self._rows_mp = None
        if not isinstance(self.mp, core.MissionBatch):
            self.mp = core.MissionBatch(self.params, self.mission_list)
        else:
            self.mp.assign(list(changed), core.MissionBatch(self.params, list(changed.values())))

    def _params(self, idx: np.ndarray | None):
        """The missions of envs ``idx`` (all if None): ``mp`` or its rows, taken once per set of rows."""
        mp = self.mp
        if idx is None or not isinstance(mp, core.MissionBatch):
            return mp
        last = self._rows_mp
        if last is not None and last[0].shape == np.shape(idx) and np.array_equal(last[0], idx):
            return last[1]
        rows = mp.take(idx)
        self._rows_mp = (np.array(idx, copy=True), rows)
        return rows

    # -- step ----------------------------------------------------------------------------------
    def step(self, a: np.ndarray, idx: np.ndarray | None = None):
        """Advance envs ``idx`` (all if None) by one control interval with clipped actions ``a``.

        Returns ``(reward float64, terminated, truncated)`` for those envs, with TetherEnv's
        reward, termination and failure handling, and Gymnasium ``TimeLimit``'s truncation when
        ``max_episode_steps`` is set. ``obs``, ``state`` and the info fields are updated in place.
        """
        p = self._params(idx)
        sel = slice(None) if idx is None else idx
        old = self.state[:, sel]
        # In float64, as TetherEnv.step maps its action: float32 actions on one mission's scalar
        # params would otherwise map in float32.
        t_hat = core.action_to_tension_hat(np.asarray(a, dtype=np.float64), p)
        self.tension_N[sel] = t_hat * p.newton_per_hat
        n_sub = dynamics.substep_count_batch(old, p.dtau, p.step_rate)
        # Each tether stops at its first substep with |phi| >= phi_max, as in TetherEnv.step.
        new = dynamics.step_hold_batch(old, t_hat, p.dtau, n_sub, p.phi_max_rad, p.step_rate)
        steps = self.steps[sel] + 1
        fail = core.failure_code_batch(new, p)
        ok = fail == 0
        with np.errstate(all="ignore"):
            pot = core.potential_batch(new, p)
            in_box = core.in_box_batch(new, p)
            obs = core.observe_batch(new, steps / p.max_steps, p)
        base = -p.time_cost_per_min * p.control_interval_min
        reward = np.where(ok, base, base - p.failure_penalty)
        hold = np.where(ok & in_box, self.hold[sel] + 1, 0)
        success = ok & (hold >= p.hold_steps)
        reward[success] += p.success_bonus
        terminated = ~ok | success
        # Phi of a terminal state is 0, as in TetherEnv.step (same order of operations).
        pot = np.where(terminated, 0.0, pot)
        reward += pot - self.pot[sel]
        at_limit = steps >= p.max_steps
        reason = np.where(ok, np.where(success, _SUCCESS, np.where(at_limit, _TIME_LIMIT, 0)), fail)
        truncated = ~terminated & at_limit
        if self.max_episode_steps is not None:
            truncated |= steps >= self.max_episode_steps
        if not ok.all():
            nonfinite = fail == _NON_FINITE
            if nonfinite.any():  # keep the last finite state and observation (already in the Box)
                new[:, nonfinite] = old[:, nonfinite]
                obs[nonfinite] = self.obs[sel][nonfinite]
        # As TetherEnv: a failing step, or rates no surviving state reaches, may leave the Box.
        clip_array(obs, self._obs_low, self._obs_high, out=obs)
        self.state[:, sel] = new
        self.obs[sel] = obs
        self.steps[sel] = steps
        self.hold[sel] = hold
        self.pot[sel] = pot
        self.success[sel] = success
        self.reason[sel] = reason
        return reward, terminated, truncated

    # -- info ----------------------------------------------------------------------------------
    def info_arrays(self, idx: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """TetherEnv's info keys as arrays over envs ``idx`` (all if None); reasons as an object array."""
        p = self._params(idx)
        sel = slice(None) if idx is None else idx
        state = self.state[:, sel]
        th, ph = state[2], state[4]
        steps = self.steps[sel]
        l_km, ldot, _, thdot, phi_deg, phidot = state_to_physical(state, p.length_scale_km, p.omega_rad_s)
        info = {
            "t_min": steps * p.control_interval_min,
            "l_km": l_km,
            "ldot_km_per_min": ldot,
            "theta_deg": _remainder_2pi(th) * _R2D,
            "thetadot_deg_per_min": thdot,
            "phi_deg": phi_deg,
            "phidot_deg_per_min": phidot,
            "tension_N": self.tension_N[sel].copy(),
            "mission_function": mission_function_batch(state, p.lam_m, p.gains),
            "is_success": self.success[sel].copy(),
            "termination_reason": _REASONS[self.reason[sel]],
            "l0_km": np.broadcast_to(p.l0_km, steps.shape).astype(np.float64),
            "lm_km": np.broadcast_to(p.lm_km, steps.shape).astype(np.float64),
        }
        info.update(self.track.batch(steps, l_km, th, ph))
        return info

    @property
    def track(self):
        if self._track is None:
            from tether_env.envs.track import HostTrack

            self._track = HostTrack(self.params)
        return self._track


class TetherVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` tethers of TetherDeploy-v0 / TetherRetrieve-v0 stepped together in numpy.

    ``gymnasium.make_vec("TetherDeploy-v0", num_envs=N)`` returns this (the registration's
    ``vector_entry_point``); the task, every keyword argument, the observations, rewards,
    terminations and infos are those of :class:`~tether_env.envs.tether.TetherEnv` (see its
    docstring). Env ``i`` matches ``gymnasium.make(...)`` seeded with ``seed + i``.

    * Autoreset: ``AutoresetMode.NEXT_STEP``. The step after an env's episode ends resets that env
      and returns its reset observation and info, reward 0, ``terminated = truncated = False``;
      its action is ignored.
    * ``reset(seed=s)``: env ``i`` gets ``s + i`` (a list gives one seed per env); ``seed=None``
      keeps each env's generator (fresh entropy the first time). ``options={"randomize": {...}}``
      overrides the widths for this reset only (autoresets use the env's ``randomize``);
      ``options={"mission": {"l0_km": x, "lm_km": y}}`` sets the mission of the envs reset now;
      ``options={"reset_mask": mask}`` resets only the envs where the boolean mask is True.
    * ``step(actions)``: shape ``(N, 1)`` or ``(N,)``; clipped to [-1, 1]; NaN/inf or a wrong
      shape raise ValueError.
    * ``infos``: every TetherEnv info key as an array over the envs with its ``_key`` mask
      (Gymnasium's vector-info format); ``termination_reason`` is an object array of str.
    * ``max_episode_steps``: as Gymnasium's ``TimeLimit`` on the single env (``make_vec`` passes
      the registration's value); None for the task's ``max_time_min`` only.
    * ``render_mode="rgb_array"``: ``render()`` returns a tuple of one frame per env.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str = "deploy",
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        **kwargs: Any,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.params: TaskParams = make_params(scenario, **kwargs)
        self.num_envs = check_num_envs(num_envs)
        self.render_mode = render_mode
        self.max_episode_steps = check_max_episode_steps(max_episode_steps)
        self.batch = TetherBatch(self.params, self.num_envs, self.max_episode_steps)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.single_observation_space = core.observation_space()
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._prev_done = np.zeros(self.num_envs, dtype=bool)
        self._needs_reset = True
        self._renderer = None

    @property
    def tether_params(self) -> TaskParams:
        """The resolved task parameters (what :class:`agents.MissionFunctionPolicy` reads)."""
        return self.params

    @property
    def mission_params(self) -> list[TaskParams]:
        """Each env's current mission (its resolved TaskParams)."""
        return list(self.batch.mission_list)

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
            seeds = [int(seed) + i for i in range(n)]
            super().reset(seed=int(seed))
        elif isinstance(seed, Sequence) and len(seed) == n:
            seeds = list(seed)
        else:
            raise ValueError(f"seed must be None, an int, or a list of {n} ints/None, got {seed!r}")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            idx = np.arange(n)
        else:
            mask = np.asarray(mask)
            if mask.shape != (n,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(f"options['reset_mask'] must be a bool array of shape ({n},) with a True, got {mask!r}")
            if self._needs_reset and not mask.all():  # the others would step from an all-zero state
                raise ValueError(
                    f"the first reset must reset every env: options['reset_mask'] must be all True (or absent) "
                    f"until each env has started an episode, got {mask!r}"
                )
            idx = np.flatnonzero(mask)
        ranges = None
        if "randomize" in options:
            ranges = core.validate_randomize({**self.params.randomize, **options["randomize"]})
        b = self.batch
        b.seed_envs(idx.tolist(), [seeds[i] for i in idx.tolist()])
        b.reset_envs(idx, ranges, options.get("mission"))
        self._prev_done[idx] = False
        self._needs_reset = False
        info = self._vector_info(mask)
        return b.obs.copy(), info

    def step(self, actions):
        if self._needs_reset:
            raise RuntimeError("call reset() before step()")
        n = self.num_envs
        a = check_actions(actions, n)
        b = self.batch
        done = self._prev_done
        if done.any():
            reset_idx = np.flatnonzero(done)
            step_idx = np.flatnonzero(~done)
            b.reset_envs(reset_idx)
            reward = np.zeros(n)
            terminated = np.zeros(n, dtype=bool)
            truncated = np.zeros(n, dtype=bool)
            if step_idx.size:
                reward[step_idx], terminated[step_idx], truncated[step_idx] = b.step(a[step_idx], step_idx)
        else:
            reward, terminated, truncated = b.step(a)
        self._prev_done = terminated | truncated
        return b.obs.copy(), reward, terminated, truncated, self._vector_info()

    def _vector_info(self, mask: np.ndarray | None = None) -> dict[str, np.ndarray]:
        info = self.batch.info_arrays()
        out: dict[str, np.ndarray] = {}
        for k, v in info.items():
            out[k] = v
            out["_" + k] = np.ones(self.num_envs, dtype=bool) if mask is None else mask.copy()
        return out

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to gymnasium.make_vec")
            return None
        from tether_env.render import TetherRenderer

        b = self.batch
        frames = []
        for i in range(self.num_envs):
            if self._renderer is None or self._renderer.params is not b.mission_list[i]:
                if self._renderer is not None:
                    self._renderer.close()
                self._renderer = TetherRenderer(b.mission_list[i], human=False)
            frame = self._renderer.draw(tuple(b.state[:, i]), b.steps[i] * self.params.control_interval_min, b.tension_N[i])
            frames.append(np.array(frame, copy=True))
        return tuple(frames)

    def close_extras(self, **kwargs: Any):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
