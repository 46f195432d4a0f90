#!/usr/bin/env python
"""Train a Stable-Baselines3 policy on TetherDeploy-v0 / TetherRetrieve-v0 and compare it with the
mission-function baseline (agents.MissionFunctionPolicy) on a fixed, seeded scenario set.

    python train.py                                   # quick default: PPO on TetherRetrieve-v0, a few minutes
    python train.py --algo sac --env TetherRetrieve-v0 --timesteps 300000 --seed 0 1 2
    python train.py --evaluate models/ppo_TetherRetrieve-v0   # re-make a shipped model's comparison
    python train.py --resume runs/<run>/checkpoint --timesteps 100000

Outputs (in --out DIR): model.zip, vecnormalize.pkl (if used), replay_buffer.pkl (off-policy),
config.yaml (the resolved configuration), command.txt, episodes.csv (training episode log),
checkpoint/ (periodic, atomic), comparison.json, comparison.md, learning_curve.png,
time_histories.png, ground_tracks.png.
"""

from __future__ import annotations

import argparse
import ast
import inspect
import json
import shlex
import signal
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tether_env.atomic import atomic_write, write_text_atomic  # noqa: E402

ENV_IDS = ("TetherDeploy-v0", "TetherRetrieve-v0")
ALGO_NAMES = ("ppo", "sac", "td3", "a2c", "ddpg")
OFF_POLICY = ("sac", "td3", "ddpg")
HYPERPARAMS_DIR = ROOT / "tether_env" / "hyperparams"

#: Config keys that are not keyword arguments of the SB3 algorithm.
SPECIAL_KEYS = {
    "n_timesteps": "default --timesteps",
    "n_envs": "default --n-envs",
    "policy": "SB3 policy name (MlpPolicy)",
    "normalize": "VecNormalize: true/false or a dict of VecNormalize kwargs",
    "env_kwargs": "extra env kwargs for training (merged under --env-kwargs)",
    "eval_env_kwargs": "env kwargs of the comparison (default: the training env kwargs without 'randomize')",
    "checkpoint_freq": "timesteps between checkpoints",
    "eval_episodes": "default --eval-episodes",
    "residual_scale": "learn a residual on the mission-function law: T = T_law + scale * 3 Lambda * a (0/absent: plain policy)",
    "equilibrium_scale": "act in units of the local equilibrium tension: T = 3 Lambda (1 + scale * a) (0/absent: plain policy)",
    "residual_base": "the law under residual_scale: mission_function (default) or length_rate",
    "obs_features": "append ln(l/lm)/ln(l_max/l_min) and asinh(Lambda'/Lambda) to the policy's observation",
    "action_noise_std": "off-policy exploration: std of Gaussian action noise (NormalActionNoise)",
}


class UsageError(Exception):
    """A bad flag, env kwarg or config key: reported before training starts."""


