"""Search spaces of ``train.py --optimize``, one sampler per algorithm (rl-zoo3 style).

Each ``sample_<algo>(trial)`` draws the raw Optuna parameters (log-scale reparametrisations such
as ``one_minus_gamma``, categorical names such as ``net_arch = "medium"``); :func:`to_hyperparams`
turns raw parameters into SB3 keyword arguments. The raw parameters are what the study stores,
so a stored trial (and ``best_hyperparams.yml``) is rebuilt from them by the same function.

The action-map knobs (``residual_scale`` / ``equilibrium_scale``) are sampled only when asked
(``action_map=True``) and only when the base configuration uses that action map.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

#: Network sizes by name: hidden layers of the actor and critic (shared spec).
NET_ARCH = {"small": [64, 64], "medium": [128, 128], "large": [256, 256]}


def sample_ppo(trial: Any) -> dict[str, Any]:
    """PPO: learning rate, n_steps, batch size, gamma, GAE lambda, entropy, clip range, epochs, net."""
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 1e-3, log=True),
        "n_steps": trial.suggest_categorical("n_steps", [256, 512, 1024, 2048]),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256, 512]),
        # gamma in [0.95, 0.9999]: log-uniform in the horizon 1 / (1 - gamma).
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 1e-4, 0.05, log=True),
        "gae_lambda": trial.suggest_float("gae_lambda", 0.8, 0.99),
        "ent_coef": trial.suggest_float("ent_coef", 1e-8, 1e-2, log=True),
        "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3]),
        "n_epochs": trial.suggest_categorical("n_epochs", [5, 10, 20]),
        "net_arch": trial.suggest_categorical("net_arch", list(NET_ARCH)),
    }


def sample_a2c(trial: Any) -> dict[str, Any]:
    """A2C: learning rate, n_steps, gamma, GAE lambda, entropy, net."""
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 3e-3, log=True),
        "n_steps": trial.suggest_categorical("n_steps", [5, 8, 16, 32, 64, 128]),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 1e-4, 0.05, log=True),
        "gae_lambda": trial.suggest_float("gae_lambda", 0.8, 1.0),
        "ent_coef": trial.suggest_float("ent_coef", 1e-8, 1e-2, log=True),
        "net_arch": trial.suggest_categorical("net_arch", list(NET_ARCH)),
    }


def _sample_off_policy(trial: Any) -> dict[str, Any]:
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 3e-3, log=True),
        "batch_size": trial.suggest_categorical("batch_size", [64, 128, 256, 512]),
        "buffer_size": trial.suggest_categorical("buffer_size", [10_000, 100_000, 1_000_000]),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 1e-4, 0.05, log=True),
        "tau": trial.suggest_categorical("tau", [0.001, 0.005, 0.01, 0.02, 0.05]),
        # One gradient step per environment step collected: gradient_steps = train_freq.
        "train_freq": trial.suggest_categorical("train_freq", [1, 4, 8, 16]),
        "learning_starts": trial.suggest_categorical("learning_starts", [0, 1000, 10_000]),
        "net_arch": trial.suggest_categorical("net_arch", list(NET_ARCH)),
    }


def sample_sac(trial: Any) -> dict[str, Any]:
    """SAC: the off-policy space (tau, buffer, train frequency, ...); entropy tuned by SAC itself."""
    return _sample_off_policy(trial)


def sample_td3(trial: Any) -> dict[str, Any]:
    """TD3 / DDPG: the off-policy space plus the Gaussian exploration noise."""
    p = _sample_off_policy(trial)
    p["action_noise_std"] = trial.suggest_float("action_noise_std", 0.02, 0.5, log=True)
    return p


SAMPLERS: dict[str, Callable[[Any], dict[str, Any]]] = {
    "ppo": sample_ppo,
    "a2c": sample_a2c,
    "sac": sample_sac,
    "td3": sample_td3,
    "ddpg": sample_td3,
}

#: Raw parameters that are not SB3 keyword arguments of the same name.
_SPECIAL = {"one_minus_gamma", "net_arch", "train_freq", "action_noise_std", "residual_scale", "equilibrium_scale"}


def sample_action_map(trial: Any, base: Mapping[str, Any]) -> dict[str, Any]:
    """The action map's scale, log-uniform, when the base configuration uses one (else nothing)."""
    if float(base.get("residual_scale") or 0) > 0:
        return {"residual_scale": trial.suggest_float("residual_scale", 0.05, 1.0, log=True)}
    if float(base.get("equilibrium_scale") or 0) > 0:
        return {"equilibrium_scale": trial.suggest_float("equilibrium_scale", 0.05, 1.0, log=True)}
    return {}


