"""Frames of a tether episode (matplotlib, Agg), and GIFs of them."""

from __future__ import annotations

import math
import numbers
import os
from typing import Iterable, Sequence

import numpy as np

__all__ = ["TetherRenderer", "record_episode", "save_gif"]


class TetherRenderer:
    """Draws the tether in the orbital frame: in-plane (Y, X) and out-of-plane (Z, X) views."""

    def __init__(self, params, human: bool = False, size_px: tuple[int, int] = (640, 360)):
        import matplotlib

        if not human:
            matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        self._plt = plt
        self.params = params
        self.human = human
        dpi = 80
        self.fig, (self.ax_in, self.ax_out) = plt.subplots(
            1, 2, figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi
        )
        if human:
            plt.ion()
            self.fig.show()
        r = 1.1 * max(params.l0_km, params.lm_km)
        for ax, xlabel in ((self.ax_in, "Y along-track, km"), (self.ax_out, "Z orbit normal, km")):
            ax.set_xlim(-r, r)
            ax.set_ylim(-r, r)
            ax.set_aspect("equal")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("X radial (up), km")
            ax.axhline(0, color="0.85", lw=0.8)
            ax.axvline(0, color="0.85", lw=0.8)
            ax.plot([0], [0], "ks", ms=6)
            circ = np.linspace(0, 2 * math.pi, 100)
            ax.plot(params.lm_km * np.cos(circ), params.lm_km * np.sin(circ), ":", color="tab:green", lw=0.8)
        self.ax_in.set_title("in-plane")
        self.ax_out.set_title("out-of-plane")
        (self.line_in,) = self.ax_in.plot([0, 0], [0, 0], "-o", color="tab:blue", markevery=[1])
        (self.line_out,) = self.ax_out.plot([0, 0], [0, 0], "-o", color="tab:orange", markevery=[1])
        self.text = self.fig.text(0.01, 0.99, "", va="top", family="monospace", fontsize=8)
        self.fig.tight_layout(rect=(0, 0, 1, 0.9))

    def draw(self, state: Sequence[float], t_min: float, tension_N: float) -> np.ndarray | None:
        p = self.params
        lam, _, th, _, ph, _ = state
        l_km = lam * p.length_scale_km
        x = l_km * math.cos(ph) * math.cos(th)
        y = l_km * math.cos(ph) * math.sin(th)
        z = l_km * math.sin(ph)
        self.line_in.set_data([0, y], [0, x])
        self.line_out.set_data([0, z], [0, x])
        self.text.set_text(
            f"t = {t_min:7.1f} min   l = {l_km:7.2f} km   Theta = {math.degrees(math.remainder(th, 2 * math.pi)):7.2f} deg"
            f"   phi = {math.degrees(ph):6.2f} deg   T = {tension_N:7.1f} N"
        )
        self.fig.canvas.draw()
        if self.human:
            self._plt.pause(0.001)
            return None
        buf = np.asarray(self.fig.canvas.buffer_rgba())
        return np.ascontiguousarray(buf[..., :3])

    def close(self):
        self._plt.close(self.fig)


def save_gif(frames: Iterable[np.ndarray], path: str | os.PathLike, fps: int = 20) -> str:
    """Write RGB frames to an animated GIF, atomically (temp file, then rename). Returns the path."""
    from PIL import Image

    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    if not images:
        raise ValueError("save_gif needs at least one frame")
    from tether_env.atomic import atomic_write

    atomic_write(path, lambda tmp: images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                                                  duration=int(1000 / fps), loop=0))
    return os.fspath(path)


def _resolve_policy(policy, env):
    # A policy object (anything with predict) is used as it is; a factory (e.g. a policy class) is
    # called with the env, since the law-based policies read their gains from it.
    if policy is None:
        raise ValueError(
            "record_episode needs a policy: an object with predict(obs, deterministic=True), e.g. "
            "agents.MissionFunctionPolicy(env), or a factory called with the env, e.g. "
            "agents.MissionFunctionPolicy")
    if hasattr(policy, "predict") and not isinstance(policy, type):
        return policy
    if callable(policy):
        made = policy(env)
        if not hasattr(made, "predict"):
            raise ValueError(f"the policy factory {policy!r} returned {type(made).__name__}, which has no predict()")
        return made
    raise ValueError(f"policy must have predict(obs, deterministic=True) or be a factory of one, got {type(policy).__name__}")


def record_episode(env_id: str = "TetherDeploy-v0", path: str | os.PathLike = "episode.gif", policy=None,
                   every: int = 20, seed: int = 0, fps: int = 20, track_path: str | os.PathLike | None = None,
                   **env_kwargs) -> str:
    """Run one episode with ``policy`` and save a GIF; returns the GIF's path.

    ``policy`` is an object with ``predict(obs, deterministic=True) -> (action, state)`` (SB3's
    signature), or a factory called with the env that returns one (e.g. the class
    ``agents.MissionFunctionPolicy``). The library chooses no policy itself: the command line
    that picks one is ``python -m agents.render_cli``.

    A frame is kept every ``every`` control steps (20 steps = 2 min at the default interval).
    With ``track_path``, also write the host's and the subsatellite's ground tracks (PNG).
    """
    import gymnasium as gym

    import tether_env  # noqa: F401  (registration)

    if isinstance(every, bool) or not isinstance(every, numbers.Integral) or every < 1:
        raise ValueError(f"every must be an integer >= 1 (control steps), got {every!r}")
    if policy is None:
        _resolve_policy(None, None)  # the error, before an env is built
    env = gym.make(env_id, render_mode="rgb_array", **env_kwargs)
    policy = _resolve_policy(policy, env)
    obs, info = env.reset(seed=seed)
    frames = [env.render()]
    infos = [info]
    n = 0
    while True:
        action, _ = policy.predict(obs, deterministic=True)
        obs, _, term, trunc, info = env.step(action)
        infos.append(info)
        n += 1
        if n % every == 0 or term or trunc:
            frames.append(env.render())
        if term or trunc:
            break
    env.close()
    if track_path is not None:
        from tether_env.groundtrack_plot import plot_ground_tracks

        tracks = {
            who: (np.array([i[f"{key}_lat_deg"] for i in infos]), np.array([i[f"{key}_lon_deg"] for i in infos]))
            for who, key in (("host", "host"), ("subsatellite", "sub"))
        }
        plot_ground_tracks(tracks, track_path, title=f"{env_id}: ground tracks over one episode ({infos[-1]['t_min']:.0f} min)",
                           offset_from="host")
    return save_gif(frames, path, fps=fps)
