"""An SB3 ``model.zip`` of a shipped policy, for the tests of zip loading (the shipped models hold
only the pickle-free ``policy.npz``): a PPO whose policy has the shipped weights, saved once."""

from __future__ import annotations

import shutil
import tempfile
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@lru_cache(maxsize=None)
def _made(name: str) -> Path:
    import gymnasium as gym
    from stable_baselines3 import PPO

    from agents.safe_model import load_policy_npz

    safe = load_policy_npz(ROOT / "agents" / "pretrained" / name / "policy.npz")

    class Shapes(gym.Env):  # only the spaces: PPO's constructor needs an env
        observation_space, action_space = safe.observation_space, safe.action_space

        def reset(self, *, seed=None, options=None):
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, True, False, {}

    kw = {k: v for k, v in safe.meta["kwargs"].items() if k in ("net_arch", "log_std_init", "ortho_init")}
    import torch as th

    model = PPO("MlpPolicy", Shapes(), n_steps=64, batch_size=64, device="cpu",
                policy_kwargs={**kw, "activation_fn": getattr(th.nn, safe.meta["activation_fn"])})
    model.policy.load_state_dict(safe.policy.state_dict())
    path = Path(tempfile.mkdtemp(prefix="sb3zip")) / "model.zip"
    model.save(path)
    return path


def shipped_zip(name: str = "ppo_TetherDeploy-v0") -> Path:
    """The path of an SB3 zip with the shipped policy ``name``'s weights (made once per session)."""
    return _made(name)


def zip_run(dst: Path, name: str = "ppo_TetherDeploy-v0") -> Path:
    """A run dir ``dst`` as an older run had it: the shipped config and statistics, and an SB3 zip
    instead of the policy.npz."""
    dst.mkdir(parents=True, exist_ok=True)
    src = ROOT / "agents" / "pretrained" / name
    for f in ("config.yaml", "vecnormalize.npz"):
        shutil.copy(src / f, dst / f)
    shutil.copy(shipped_zip(name), dst / "model.zip")
    return dst