# ---------------------------------------------------------------------------------------------
# Argument parsing and validation
# ---------------------------------------------------------------------------------------------
def parse_value(text: str) -> Any:
    """A ``key=value`` value: a Python literal if it is one, else YAML, else the string itself."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        pass
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def parse_kv(items: list[str] | None, what: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise UsageError(f"{what} entries must look like key=value, got {item!r}")
        k, v = item.split("=", 1)
        k = k.strip()
        if not k.isidentifier():
            raise UsageError(f"{what}: bad key {k!r} in {item!r}")
        out[k] = parse_value(v)
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="train.py",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=(
            "Hyperparameters come from tether_env/hyperparams/<algo>.yml (rl-zoo3 style, keyed by env id);\n"
            "--config replaces that file, --hyperparams overrides single keys. The comparison evaluates the\n"
            "trained policy (deterministic) and MissionFunctionPolicy in the same env configuration on the\n"
            "paper's exact case plus seeded randomized initial states (agents/learned.py: EVAL_RANDOMIZE)."
        ),
    )
    ap.add_argument("--algo", choices=ALGO_NAMES, default=None, help="RL algorithm (default ppo; with --evaluate/--resume: read from the model)")
    ap.add_argument("--env", choices=ENV_IDS, default=None, help="environment id (default TetherRetrieve-v0; with --evaluate/--resume: the saved run's)")
    ap.add_argument(
        "--env-kwargs", nargs="+", metavar="KEY=VALUE", default=None,
        help="env constructor kwargs for training and evaluation, values as Python/YAML literals, "
        "e.g. max_time_min=20 'randomize={l_km: 5}'. Unknown keys are an error.",
    )
    ap.add_argument(
        "--eval-env-kwargs", nargs="*", metavar="KEY=VALUE", default=None,
        help="env kwargs of the comparison env (both policies); default: the training kwargs without 'randomize' "
        "(or the config's eval_env_kwargs when --env-kwargs is not given). Give the flag with no values for the "
        "env's defaults.",
    )
    ap.add_argument("--timesteps", type=int, default=None, help="training timesteps per seed (default: config n_timesteps)")
    ap.add_argument("--n-envs", type=int, default=None, help="parallel training envs (default: config n_envs)")
    ap.add_argument("--seed", type=int, nargs="+", default=[0], help="one or more seeds; one training run per seed (default 0)")
    ap.add_argument("--config", type=Path, default=None, help="hyperparameter YAML keyed by env id (default: the shipped tether_env/hyperparams/<algo>.yml)")
    ap.add_argument("--hyperparams", nargs="+", metavar="KEY=VALUE", default=None, help="override single hyperparameters, e.g. learning_rate=1e-4 'policy_kwargs=dict(net_arch=[64,64])'")
    ap.add_argument("--eval-episodes", type=int, default=None, help="comparison episodes: the paper's case + N-1 randomized (default: config eval_episodes or 10)")
    ap.add_argument("--eval-seed", type=int, default=12345, help="base seed of the evaluation scenario set (default 12345)")
    ap.add_argument("--out", type=Path, default=None, help="output dir (default runs/<algo>_<env>_seed<S>_<YYYYmmdd-HHMMSS>); with several seeds, one subdir per seed")
    ap.add_argument("--force", action="store_true", help="allow writing into an existing non-empty --out")
    ap.add_argument("--tensorboard", type=Path, default=None, help="tensorboard log dir (needs the tensorboard package)")
    ap.add_argument("--resume", type=Path, default=None, help="continue training from a run dir, checkpoint dir or model .zip (loads replay buffer and VecNormalize stats; step count continues)")
    ap.add_argument("--evaluate", type=Path, default=None, help="evaluate a saved model (run dir or .zip) without training and write the comparison")
    ap.add_argument("--checkpoint-freq", type=int, default=None, help="timesteps between atomic checkpoints (default: config checkpoint_freq or 50000)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar (on by default, via tqdm)")
    ap.add_argument("--no-plots", action="store_true", help="skip the matplotlib figures")
    ap.add_argument("--torch-threads", type=int, default=1, help="torch.set_num_threads (default 1)")
    ap.add_argument("--device", default="cpu", help="torch device (default cpu)")
    ap.add_argument("--verbose", type=int, default=0, help="SB3 verbosity (0, 1, 2)")
    return ap


def load_config(algo: str, env_id: str, path: Path | None) -> dict[str, Any]:
    cfg_path = path or (HYPERPARAMS_DIR / f"{algo}.yml")
    if not cfg_path.is_file():
        raise UsageError(f"config file not found: {cfg_path}")
    try:
        data = yaml.safe_load(cfg_path.read_text()) or {}
    except yaml.YAMLError as e:
        raise UsageError(f"cannot parse config {cfg_path}: {e}") from None
    if not isinstance(data, dict):
        raise UsageError(f"config {cfg_path} must map env ids to hyperparameter dicts")
    unknown_ids = [k for k in data if k not in ENV_IDS and k != "default"]
    if unknown_ids:
        raise UsageError(f"config {cfg_path}: unknown env id(s) {unknown_ids}; allowed: {list(ENV_IDS)} or 'default'")
    cfg = dict(data.get("default") or {})
    cfg.update(data.get(env_id) or {})
    if not isinstance(cfg, dict):
        raise UsageError(f"config {cfg_path}: entry for {env_id} must be a dict")
    return cfg


_SAFE_EVAL = {"dict": dict, "list": list, "tuple": tuple, "True": True, "False": False, "None": None}


def _policy_kwargs(value: Any) -> dict[str, Any]:
    if isinstance(value, str):
        try:
            value = eval(value, {"__builtins__": {}}, dict(_SAFE_EVAL))  # noqa: S307 - restricted names
        except Exception as e:  # noqa: BLE001
            raise UsageError(f"policy_kwargs {value!r}: {e}") from None
    if not isinstance(value, dict):
        raise UsageError(f"policy_kwargs must be a dict, got {value!r}")
    value = dict(value)
    act = value.get("activation_fn")
    if isinstance(act, str):
        import torch.nn as nn

        name = act.split(".")[-1]
        if not hasattr(nn, name):
            raise UsageError(f"policy_kwargs activation_fn {act!r} is not a torch.nn class")
        value["activation_fn"] = getattr(nn, name)
    return value


def split_config(algo: str, cfg: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(special, algo_kwargs)``; unknown algorithm kwargs raise UsageError."""
    from agents.learned import algo_class

    cls = algo_class(algo)
    allowed = set(inspect.signature(cls.__init__).parameters) - {"self", "env", "policy", "verbose", "tensorboard_log", "seed", "device", "_init_setup_model"}
    special = {k: v for k, v in cfg.items() if k in SPECIAL_KEYS}
    kwargs = {k: v for k, v in cfg.items() if k not in SPECIAL_KEYS}
    bad = sorted(set(kwargs) - allowed)
    if bad:
        raise UsageError(
            f"unknown hyperparameter(s) for {algo}: {bad}. Allowed: {sorted(allowed)} "
            f"and the train.py keys {sorted(SPECIAL_KEYS)}"
        )
    if "policy_kwargs" in kwargs:
        kwargs["policy_kwargs"] = _policy_kwargs(kwargs["policy_kwargs"])
    for k in ("learning_rate", "gamma", "clip_range", "tau", "ent_coef_float"):
        if isinstance(kwargs.get(k), str) and k != "ent_coef":
            v = parse_value(kwargs[k])
            if not isinstance(v, (int, float)):
                raise UsageError(f"hyperparameter {k} must be a number, got {kwargs[k]!r}")
            kwargs[k] = v
    if "train_freq" in kwargs and isinstance(kwargs["train_freq"], list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    return special, kwargs


def check_env_kwargs(env_id: str, kw: dict[str, Any], what: str) -> None:
    """Construct the env once (and reset it) so unknown or bad kwargs fail before training."""
    from agents.learned import make_eval_env

    try:
        env = make_eval_env(env_id, kw)
        env.reset(seed=0)
        env.close()
    except TypeError as e:
        raise UsageError(f"{what} for {env_id}: {e}") from None
    except ValueError as e:
        raise UsageError(f"{what} for {env_id}: {e}") from None


def check_out_dir(path: Path, force: bool) -> None:
    if path.exists() and not path.is_dir():
        raise UsageError(f"--out {path} exists and is not a directory")
    if path.is_dir() and any(path.iterdir()) and not force:
        raise UsageError(f"--out {path} exists and is not empty; pick another dir or pass --force to write into it")


def _yaml_safe(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _yaml_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_yaml_safe(v) for v in obj]
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    if isinstance(obj, type):
        return f"{obj.__module__}.{obj.__name__}"
    return repr(obj)


# ---------------------------------------------------------------------------------------------
# Files: atomic writes
# ---------------------------------------------------------------------------------------------
def write_text(path: Path, text: str) -> None:
    write_text_atomic(path, text)


def save_run(model, venv, dir_: Path, with_buffer: bool) -> None:
    """model.zip, vecnormalize.pkl (if any), replay_buffer.pkl (if asked) -- each atomically."""
    from stable_baselines3.common.vec_env import VecNormalize

    atomic_write(dir_ / "model.zip", lambda t: model.save(t))
    if isinstance(venv, VecNormalize):
        atomic_write(dir_ / "vecnormalize.pkl", lambda t: venv.save(t))
    if with_buffer and getattr(model, "replay_buffer", None) is not None:
        atomic_write(dir_ / "replay_buffer.pkl", lambda t: model.save_replay_buffer(t))


# ---------------------------------------------------------------------------------------------
# Vector envs and callbacks
# ---------------------------------------------------------------------------------------------
def make_training_vec_env(env_id: str, n_envs: int, seed: int | None, env_kwargs: dict[str, Any]):
    """The fast ``tether_env.sb3.make_vec_env`` when available, else DummyVecEnv over Monitor-wrapped envs."""
    try:
        from tether_env.sb3 import make_vec_env as fast  # type: ignore[attr-defined]
    except Exception:  # noqa: BLE001 - module missing or broken: fall back
        fast = None
    if fast is not None:
        return fast(env_id, n_envs, seed=seed, **env_kwargs), "tether_env.sb3.make_vec_env"
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from agents.learned import make_eval_env

    def factory():
        return Monitor(make_eval_env(env_id, env_kwargs), info_keywords=("is_success",))

    venv = DummyVecEnv([factory for _ in range(n_envs)])
    venv.seed(seed)
    return venv, "DummyVecEnv+Monitor"


def ResidualVecEnv(venv, mixer):
    """A VecEnvWrapper applying the policy's action map (agents.learned.ResidualMixer) inside training."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    import numpy as np
    from gymnasium import spaces

    obs_space = venv.observation_space
    if mixer.features:
        k = mixer.N_FEATURES
        obs_space = spaces.Box(
            np.concatenate([obs_space.low, np.full(k, -np.inf, np.float32)]),
            np.concatenate([obs_space.high, np.full(k, np.inf, np.float32)]),
            dtype=np.float32,
        )

    class _Residual(VecEnvWrapper):
        def reset(self):
            self._obs = self.venv.reset()
            return mixer.augment(self._obs)

        def step_async(self, actions):
            self.venv.step_async(mixer.combine(self._obs, actions))

        def step_wait(self):
            obs, rew, done, infos = self.venv.step_wait()
            self._obs = obs
            for info in infos:
                if "terminal_observation" in info:
                    info["terminal_observation"] = mixer.augment(info["terminal_observation"])
            return mixer.augment(obs), rew, done, infos

    return _Residual(venv, observation_space=obs_space)


def make_callbacks(out: Path, total: int, start: int, ckpt_freq: int, progress: bool, off_policy: bool, state: dict):
    from stable_baselines3.common.callbacks import BaseCallback

    class EpisodeLog(BaseCallback):
        """Appends every finished training episode to episodes.csv (timesteps, return, length, success)."""

        def _on_training_start(self):
            self.path = out / "episodes.csv"
            new = not self.path.exists()
            self.f = open(self.path, "a")
            if new:
                self.f.write("timesteps,return,length,success\n")
            state["started"] = True
            print(f"[train.py] training started at step {self.model.num_timesteps}", flush=True)

        def _on_step(self):
            wrote = False
            for info in self.locals.get("infos", []):
                ep = info.get("episode")
                if ep is not None:
                    self.f.write(f"{self.num_timesteps},{ep['r']:.6g},{ep['l']},{int(bool(info.get('is_success', False)))}\n")
                    wrote = True
            if wrote:  # a line per finished episode survives a kill; no flush on the other steps
                self.f.flush()
            return True

        def _on_training_end(self):
            self.f.close()

    class Checkpoint(BaseCallback):
        """Every ``ckpt_freq`` timesteps: checkpoint/{model.zip,vecnormalize.pkl,replay_buffer.pkl}, atomically."""

        def _on_training_start(self):
            self.last = self.num_timesteps

        def _on_step(self):
            if self.num_timesteps - self.last >= ckpt_freq:
                self.last = self.num_timesteps
                save_run(self.model, self.model.get_env(), out / "checkpoint", off_policy)
                write_text(out / "checkpoint" / "step.txt", f"{self.num_timesteps}\n")
            return True

    class Progress(BaseCallback):
        def _on_training_start(self):
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=0, unit="step", dynamic_ncols=True, desc="train")
            self.n0 = self.num_timesteps

        def _on_step(self):
            self.bar.n = self.num_timesteps - self.n0
            if self.n_calls % 50 == 0:
                self.bar.refresh()
            return True

        def _on_training_end(self):
            self.bar.n = self.num_timesteps - self.n0
            self.bar.close()

    cbs = [EpisodeLog(), Checkpoint()]
    if progress:
        cbs.append(Progress())
    return cbs


# ---------------------------------------------------------------------------------------------
# Comparison, plots
# ---------------------------------------------------------------------------------------------
def run_comparison(policy, algo: str, env_id: str, eval_kwargs: dict[str, Any], n_episodes: int, eval_seed: int, out: Path, plots: bool) -> dict:
    from agents.learned import EVAL_RANDOMIZE, comparison_markdown, env_scenario, evaluate_policy, scenario_set, summarize
    from agents.learned import make_eval_env
    from agents.length_rate import LengthRatePolicy
    from agents.mission_function import MissionFunctionPolicy

    scenarios = scenario_set(env_id, n_episodes, seed=eval_seed)
    probe = make_eval_env(env_id, eval_kwargs)
    baseline = MissionFunctionPolicy(probe)
    reference = LengthRatePolicy(probe)
    probe.close()
    results = {
        "mission_function": evaluate_policy(baseline, env_id, eval_kwargs, scenarios),
        algo: evaluate_policy(policy, env_id, eval_kwargs, scenarios),
        # A classical reference beside the baseline (agents/length_rate.py).
        "length_rate": evaluate_policy(reference, env_id, eval_kwargs, scenarios),
    }
    comp = {
        "env_id": env_id,
        "env_kwargs": _yaml_safe(eval_kwargs),
        "n_episodes": n_episodes,
        "seed": eval_seed,
        "randomize": EVAL_RANDOMIZE[env_scenario(env_id)],
        "mission_time_definition": "time of success; failures and time-limit truncations count as max_time_min",
        "policies": {name: summarize(r["episodes"]) for name, r in results.items()},
    }
    write_text(out / "comparison.json", json.dumps(comp, indent=2, allow_nan=False))
    md = comparison_markdown(comp)
    write_text(out / "comparison.md", md)
    print(md, flush=True)
    if plots:
        try:
            make_plots(results, comp, out, env_id)
        except Exception as e:  # noqa: BLE001 - plots must not lose the comparison
            print(f"[train.py] warning: plotting failed: {e!r}", file=sys.stderr)
    return comp


def make_plots(results: dict, comp: dict, out: Path, env_id: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(results)
    base_ret = comp["policies"]["mission_function"]["mean_return"]
    # Learning curve.
    ep_csv = out / "episodes.csv"
    if ep_csv.exists():
        rows = ep_csv.read_text().splitlines()[1:]
        data = np.loadtxt(rows, delimiter=",", ndmin=2) if rows else np.empty((0, 2))
        fig, ax = plt.subplots(figsize=(7, 4))
        if data.size:
            ts, r = data[:, 0], data[:, 1]
            order = np.argsort(ts)
            ts, r = ts[order], r[order]
            ax.plot(ts, r, ".", ms=2, alpha=0.3, label="training episodes")
            w = max(1, min(50, len(r) // 10))
            if len(r) >= w:
                ax.plot(ts[w - 1 :], np.convolve(r, np.ones(w) / w, mode="valid"), lw=2, label=f"moving mean ({w})")
        ax.axhline(base_ret, color="k", ls="--", label=f"mission function, eval mean {base_ret:.2f}")
        learned = comp["policies"][names[1]]["mean_return"]
        ax.axhline(learned, color="C3", ls=":", label=f"{names[1]} final, eval mean {learned:.2f}")
        ax.set_xlabel("timesteps")
        ax.set_ylabel("episode return")
        ax.set_title(f"Learning curve, {env_id}")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "learning_curve.png", dpi=110)
        plt.close(fig)
    # Time histories, paper's case.
    fig, axs = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
    for key, ax, lab in zip(("l_km", "theta_deg", "phi_deg", "tension_N"), axs, ("l [km]", "Theta [deg]", "phi [deg]", "tension [N]")):
        for n in names:
            h = results[n]["history"]
            ax.plot(h["t_min"], h[key], label=n, lw=1.2)
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axs[0].legend()
    axs[-1].set_xlabel("t [min]")
    axs[0].set_title(f"{env_id}, paper's case")
    fig.tight_layout()
    fig.savefig(out / "time_histories.png", dpi=110)
    plt.close(fig)
    # Ground tracks.
    longest = max(names, key=lambda n: len(results[n]["history"]["t_min"]))
    tracks = {"host": (results[longest]["history"]["host_lat_deg"], results[longest]["history"]["host_lon_deg"])}
    for n in names:
        h = results[n]["history"]
        tracks[f"subsatellite ({n})"] = (h["sub_lat_deg"], h["sub_lon_deg"])
    title = f"Ground tracks, {env_id}, paper's case"
    try:
        from tether_env.groundtrack_plot import plot_ground_tracks  # type: ignore[import-not-found]
    except Exception:  # noqa: BLE001
        plot_ground_tracks = None
    if plot_ground_tracks is not None:
        plot_ground_tracks({k: (np.asarray(a), np.asarray(b)) for k, (a, b) in tracks.items()}, str(out / "ground_tracks.png"), title=title)
    else:
        fig, ax = plt.subplots(figsize=(8, 4))
        for k, (lat, lon) in tracks.items():
            lon = np.asarray(lon, dtype=float)
            lat = np.asarray(lat, dtype=float)
            jumps = np.flatnonzero(np.abs(np.diff(lon)) > 180) + 1
            for i, (a, b) in enumerate(zip(np.r_[0, jumps], np.r_[jumps, len(lon)])):
                ax.plot(lon[a:b], lat[a:b], lw=1, color=f"C{list(tracks).index(k)}", label=k if i == 0 else None)
        ax.set_xlim(-180, 180)
        ax.set_ylim(-90, 90)
        ax.set_xlabel("longitude [deg]")
        ax.set_ylabel("latitude [deg]")
        ax.set_title(title)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "ground_tracks.png", dpi=110)
        plt.close(fig)


# ---------------------------------------------------------------------------------------------
# Main
# ---------------------------------------------------------------------------------------------
def read_saved_config(path: Path | None) -> dict[str, Any]:
    if path is None or not path.is_file():
        return {}
    try:
        return yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError:
        return {}


def default_out(algo: str, env_id: str, seed: int) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = ROOT / "runs" / f"{algo}_{env_id}_seed{seed}_{stamp}"
    p, i = base, 1
    while p.exists():
        p = base.with_name(f"{base.name}_{i}")
        i += 1
    return p


def prepare(args) -> dict[str, Any]:
    """Resolve and validate everything; raises UsageError. Nothing is trained or written here."""
    from agents.learned import detect_algo, find_run_files

    if args.evaluate and args.resume:
        raise UsageError("--evaluate and --resume are exclusive")
    for name in ("timesteps", "n_envs", "eval_episodes", "checkpoint_freq", "torch_threads"):
        v = getattr(args, name)
        if v is not None and v < (0 if name == "timesteps" else 1):
            raise UsageError(f"--{name.replace('_', '-')} must be {'>= 0' if name == 'timesteps' else '>= 1'}, got {v}")
    saved: dict[str, Any] = {}
    files = None
    src = args.evaluate or args.resume
    if src is not None:
        try:
            files = find_run_files(src)
        except FileNotFoundError as e:
            raise UsageError(str(e)) from None
        saved = read_saved_config(files.config)
        if args.algo is None:
            try:
                args.algo = saved.get("algo") or detect_algo(files.model)
            except (ValueError, KeyError, OSError) as e:
                raise UsageError(str(e)) from None
        if args.env is None:
            args.env = saved.get("env_id")
    algo = args.algo or "ppo"
    env_id = args.env or "TetherRetrieve-v0"
    if args.tensorboard is not None and not args.evaluate:
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            raise UsageError("--tensorboard needs the tensorboard package (pip install tensorboard)") from None
    cli_env_kw = parse_kv(args.env_kwargs, "--env-kwargs")
    cli_eval_kw = parse_kv(args.eval_env_kwargs, "--eval-env-kwargs") if args.eval_env_kwargs is not None else None
    overrides = parse_kv(args.hyperparams, "--hyperparams")

    if saved and args.config is None and not overrides:
        cfg = dict(saved.get("hyperparams") or {})
        cfg.update({k: saved[k] for k in SPECIAL_KEYS if k in saved})
    else:
        cfg = load_config(algo, env_id, args.config)
    cfg.update(overrides)
    special, algo_kwargs = split_config(algo, cfg)

    env_kwargs = dict(special.get("env_kwargs") or {})
    env_kwargs.update(cli_env_kw)
    if cli_eval_kw is not None:
        eval_kwargs = cli_eval_kw
    elif cli_env_kw:
        eval_kwargs = {k: v for k, v in env_kwargs.items() if k != "randomize"}
    elif special.get("eval_env_kwargs") is not None:
        eval_kwargs = dict(special["eval_env_kwargs"])
    else:
        eval_kwargs = {k: v for k, v in env_kwargs.items() if k != "randomize"}
    if not args.evaluate:
        check_env_kwargs(env_id, env_kwargs, "--env-kwargs / config env_kwargs")
    check_env_kwargs(env_id, eval_kwargs, "--eval-env-kwargs / config eval_env_kwargs")

    norm = special.get("normalize", False)
    if not isinstance(norm, (bool, dict)):
        raise UsageError(f"config normalize must be true/false or a dict, got {norm!r}")
    if isinstance(norm, dict):
        from stable_baselines3.common.vec_env import VecNormalize

        bad = sorted(set(norm) - set(inspect.signature(VecNormalize.__init__).parameters) - {"self", "venv"})
        if bad:
            raise UsageError(f"unknown normalize (VecNormalize) key(s) {bad}")
    policy = special.get("policy", "MlpPolicy")
    if policy not in ("MlpPolicy",):
        raise UsageError(f"policy must be MlpPolicy (observations are a flat Box), got {policy!r}")

    timesteps = args.timesteps if args.timesteps is not None else int(float(special.get("n_timesteps", 100000)))
    n_envs = args.n_envs or int(special.get("n_envs", 1))
    eval_episodes = args.eval_episodes or int(special.get("eval_episodes", 10))
    ckpt_freq = args.checkpoint_freq or int(float(special.get("checkpoint_freq", 50000)))

    seeds = list(dict.fromkeys(args.seed))
    if args.evaluate or args.resume:
        if len(seeds) > 1:
            raise UsageError("--evaluate/--resume take a single --seed")
    outs: list[Path] = []
    for s in seeds:
        if args.out is None:
            outs.append(default_out(algo if not args.evaluate else f"eval_{algo}", env_id, s))
        elif len(seeds) == 1:
            outs.append(args.out)
        else:
            outs.append(args.out / f"seed{s}")
    for o in outs:
        check_out_dir(o, args.force)
    return {
        "algo": algo,
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "eval_env_kwargs": eval_kwargs,
        "hyperparams": algo_kwargs,
        "special": special,
        "normalize": norm,
        "policy": policy,
        "timesteps": timesteps,
        "n_envs": n_envs,
        "eval_episodes": eval_episodes,
        "checkpoint_freq": ckpt_freq,
        "seeds": seeds,
        "outs": outs,
        "files": files,
    }


def resolved_config(plan: dict, seed: int, vec_backend: str = "") -> dict[str, Any]:
    cfg = {
        "algo": plan["algo"],
        "env_id": plan["env_id"],
        "seed": seed,
        "n_timesteps": plan["timesteps"],
        "n_envs": plan["n_envs"],
        "policy": plan["policy"],
        "normalize": plan["normalize"],
        "env_kwargs": plan["env_kwargs"],
        "eval_env_kwargs": plan["eval_env_kwargs"],
        "checkpoint_freq": plan["checkpoint_freq"],
        "eval_episodes": plan["eval_episodes"],
        "hyperparams": plan["hyperparams"],
        **({"action_noise_std": plan["special"]["action_noise_std"]} if plan["special"].get("action_noise_std") else {}),
        **{k: plan["special"][k] for k in ("residual_scale", "residual_base", "equilibrium_scale", "obs_features") if plan["special"].get(k)},
        "vec_env": vec_backend,
    }
    if plan["files"] is not None:
        cfg["resumed_from" if plan.get("mode") == "resume" else "evaluated"] = str(plan["files"].model)
    return _yaml_safe(cfg)


def train_one(plan: dict, seed: int, out: Path, args) -> None:
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.learned import LearnedPolicy, algo_class, load_vecnormalize

    torch.set_num_threads(args.torch_threads)
    algo, env_id = plan["algo"], plan["env_id"]
    cls = algo_class(algo)
    out.mkdir(parents=True, exist_ok=True)
    venv, backend = make_training_vec_env(env_id, plan["n_envs"], seed, plan["env_kwargs"])
    files = plan["files"]
    norm = plan["normalize"]
    from agents.learned import ResidualMixer, env_scenario
    from tether_env.envs.core import make_params

    residual = ResidualMixer.from_config(make_params(env_scenario(env_id), **plan["env_kwargs"]), plan["special"])
    if residual is not None:
        venv = ResidualVecEnv(venv, residual)
    if files is not None and files.vecnormalize is not None:
        venv = VecNormalize.load(str(files.vecnormalize), venv)
        venv.training = True
    elif norm:
        nkw = dict(norm) if isinstance(norm, dict) else {}
        nkw.setdefault("gamma", plan["hyperparams"].get("gamma", 0.99))
        venv = VecNormalize(venv, **nkw)
    cfg = resolved_config(plan, seed, backend)
    write_text(out / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))
    write_text(out / "command.txt", " ".join(shlex.quote(a) for a in [sys.executable, *sys.argv]) + "\n")
    tb = str(args.tensorboard) if args.tensorboard else None
    off = algo in OFF_POLICY
    if files is not None:  # resume
        model = cls.load(str(files.model), env=venv, device=args.device, tensorboard_log=tb, verbose=args.verbose)
        if off and files.replay_buffer is not None:
            model.load_replay_buffer(str(files.replay_buffer))
        start = model.num_timesteps
        print(f"[train.py] resuming {files.model} at step {start}", flush=True)
    else:
        hp = dict(plan["hyperparams"])
        noise = plan["special"].get("action_noise_std")
        if noise:
            import numpy as np
            from stable_baselines3.common.noise import NormalActionNoise

            hp["action_noise"] = NormalActionNoise(np.zeros(1), float(noise) * np.ones(1))
        model = cls(plan["policy"], venv, seed=seed, device=args.device, tensorboard_log=tb, verbose=args.verbose, **hp)
        start = 0
    state = {"started": False}
    cbs = make_callbacks(out, plan["timesteps"], start, plan["checkpoint_freq"], not args.no_progress, off, state)
    t0 = time.time()
    interrupted = False
    try:
        model.learn(plan["timesteps"], callback=cbs, reset_num_timesteps=files is None, tb_log_name=f"{algo}_{env_id}_seed{seed}")
    except KeyboardInterrupt:
        interrupted = True
        print(f"\n[train.py] interrupted at step {model.num_timesteps}; saving and evaluating what was trained", flush=True)
    # Ignore further Ctrl-C while the final model is written.
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        save_run(model, venv, out, off)
        write_text(out / "train_summary.json", json.dumps({
            "num_timesteps": int(model.num_timesteps), "start_timesteps": int(start), "interrupted": interrupted,
            "wall_time_s": round(time.time() - t0, 1), "vec_env": backend,
        }, indent=2))
    finally:
        signal.signal(signal.SIGINT, old)
    print(f"[train.py] {model.num_timesteps} timesteps in {time.time() - t0:.0f} s; model saved to {out / 'model.zip'}", flush=True)
    obs_norm = load_vecnormalize(out / "vecnormalize.pkl") if isinstance(venv, VecNormalize) else None
    venv.close()
    mixer = ResidualMixer.from_config(make_params(env_scenario(env_id), **plan["eval_env_kwargs"]), plan["special"])
    policy = LearnedPolicy(model, obs_norm, name=algo, residual=mixer)
    run_comparison(policy, algo, env_id, plan["eval_env_kwargs"], plan["eval_episodes"], args.eval_seed, out, not args.no_plots)


def evaluate_only(plan: dict, out: Path, args) -> None:
    import torch

    from agents.learned import load_learned_policy

    torch.set_num_threads(args.torch_threads)
    out.mkdir(parents=True, exist_ok=True)
    policy = load_learned_policy(plan["files"].model, algo=plan["algo"], env_id=plan["env_id"], env_kwargs=plan["eval_env_kwargs"])
    write_text(out / "config.yaml", yaml.safe_dump(resolved_config(plan, plan["seeds"][0]), sort_keys=False))
    write_text(out / "command.txt", " ".join(shlex.quote(a) for a in [sys.executable, *sys.argv]) + "\n")
    ep = plan["files"].model.parent / "episodes.csv"
    if ep.is_file():
        (out / "episodes.csv").write_text(ep.read_text())
    run_comparison(policy, plan["algo"], plan["env_id"], plan["eval_env_kwargs"], plan["eval_episodes"], args.eval_seed, out, not args.no_plots)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        plan = prepare(args)
    except UsageError as e:
        parser.error(str(e))  # exits with status 2 and the message
    plan["mode"] = "evaluate" if args.evaluate else ("resume" if args.resume else "train")
    for seed, out in zip(plan["seeds"], plan["outs"]):
        print(f"[train.py] {plan['mode']} {plan['algo']} on {plan['env_id']} seed {seed} -> {out}", flush=True)
        if args.evaluate:
            evaluate_only(plan, out, args)
        else:
            train_one(plan, seed, out, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
