"""TetherDeploy-v0 and TetherRetrieve-v0: one tethered subsatellite, tether tension as the action."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tether_env import dynamics
from tether_env.envs import core
from tether_env.envs.core import OBS_DIM, TERMINATION_REASONS, TaskParams, make_params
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
    rate (``tether_env.dynamics.substep_count``). The host's ground track comes from the
    Markley-Jeletic J2 propagator.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``: the tether tension, mapped affinely,
    ``T = tension_min_N + (a + 1)/2 (tension_max_N - tension_min_N)`` newtons, and held constant
    for ``control_interval_min``. Actions outside [-1, 1] are clipped. A NaN or infinite action,
    or one of the wrong shape, raises ValueError. The default range is [0, 5 x 3 m Omega^2
    max(l0, lm)]: a tether cannot push, and 3 m Omega^2 l is the tension that holds a tether of
    length l at rest on the local vertical (41.6 N for the default 100 kg at 100 km, so the
    default maximum is 208 N).

    ## Observation Space

    ``Box((9,), float32)`` with loose finite bounds (``tether_env.envs.core.observation_space``;
    a failing step's observation is clipped into them), with ``Lambda = l / |l0 - lm|`` and rates per radian of orbit
    (``()' = d/d(Omega t)``):

    | index | value | unit / range |
    |-------|-------|--------------|
    | 0 | ``Lambda / Lambda_ref = l / max(l0, lm)`` | >= 0 |
    | 1 | ``Lambda - Lambda_m = (l - lm) / |l0 - lm|`` | error to the mission length |
    | 2 | ``Lambda' = l_dot / (|l0 - lm| Omega)`` | |
    | 3, 4 | ``sin Theta``, ``cos Theta`` | [-1, 1] |
    | 5 | ``asinh(Theta')`` | |
    | 6 | ``phi`` | rad; \|phi\| < phi_max_deg except on a failing step |
    | 7 | ``asinh(phi')`` | |
    | 8 | ``t / max_time_min`` | [0, 1] |

    The rates enter through ``asinh``, which is linear near zero and logarithmic beyond, so the
    deployment's initial ``phi' = 70.7`` shows as 4.95 and the observation stays well scaled.
    To invert: ``Lambda = o[0] Lambda_ref``, ``Lambda' = o[2]``, ``Theta = atan2(o[3], o[4])``,
    ``Theta' = sinh(o[5])``, ``phi = o[6]``, ``phi' = sinh(o[7])``
    (``tether_env.envs.core.state_from_obs``).

    ## Rewards

    Potential-based shaping on a bounded form of the mission function, a time cost, and terminal
    terms::

        r_t = Phi(s_{t+1}) - Phi(s_t) - time_cost_per_min * dt_min
              + success_bonus * [success] - failure_penalty * [failure]
        Phi(s) = -ln(1 + M_r(s) / M_tol)
        M_r = 1/2 [a1 Lambda'^2 + a2 (Lambda - Lambda_m)^2 + b1 W_cap tanh(W_r / W_cap)],  W_cap = 4
        W_r = Theta'^2 cos^2 phi + phi'^2 + 6 (1 - cos Theta) cos^2 phi + 4 sin^2 phi

    W_r is the libration energy W of Eq. (3) with its ``3 sin^2 Theta`` replaced by
    ``6 (1 - cos Theta)``: the two agree to second order at Theta = 0, but W is zero again for a
    flipped tether (Theta = 180 deg), which is not the mission state, while W_r is largest there.
    So M_r equals the paper's M for small libration. It saturates W_r at the level of a tether
    lying at 90 deg, so that the deployment's initial ``phi'^2 ~ 5000`` (which vanishes by itself
    as the tether grows) cannot swamp the signal: M_r at the start of the deployment is 27.5, where
    M is 2523. M_tol is M_r at the corner of the success box, so Phi is near 0 inside it. On a
    failing step the shaping term is dropped (the state may not be finite). The sum over an
    episode is therefore, in closed form::

        R = Phi(s_last) - Phi(s_0) - time_cost_per_min * t_end_min
            + success_bonus * [success] - failure_penalty * [failure]

    with ``s_last`` the final state (or, on failure, the last state before the failing step).
    Maximizing R means reaching the mission state (Phi rises to ~0), soon (time cost), and staying
    there (success ends the episode with a bonus).

    ## Starting State

    The paper's initial state (``l0_km``, ``ldot0_km_per_min``, ``theta0_deg``, ...). With
    ``randomize={key: half_width}`` (keys ``l_km``, ``ldot_km_per_min``, ``theta_deg``,
    ``thetadot_deg_per_min``, ``phi_deg``, ``phidot_deg_per_min``) each is perturbed uniformly in
    ``[-w, w]`` using ``self.np_random``; the default has every width 0, so the paper's case is
    exact. ``reset(options={"randomize": {...}})`` overrides the widths for one episode.

    ## Episode End

    * ``terminated`` with success: the state stays in the box ``|l - lm| <= length_tol_km`` (2 km
      deploying, 0.5 km retrieving), ``|l_dot| <= ldot_tol_km_per_min`` (0.1), ``|Theta|`` (wrapped)
      and ``|phi| <= angle_tol_deg`` (5 deg) for ``hold_min`` (5 min) of consecutive steps.
    * ``terminated`` with failure (``failure_penalty``): ``l <= l_min_km`` (collapse; default
      0.1 min(l0, lm)), ``l >= l_max_km`` (overrun; 1.5 max(l0, lm)), ``|phi| >= phi_max_deg``
      (80 deg), or a non-finite state. The observation returned is then the last finite one,
      so a NaN never reaches the agent.
    * ``truncated`` when ``t >= max_time_min`` (200 min deploying, 300 retrieving); the
      registration sets ``max_episode_steps`` to match.

    ``info`` on every step: ``t_min``, ``l_km``, ``ldot_km_per_min``, ``theta_deg`` (wrapped to
    [-180, 180)), ``thetadot_deg_per_min``, ``phi_deg``, ``phidot_deg_per_min``, ``tension_N``
    (applied over the last interval; 0 after reset), ``mission_function`` (the paper's M, Eq. 3),
    ``is_success``, ``termination_reason`` (one of ``""``, ``"success"``, ``"collapse"``,
    ``"overrun"``, ``"phi_limit"``, ``"non_finite"``, ``"time_limit"``), and the ground points
    ``host_lat_deg``, ``host_lon_deg``, ``host_alt_km``, ``sub_lat_deg``, ``sub_lon_deg``,
    ``sub_alt_km`` (geodetic WGS-84).

    ## Arguments

    ``gymnasium.make("TetherDeploy-v0", **kwargs)`` (or ``TetherRetrieve-v0``). Every argument
    is validated; a bad value raises ValueError. ``None`` means the scenario's value.

    * ``l0_km``, ``lm_km``: initial and mission length, km (must differ).
    * ``ldot0_km_per_min``, ``theta0_deg``, ``thetadot0_deg_per_min``, ``phi0_deg``,
      ``phidot0_deg_per_min``: the rest of the initial state.
    * ``a1``, ``a2``, ``b1``, ``k``: the mission-function gains (they define M, the reward's M_r and
      the baseline's law); paper values (0.6, 50, 1, 40) deploying and (0.6, 10, 3, 20) retrieving.
    * ``mass_kg`` (100): subsatellite mass, for newtons. ``r0_km`` (6600): orbit radius.
    * ``control_interval_min`` (0.1), ``max_time_min``.
    * ``tension_min_N`` (0), ``tension_max_N``.
    * ``length_tol_km``, ``ldot_tol_km_per_min``, ``angle_tol_deg``, ``hold_min``: the success box.
    * ``l_min_km``, ``l_max_km``, ``phi_max_deg``: the failure limits.
    * ``time_cost_per_min`` (0.01), ``success_bonus`` (5), ``failure_penalty`` (10).
    * ``step_rate`` (0.05): largest ``h x rate`` of one RK4 substep; smaller is more accurate.
    * ``randomize``: reset perturbation half-widths (see Starting State).
    * ``inclination_deg`` (28.5), ``raan_deg`` (0), ``arg_lat0_deg`` (0), ``epoch``
      (2026-01-01T00:00Z): the host orbit and its ground track.
    * ``render_mode``: ``"rgb_array"`` or ``"human"``.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, scenario: str = "deploy", render_mode: str | None = None, **kwargs: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.params: TaskParams = make_params(scenario, **kwargs)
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
        p = self.params
        ranges = p.randomize
        if options and "randomize" in options:
            ranges = core.validate_randomize({**p.randomize, **options["randomize"]})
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
        p = self.params
        a = _check_action(action)
        t_hat = core.action_to_tension_hat(a, p)
        self._tension_N = t_hat * p.newton_per_hat
        n_sub = dynamics.substep_count(self.state, p.dtau, p.step_rate)
        # Stops at the first substep with |phi| >= phi_max (Eqs. 1b-1c are singular at 90 deg).
        new = dynamics.step_hold(self.state, t_hat, p.dtau, n_sub, p.phi_max_rad)
        self._step += 1
        t_frac = self._step / p.max_steps

        fail = core.failure_code(new, p)
        reward = -p.time_cost_per_min * p.control_interval_min
        if fail:
            reward -= p.failure_penalty
            reason = TERMINATION_REASONS[fail]
            success = False
            terminated = True
            if fail == 5:  # non-finite: keep the last finite state and observation
                new = self.state
                obs = self._last_obs
            else:  # clip: a failing step may leave the documented bounds
                obs = np.clip(core.observe(new, t_frac, p), self.observation_space.low, self.observation_space.high)
        else:
            pot = core.potential(new, p)
            reward += pot - self._phi_pot
            self._phi_pot = pot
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
            obs = core.observe(new, t_frac, p)
        truncated = (not terminated) and self._step >= p.max_steps
        self._ended = terminated or truncated
        self.state = new
        self._last_obs = obs
        info = self._info(new, self._step, success, reason)
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), terminated, truncated, info

    def _info(self, state, step: int, success: bool, reason: str) -> dict[str, Any]:
        p = self.params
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

            self._renderer = TetherRenderer(self.params, human=self.render_mode == "human")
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
