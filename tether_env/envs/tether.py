"""TetherDeploy-v0 and TetherRetrieve-v0: one tethered subsatellite, tether tension as the action."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tether_env import dynamics
from tether_env.envs import core
from tether_env.envs.core import TERMINATION_REASONS, TaskParams, make_params
from tether_env.mission import mission_function, state_to_physical

__all__ = ["TetherEnv"]


class TetherEnv(gym.Env):
    r"""Deployment or retrieval of a tethered subsatellite from a main body in circular orbit.

    ## Description

    The 3-D tether model of Fujii, Uchiyama & Kokubun (J. Guidance, Control, and Dynamics,
    1990): a massless tether of length ``l`` joins a subsatellite of mass ``m`` to a main body
    whose centre of mass C flies a circular orbit of radius R0 (6600 km, rate
    Omega = 4.048 deg/min). In the orbital frame (X radially outward, Y along the velocity, Z along
    the orbit normal) the subsatellite is at ``l (cos phi cos Theta, cos phi sin Theta, sin phi)``:
    Theta is the in-plane angle, phi the out-of-plane angle. The agent sets the tether tension; the
    task is to drive the system to the mission state of Eq. (2): ``l = lm``, ``l_dot = 0``,
    ``Theta = Theta_dot = phi = phi_dot = 0``, quickly and without large libration.

    ``TetherDeploy-v0`` is the paper's deployment (Eqs. 8-9): l from 1 km to 100 km, starting with
    l_dot = 15.6 km/min and phi_dot = 286 deg/min. ``TetherRetrieve-v0`` is its retrieval
    (Eqs. 10-11): l from 100 km to 1 km, starting at rest with phi_dot = 5.73e-3 deg/min.
    Retrieval is unstable: the Coriolis force pumps the libration as the tether shortens.

    The dynamics are Eqs. (1a)-(1c) in nondimensional form, integrated by classical RK4 with the
    tension held over each control interval and a substep count sized to the state's fastest
    rate (``tether_env.dynamics.substep_count``), re-planned within the interval when the state
    speeds up more than twofold (``tether_env.dynamics.step_hold``). The host's ground track comes from the
    Markley-Jeletic J2 propagator.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``: the tether tension, mapped affinely,
    ``T = tension_min_N + (a + 1)/2 (tension_max_N - tension_min_N)`` newtons, and held constant
    for ``control_interval_min``. Actions outside [-1, 1] are clipped. A NaN or infinite action,
    or one of the wrong shape, raises ValueError. The default range is [0, max(5 x 3 m Omega^2
    max(l0, lm), m v0^2 / |lm - l0|)]: a tether cannot push; 3 m Omega^2 l is the tension that
    holds a tether of length l at rest on the local vertical (41.6 N for the default 100 kg at
    100 km, so the paper's maximum is 208 N); and the stopping tension ``m v0^2 / |lm - l0|``
    (v0 the initial speed relative to the main body) lets the initial payout always be stopped
    before the overrun limit (75 N in the paper's deployment; 1.6 kN deploying 5 -> 20 km).

    ## Observation Space

    ``Box((11,), float32)`` with loose finite bounds (``tether_env.envs.core.OBS_LOW`` /
    ``OBS_HIGH``), with ``Lambda = l / |l0 - lm|`` and rates per radian of orbit
    (``()' = d/d(Omega t)``):

    | index | value | bound |
    |-------|-------|-------|
    | 0 | ``Lambda / Lambda_ref = l / max(l0, lm)`` | [0, 100] |
    | 1 | ``Lambda - Lambda_m = (l - lm) / |l0 - lm|`` | [-100, 100] |
    | 2 | ``Lambda' = l_dot / (|l0 - lm| Omega)`` | [-1e3, 1e3] |
    | 3, 4 | ``sin Theta``, ``cos Theta`` | [-1, 1] |
    | 5 | ``asinh(Theta')`` | [-50, 50] |
    | 6 | ``phi`` (rad) | [-10, 10]; \|phi\| < phi_max_deg except on a failing step |
    | 7 | ``asinh(phi')`` | [-50, 50] |
    | 8 | ``t / max_time_min`` | [0, 1] |
    | 9 | ``ln(l0 / 1 km)`` of the episode's mission | [ln 1e-3, ln 1e5] |
    | 10 | ``ln(lm / 1 km)`` | [ln 1e-3, ln 1e5] |

    Entries 9-10 tell missions apart and let a law rebuild the mission's parameters from the
    observation alone: ``tether_env.envs.core.mission_params_from_obs(obs, family)`` (one row or a
    batch of rows of different missions) and ``state_from_obs`` (each row with its own mission).
    The construction refuses arguments under which a state that does not fail could leave the
    bounds (the limits against ``|l0 - lm|``, the initial rates with their randomize widths);
    every observation is clipped into the Box, which changes only rates no surviving state reaches
    and the failing step's observation. The rates enter through ``asinh``, which is linear near
    zero and logarithmic beyond, so the deployment's initial ``phi' = 70.7`` shows as 4.95.
    To invert: ``Lambda = o[0] Lambda_ref``, ``Lambda' = o[2]``, ``Theta = atan2(o[3], o[4])``,
    ``Theta' = sinh(o[5])``, ``phi = o[6]``, ``phi' = sinh(o[7])``, ``Lambda_ref = max(l0, lm) /
    |l0 - lm|`` with ``l0 = exp(o[9])``, ``lm = exp(o[10])``.

    ## Rewards

    Potential-based shaping on a bounded form of the mission function, a time cost, and terminal
    terms::

        r_t = Phi(s_{t+1}) - Phi(s_t) - time_cost_per_min * dt_min
              + success_bonus * [success] - failure_penalty * [failure]
        Phi(s) = -ln(1 + M_r(s) / M_tol),   Phi(s) = 0 for a terminal state (success or failure)
        M_r = 1/2 [a1 Lambda'^2 + a2 (Lambda - Lambda_m)^2 + b1 W_cap tanh(W_r / W_cap)],  W_cap = 4
        W_r = Theta'^2 cos^2 phi + phi'^2 + 6 (1 - cos Theta) cos^2 phi + 4 sin^2 phi

    W_r is the libration energy W of Eq. (3) with its ``3 sin^2 Theta`` replaced by
    ``6 (1 - cos Theta)``: the two agree to second order at Theta = 0, but W is zero again for a
    flipped tether (Theta = 180 deg), which is not the mission state, while W_r is largest there.
    So M_r equals the paper's M for small libration. It saturates W_r at the level of a tether
    lying at 90 deg, so that the deployment's initial ``phi'^2 ~ 5000`` (which vanishes by itself
    as the tether grows) cannot swamp the signal: M_r at the start of the deployment is 28.49, where
    M is 2523. M_tol is M_r at the corner of the mission's success box. The potential of a terminal
    state is 0 (for episodic tasks, shaping keeps the optimal policy only then: Ng, Harada &
    Russell 1999), so the sum over an episode is, in closed form::

        terminated:  R = -Phi(s_0) - time_cost_per_min * t_end_min
                         + success_bonus * [success] - failure_penalty * [failure]
        truncated:   R = Phi(s_T) - Phi(s_0) - time_cost_per_min * t_end_min

    Among successful episodes from one start the return ranks by mission time alone (where in the
    box the episode ends does not matter). ``-Phi(s_0)`` is 6.65 for the paper's deployment and
    4.15 for its retrieval. There are no other terms.

    ## Starting State

    The mission, then the initial state. Without a range the mission is ``(l0_km, lm_km)``. With
    ``l0_range_km=(lo, hi)`` and/or ``lm_range_km=(lo, hi)`` (which must not overlap: one
    direction for every mission), reset draws it log-uniformly from ``self.np_random``: exactly
    two draws ``u = np_random.random(2)``, then ``l0 = lo exp(u[0] ln(hi/lo))`` and likewise
    ``lm`` with ``u[1]`` (a length without a range keeps its value). Then the six perturbations
    (below). ``reset(options={"mission": {"l0_km": x, "lm_km": y}})`` sets one episode's mission
    (the draw is still made, so later episodes are unchanged). ``env.unwrapped.mission_params``
    is the current episode's resolved TaskParams; ``tether_env.envs.core.params_for_mission(p,
    l0_km, lm_km)`` gives (cached) that of any mission of the family ``p``. The supported ranges
    are deploying l0 in [0.5, 5] km, lm in [20, 150] km, and retrieving l0 in [20, 150], lm in
    [0.5, 5]. The initial rates are the paper's physical ones (15.6 km/min and 286 deg/min
    deploying; at rest with phi_dot = 5.73e-3 deg/min retrieving) for every mission.

    The mission-dependent values follow the mission (``core.mission_defaults``) unless given
    explicitly, which fixes them for every mission:

    | value | deploying (l0 < lm) | retrieving | paper's case |
    |-------|---------------------|------------|--------------|
    | ``length_tol_km`` | 0.02 lm | 0.5 lm | 2 km / 0.5 km |
    | ``ldot_tol_km_per_min`` | 0.1 lm / (100 km) | 0.1 lm / (1 km) | 0.1 |
    | ``l_min_km`` | 0.1 min(l0, lm) | same | 0.1 km |
    | ``l_max_km`` | 1.5 max(l0, lm) | same | 150 km |
    | ``tension_max_N`` | max(5 x 3 m Omega^2 max(l0, lm), m v0^2 / \|lm - l0\|) | same | 208 N |

    ``angle_tol_deg`` (5), ``hold_min``, ``phi_max_deg`` and ``tension_min_N`` are the family's.

    With ``randomize={key: half_width}`` (keys ``l_km``, ``ldot_km_per_min``, ``theta_deg``,
    ``thetadot_deg_per_min``, ``phi_deg``, ``phidot_deg_per_min``) each is perturbed uniformly in
    ``[-w, w]`` using ``self.np_random``; the default has every width 0, so the paper's case is
    exact. ``reset(options={"randomize": {...}})`` overrides the widths for one episode. Widths
    that could start a mission of the range at or beyond a failure limit (``l0 - w <= l_min_km``,
    ``l0 + w >= l_max_km``, ``|phi0| + w >= phi_max_deg``) or outside the observation bounds are
    refused with a ValueError naming the width and the limit, at construction (or at that reset).

    ## Episode End

    * ``terminated`` with success: the state stays in the box ``|l - lm| <= length_tol_km``,
      ``|l_dot| <= ldot_tol_km_per_min``, ``|Theta|`` (wrapped) and ``|phi| <= angle_tol_deg``
      for ``hold_min`` (5 min) of consecutive steps.
    * ``terminated`` with failure (``failure_penalty``): ``l <= l_min_km`` (collapse),
      ``l >= l_max_km`` (overrun), ``|phi| >= phi_max_deg`` (80 deg), or a non-finite state. The
      observation returned is then the last finite one, so a NaN never reaches the agent.
    * ``truncated`` when ``t >= max_time_min`` (200 min deploying, 300 retrieving), i.e. after
      ``ceil(max_time_min / control_interval_min)`` steps. The registration sets no
      ``max_episode_steps``, so the length follows these kwargs through ``gymnasium.make``,
      ``gymnasium.make_vec`` and ``tether_env.sb3.make_vec_env`` (an explicit
      ``max_episode_steps`` still applies, as Gymnasium's ``TimeLimit``).

    ``info`` on every step: ``t_min``, ``l_km``, ``ldot_km_per_min``, ``theta_deg`` (wrapped to
    [-180, 180)), ``thetadot_deg_per_min``, ``phi_deg``, ``phidot_deg_per_min``, ``tension_N``
    (applied over the last interval; 0 after reset), ``mission_function`` (the paper's M, Eq. 3),
    ``is_success``, ``termination_reason`` (one of ``""``, ``"success"``, ``"collapse"``,
    ``"overrun"``, ``"phi_limit"``, ``"non_finite"``, ``"time_limit"``), ``l0_km`` and ``lm_km``
    (the episode's mission), and the ground points ``host_lat_deg``, ``host_lon_deg``,
    ``host_alt_km``, ``sub_lat_deg``, ``sub_lon_deg``, ``sub_alt_km`` (geodetic WGS-84).

    ## Arguments

    ``gymnasium.make("TetherDeploy-v0", **kwargs)`` (or ``TetherRetrieve-v0``). Every argument
    is validated; a bad value raises ValueError. "scenario" means the paper's value (deploy /
    retrieve); "rule" means it follows the mission (Starting State).

    | argument | unit | default | meaning |
    |----------|------|---------|---------|
    | ``l0_km``, ``lm_km`` | km | scenario (1, 100 / 100, 1) | initial and mission length (must differ; in [0.001, 1e5], which the observation's ln l carries) |
    | ``l0_range_km``, ``lm_range_km`` | km | None | ``(lo, hi)``: draw the mission log-uniformly |
    | ``ldot0_km_per_min`` | km/min | scenario (15.6 / 0) | initial length rate |
    | ``theta0_deg``, ``phi0_deg`` | deg | 0 | initial angles (\|phi0\| < 90) |
    | ``thetadot0_deg_per_min`` | deg/min | 0 | initial in-plane rate |
    | ``phidot0_deg_per_min`` | deg/min | scenario (286 / 5.73e-3) | initial out-of-plane rate |
    | ``a1``, ``a2``, ``b1``, ``k`` | - | (0.6, 50, 1, 40) / (0.6, 10, 3, 20) | mission-function gains (M, M_r, baseline) |
    | ``mass_kg`` | kg | 100 | subsatellite mass |
    | ``r0_km`` | km | 6600 | orbit radius |
    | ``control_interval_min`` | min | 0.1 | tension hold time per step |
    | ``max_time_min`` | min | 200 / 300 | truncation time |
    | ``tension_min_N`` | N | 0 | lowest tension |
    | ``tension_max_N`` | N | rule (208) | highest tension |
    | ``length_tol_km`` | km | rule (2 / 0.5) | success box: length |
    | ``ldot_tol_km_per_min`` | km/min | rule (0.1) | success box: length rate |
    | ``angle_tol_deg`` | deg | 5 | success box: Theta and phi |
    | ``hold_min`` | min | 5 | time to stay in the box |
    | ``l_min_km``, ``l_max_km`` | km | rule (0.1, 150) | collapse and overrun limits |
    | ``phi_max_deg`` | deg | 80 | out-of-plane limit (< 90) |
    | ``time_cost_per_min`` | 1/min | 0.01 | reward's time cost |
    | ``success_bonus``, ``failure_penalty`` | - | 5, 10 | terminal rewards |
    | ``step_rate`` | - | 0.05 | largest ``h x rate`` of one RK4 substep (<= 0.5) |
    | ``randomize`` | km, km/min, deg, deg/min | all 0 | reset half-widths (Starting State) |
    | ``inclination_deg``, ``raan_deg``, ``arg_lat0_deg`` | deg | 28.5, 0, 0 | host orbit (ground track) |
    | ``epoch`` | UTC datetime | 2026-01-01T00:00Z | ground-track epoch |
    | ``render_mode`` | - | None | ``"rgb_array"`` or ``"human"`` |

    ## Vectorized environment

    ``gymnasium.make_vec("TetherDeploy-v0", num_envs=N, **kwargs)`` gives the numpy-batched
    :class:`~tether_env.envs.tether_vector.TetherVectorEnv`, and ``tether_env.sb3.make_vec_env``
    its Stable-Baselines3 ``VecEnv``; env ``i`` seeded ``s + i`` reproduces this env seeded so,
    missions included (each env draws from its own generator as here).

    ## Version History

    * v0: initial version. Since then, within v0: the potential of terminal states is 0, so the
      return is in closed form and ranks successes by mission time; missions as a distribution
      (``l0_range_km``, ``lm_range_km``, ``options["mission"]``) with the success box, the limits
      and the tension range following the mission; the observation grew from 9 to 11 entries
      (``ln_l0_km``, ``ln_lm_km``; models trained before see the first 9, as
      ``agents.learned.LearnedPolicy`` cuts the observation); the tension ceiling gained the
      stopping-tension floor; info has ``l0_km`` and
      ``lm_km``; no registered ``max_episode_steps``; start widths and observation bounds are
      checked at construction; the RK4 substeps re-plan within an interval that speeds up more
      than twofold (an interval that reels the tether in no longer diverges to ``non_finite``;
      ordinary intervals give the same numbers); a time limit of more than 1e9 control
      intervals is refused.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, scenario: str = "deploy", render_mode: str | None = None, **kwargs: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.params: TaskParams = make_params(scenario, **kwargs)
        #: The current episode's resolved mission (the family's own until the first reset).
        self.mission_params: TaskParams = core.params_for_mission(self.params, self.params.l0_km, self.params.lm_km)
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = core.observation_space()
        self._track = None  # host ground track, built on first use
        self._renderer = None
        self.state: tuple[float, ...] | None = None

    # -- helpers the baseline and the tools read ------------------------------------------
    @property
    def tether_params(self) -> TaskParams:
        """The resolved task parameters (what :class:`agents.MissionFunctionPolicy` reads)."""
        return self.params

    def _ground(self):
        if self._track is None:
            from tether_env.envs.track import HostTrack

            self._track = HostTrack(self.params)
        return self._track

    # -- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        fam = self.params
        options = options or {}
        # Draw order: the mission (2 uniforms, only with a range), then the perturbation (6).
        p = core.resolve_mission(self.np_random, fam, options.get("mission"))
        ranges = fam.randomize
        if "randomize" in options:
            ranges = core.validate_randomize({**fam.randomize, **options["randomize"]})
        if "randomize" in options or "mission" in options:
            core.check_start(p, ranges, "options['randomize']" if "randomize" in options else "randomize")
        if p is not self.mission_params and self._renderer is not None:
            self._renderer.close()  # drawn to the old mission's scale
            self._renderer = None
        self.mission_params = p
        pert = core.sample_perturbation(self.np_random, ranges)
        state = p.initial_state(pert)
        try:
            self.state = dynamics.validate_state(state, "initial state")
        except ValueError as e:
            raise ValueError(f"{e} (perturbation {pert}); reduce the randomize ranges") from None
        if core.failure_code(self.state, p):
            raise ValueError(f"initial state {self.state} is outside the failure limits; check l0_km/l_min_km/l_max_km")
        self._step = 0
        self._hold = 0
        self._ended = False
        self._tension_N = 0.0
        self._phi_pot = core.potential(self.state, p)
        obs = core.observe(self.state, 0.0, p)
        self._last_obs = obs
        info = self._info(self.state, 0, False, "")
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        if self._ended:  # Gymnasium leaves a step past the end undefined; refuse it
            raise RuntimeError("the episode has ended (terminated or truncated); call reset() before step()")
        p = self.mission_params
        a = _check_action(action)
        t_hat = core.action_to_tension_hat(a, p)
        self._tension_N = t_hat * p.newton_per_hat
        n_sub = dynamics.substep_count(self.state, p.dtau, p.step_rate)
        # Stops at the first substep with |phi| >= phi_max (Eqs. 1b-1c are singular at 90 deg);
        # the substeps re-plan within the hold if the state speeds up.
        new = dynamics.step_hold(self.state, t_hat, p.dtau, n_sub, p.phi_max_rad, p.step_rate)
        self._step += 1
        t_frac = self._step / p.max_steps

        fail = core.failure_code(new, p)
        reward = -p.time_cost_per_min * p.control_interval_min
        if fail:
            reward -= p.failure_penalty
            reason = TERMINATION_REASONS[fail]
            success = False
            terminated = True
        else:
            self._hold = self._hold + 1 if core.in_box(new, p) else 0
            success = self._hold >= p.hold_steps
            terminated = success
            if success:
                reward += p.success_bonus
                reason = "success"
            elif self._step >= p.max_steps:
                reason = "time_limit"
            else:
                reason = ""
        if fail == 5:  # non-finite: keep the last finite state and observation
            new = self.state
            obs = self._last_obs
        else:  # clip: a failing step, or rates no surviving state reaches, may leave the Box
            obs = core.observe(new, t_frac, p)
            np.clip(obs, self.observation_space.low, self.observation_space.high, out=obs)
        # Phi of a terminal state (success or failure) is 0 (Ng, Harada & Russell 1999).
        pot_next = 0.0 if terminated else core.potential(new, p)
        reward += pot_next - self._phi_pot
        self._phi_pot = pot_next
        truncated = (not terminated) and self._step >= p.max_steps
        self._ended = terminated or truncated
        self.state = new
        self._last_obs = obs
        info = self._info(new, self._step, success, reason)
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), terminated, truncated, info

    def _info(self, state, step: int, success: bool, reason: str) -> dict[str, Any]:
        p = self.mission_params
        th = state[2]
        l_km, ldot, _, thdot, phi_deg, phidot = state_to_physical(state, p.length_scale_km, p.omega_rad_s)
        info = {
            "t_min": step * p.control_interval_min,
            "l_km": l_km,
            "ldot_km_per_min": ldot,
            "theta_deg": math.degrees(math.remainder(th, 2.0 * math.pi)),
            "thetadot_deg_per_min": thdot,
            "phi_deg": phi_deg,
            "phidot_deg_per_min": phidot,
            "tension_N": self._tension_N,
            "mission_function": mission_function(state, p.lam_m, p.gains),
            "is_success": success,
            "termination_reason": reason,
            "l0_km": p.l0_km,
            "lm_km": p.lm_km,
        }
        self._ground().fill_info(info, step, l_km, th, state[4])
        return info

    # -- rendering ---------------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render_mode; pass render_mode='rgb_array' or 'human' to gymnasium.make"
            )
            return None
        if self._renderer is None:
            from tether_env.render import TetherRenderer

            self._renderer = TetherRenderer(self.mission_params, human=self.render_mode == "human")
        return self._renderer.draw(self.state, self._step * self.params.control_interval_min, self._tension_N)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _check_action(action) -> float:
    """The action as a float clipped to [-1, 1]; ValueError for a non-real type (str, bytes, bool,
    complex), NaN/inf or a wrong shape."""
    if isinstance(action, np.ndarray):
        if action.shape not in ((1,), ()):
            raise ValueError(f"action must have shape (1,), got {action.shape}")
        if action.dtype.kind not in "fiu":
            raise ValueError(f"action must be a real number, got {action!r} of dtype {action.dtype}")
        a = float(action.reshape(-1)[0])
    elif isinstance(action, (float, int, np.floating, np.integer)) and not isinstance(action, (bool, np.bool_)):
        a = float(action)
    else:
        try:
            arr = np.asarray(action)
        except (TypeError, ValueError):  # e.g. ragged lists
            arr = None
        if arr is None or arr.dtype.kind not in "fiu":  # str, bytes, bool, complex, None give other kinds
            raise ValueError(f"action must be a real number or an array of shape (1,), got {action!r}")
        if arr.shape not in ((1,), ()):
            raise ValueError(f"action must have shape (1,), got {arr.shape}")
        a = float(arr.reshape(-1)[0])
    if not math.isfinite(a):
        raise ValueError(f"action must be finite, got {action!r}")
    return -1.0 if a < -1.0 else (1.0 if a > 1.0 else a)