def sample(algo: str, trial: Any, base: Mapping[str, Any] | None = None, action_map: bool = False) -> dict[str, Any]:
    """Draw one trial's raw parameters for ``algo``.

    Raises:
        ValueError: an algorithm without a search space.
    """
    if algo not in SAMPLERS:
        raise ValueError(f"no search space for algorithm {algo!r}; allowed: {sorted(SAMPLERS)}")
    raw = SAMPLERS[algo](trial)
    if action_map:
        raw.update(sample_action_map(trial, base or {}))
    return raw


def policy_kwargs_dict(value: Any) -> dict[str, Any]:
    """A config's ``policy_kwargs`` (a dict, or the string ``"dict(net_arch=[64, 64], ...)"`` of
    the shipped YAML) as a dict of plain data, parsed as the harness parses it
    (:func:`agents.harness.config.parse_policy_kwargs`).

    Raises:
        ValueError: not a dict of literals (the harness's UsageError is a ValueError).
    """
    from agents.harness.config import parse_policy_kwargs

    return {} if value is None else parse_policy_kwargs(value)


def to_hyperparams(algo: str, raw: Mapping[str, Any], base: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Raw trial parameters -> config keys (SB3 kwargs and train.py's special keys).

    ``gamma = 1 - one_minus_gamma``; ``net_arch`` by name into ``policy_kwargs`` (other keys of
    the base's policy_kwargs, e.g. ``log_std_init``, are kept); ``gradient_steps = train_freq``;
    PPO's batch size is capped at ``n_steps * n_envs`` (SB3 needs a minibatch within a rollout).
    """
    base = dict(base or {})
    out: dict[str, Any] = {k: v for k, v in raw.items() if k not in _SPECIAL}
    if "one_minus_gamma" in raw:
        out["gamma"] = round(1.0 - float(raw["one_minus_gamma"]), 10)
    if "net_arch" in raw:
        if raw["net_arch"] not in NET_ARCH:
            raise ValueError(f"net_arch {raw['net_arch']!r} is not one of {sorted(NET_ARCH)}")
        pk = policy_kwargs_dict(base.get("policy_kwargs"))
        pk["net_arch"] = list(NET_ARCH[raw["net_arch"]])
        out["policy_kwargs"] = pk
    if "train_freq" in raw:
        out["train_freq"] = int(raw["train_freq"])
        out["gradient_steps"] = int(raw["train_freq"])
    for k in ("action_noise_std", "residual_scale", "equilibrium_scale"):
        if k in raw:
            out[k] = float(raw[k])
    if algo == "ppo" and "batch_size" in out and "n_steps" in out:
        n_envs = int(base.get("n_envs", 1))
        out["batch_size"] = int(min(out["batch_size"], out["n_steps"] * n_envs))
    return out


def best_config(algo: str, env_id: str, base: Mapping[str, Any], raw: Mapping[str, Any]) -> dict[str, Any]:
    """The mapping ``--config`` reads: ``{env_id: base config with the trial's parameters}``."""
    cfg = dict(base)
    cfg.update(to_hyperparams(algo, raw, base))
    return {env_id: cfg}
