"""The run configuration: one frozen :class:`RunConfig`, built once, validated, with a YAML round trip.

Sources, lowest first: the shipped rl-zoo-style file ``tether_env/hyperparams/<algo>.yml`` (keyed
by env id) or ``--config``; for ``--resume``/``--evaluate`` the run's saved ``config.yaml``
instead; then flag overrides (``--hyperparams``, ``--env-kwargs``, ...). A flat "zoo" dict mixes
SB3 keyword arguments with the harness keys in :data:`SPECIAL_KEYS`; :func:`apply_overrides`
sorts them into the config's fields.

``policy_kwargs`` strings are parsed by :func:`parse_policy_kwargs`, an ``ast`` literal parser
(dicts, lists, tuples, numbers, strings, ``dict(...)`` with keywords and named activation
functions); nothing in a config is ever executed.

This module imports PyYAML and Stable-Baselines3 lazily, so that ``train.py --help`` works
without the ``train`` extra.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

__all__ = [
    "ACTIVATIONS",
    "ALGO_NAMES",
    "ActionMapConfig",
    "ENV_IDS",
    "HYPERPARAMS_DIR",
    "OFF_POLICY",
    "RunConfig",
    "SPECIAL_KEYS",
    "UsageError",
    "apply_overrides",
    "load_zoo_config",
    "parse_kv",
    "parse_policy_kwargs",
    "parse_value",
    "torch_policy_kwargs",
]

ENV_IDS = ("TetherDeploy-v0", "TetherRetrieve-v0")
ALGO_NAMES = ("ppo", "sac", "td3", "a2c", "ddpg")
#: A learned gain selector (agents.gain_selector): evaluated by train.py, trained by agents.harness.selector.
SELECTOR_ALGO = "selector"  # agents.loading.SELECTOR_ALGO
#: An NMPC run (agents.nmpc): evaluated by train.py, flown by train.py nmpc.
NMPC_ALGO = "nmpc"  # agents.loading.NMPC_ALGO
OFF_POLICY = ("sac", "td3", "ddpg")
#: The shipped hyperparameter files (beside this package in a clone and in site-packages alike).
HYPERPARAMS_DIR = Path(__file__).resolve().parents[2] / "tether_env" / "hyperparams"

#: Config keys that are not keyword arguments of the SB3 algorithm.
SPECIAL_KEYS = {
    "n_timesteps": "default --timesteps",
    "n_envs": "default --n-envs",
    "policy": "SB3 policy name (MlpPolicy)",
    "normalize": "VecNormalize: true/false or a dict of VecNormalize kwargs",
    "env_kwargs": "extra env kwargs for training (merged under --env-kwargs)",
    "eval_env_kwargs": "env kwargs of the comparison (default: the training env kwargs without 'randomize')",
    "checkpoint_freq": "timesteps between checkpoints",
    "val_freq": "timesteps between validations on training-seed missions; the best-validated weights are kept (0: off, the final weights)",
    "eval_episodes": "default --eval-episodes",
    "eval_sets": "default --eval-sets: a list (or comma-separated string) of paper, randomized, missions",
    "eval_missions": "default --eval-missions (size of the mission set)",
    "residual_scale": "learn a residual on a base law: T = T_law + scale * 3 Lambda * a (0/absent: plain policy)",
    "equilibrium_scale": "act in units of the local equilibrium tension: T = 3 Lambda (1 + scale * a) (0/absent: plain policy)",
    "residual_base": "the law under residual_scale: mission_function (default), length_rate or rate_tracking",
    "residual_units": "the unit of a residual: equilibrium (3 Lambda, default) or law (the larger of the clipped base tension and 3 Lambda)",
    "obs_features": "append ln(l/lm)/ln(l_max/l_min) and asinh(Lambda'/Lambda) to the policy's observation",
    "residual_finish": "a length ratio g >= 1: the residual is off once l is within g of lm or past it (the base law flies the finish; absent: off)",
    "action_noise_std": "off-policy exploration: std of Gaussian action noise (NormalActionNoise)",
    "es_finetune": "after training, fine-tune the output layer by CMA-ES into <out>/es: a dict of the ES engine's "
                   "settings (generations, popsize, sigma0, missions, paper_starts, validation_missions); "
                   "generations 0 or absent: off",
}

#: The ES stage's settings (``es_finetune``) and their defaults (:func:`agents.harness.es.finetune`'s).
ES_STAGE_DEFAULTS = {"generations": 0, "popsize": 10, "sigma0": 0.02, "missions": 200, "paper_starts": 8,
                     "validation_missions": 200}


def check_es_stage(v: Any) -> dict[str, Any]:
    """``es_finetune`` with every key of :data:`ES_STAGE_DEFAULTS` (UsageError for unknown keys or bad values)."""
    if v is None:
        v = {}
    if not isinstance(v, Mapping):
        raise UsageError(f"es_finetune must be a mapping of {sorted(ES_STAGE_DEFAULTS)}, got {v!r}")
    bad = sorted(set(v) - set(ES_STAGE_DEFAULTS))
    if bad:
        raise UsageError(f"unknown es_finetune key(s) {bad}; allowed: {sorted(ES_STAGE_DEFAULTS)}")
    out = {**ES_STAGE_DEFAULTS, **v}
    for k, lo in (("generations", 0), ("popsize", 4), ("missions", 0), ("paper_starts", 0), ("validation_missions", 1)):
        out[k] = _pos_int(f"es_finetune.{k}", out[k], lo)
    sg = out["sigma0"]
    if isinstance(sg, bool) or not isinstance(sg, (int, float)) or not (math.isfinite(sg) and 0 < sg < 1):
        raise UsageError(f"es_finetune.sigma0 must be a number in (0, 1), got {sg!r}")
    out["sigma0"] = float(sg)
    return out

#: torch.nn activations a ``policy_kwargs`` may name (``activation_fn``), by class name.
ACTIVATIONS = (
    "ReLU", "Tanh", "ELU", "LeakyReLU", "SiLU", "GELU", "Sigmoid", "Softplus", "SELU", "Mish", "CELU",
    "Hardtanh", "Hardswish", "Identity",
)
_ACTIVATION_MODULES = ("nn", "torch.nn", "th.nn", "torch.nn.modules.activation", "torch.nn.modules.linear")

#: Keys of a saved config.yaml that are records, not settings.
_INFO_KEYS = ("vec_env", "resumed_from", "evaluated", "obs_dim", "es_finetuned", "selector_fit")

#: Algorithm kwargs a resumed model can take on (SB3 ``load(**kwargs)`` sets them before
#: ``_setup_model`` rebuilds schedules and buffers); any other change is refused.
RESUMABLE = {
    "on": ("learning_rate", "n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "clip_range",
           "clip_range_vf", "ent_coef", "vf_coef", "max_grad_norm", "target_kl", "normalize_advantage"),
    "off": ("learning_rate", "batch_size", "tau", "gamma", "train_freq", "gradient_steps", "learning_starts",
            "policy_delay", "target_policy_noise", "target_noise_clip", "target_update_interval"),
}


class UsageError(ValueError):
    """A bad flag, env kwarg or config key: reported before training starts."""


# ---------------------------------------------------------------------------------------------
# Literal parsing
# ---------------------------------------------------------------------------------------------
def parse_value(text: str, where: str = "the value") -> Any:
    """A ``key=value`` value: a Python literal if it is one, else YAML, else the string itself.

    An empty value is an error (``l0_km=`` must not silently mean the default), and so is YAML past
    the safe reader's limits (:func:`agents.safe_io.load_yaml`: nesting, aliases, size).
    """
    if not text.strip():
        raise UsageError("empty value")
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        pass
    from agents.safe_io import LimitError, load_yaml

    try:
        return load_yaml(text, where)
    except LimitError as e:
        raise UsageError(str(e)) from None
    except ValueError:
        return text  # not YAML either: the string itself


def parse_kv(items: list[str] | None, what: str) -> dict[str, Any]:
    """``["k=v", ...]`` -> ``{k: parse_value(v)}``; UsageError for a bad entry, naming ``what``."""
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise UsageError(f"{what} entries must look like key=value, got {item!r}")
        k, v = item.split("=", 1)
        k = k.strip()
        if not k.isidentifier():
            raise UsageError(f"{what}: bad key {k!r} in {item!r}")
        if not v.strip():
            raise UsageError(f"{what}: {k} has an empty value in {item!r}; give a value or leave the key out")
        out[k] = parse_value(v, f"the value of {what} {k}")
    return out


def _dotted(node: ast.AST) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        head = _dotted(node.value)
        return None if head is None else f"{head}.{node.attr}"
    return None


def _activation_name(text: str) -> str | None:
    mod, _, name = text.rpartition(".")
    if name in ACTIVATIONS and (not mod or mod in _ACTIVATION_MODULES):
        return name
    return None


def _literal(node: ast.AST, where: str) -> Any:
    """Evaluate an allowed literal node; UsageError for anything else (calls, names, operators...)."""
    if isinstance(node, ast.Constant) and (node.value is None or isinstance(node.value, (bool, int, float, str))):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _literal(node.operand, where)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise UsageError(f"{where}: a sign applies to numbers only")
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, (ast.List, ast.Tuple)):
        vals = [_literal(e, where) for e in node.elts]
        return vals if isinstance(node, ast.List) else tuple(vals)
    if isinstance(node, ast.Dict):
        out = {}
        for k, v in zip(node.keys, node.values):
            key = None if k is None else _literal(k, where)
            if not isinstance(key, str):
                raise UsageError(f"{where}: dict keys must be strings")
            out[key] = _literal(v, where)
        return out
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args:
        if any(kw.arg is None for kw in node.keywords):
            raise UsageError(f"{where}: dict(**...) is not allowed")
        return {kw.arg: _literal(kw.value, where) for kw in node.keywords}
    name = _dotted(node)
    if name is not None and _activation_name(name):
        return _activation_name(name)
    raise UsageError(
        f"{where}: {ast.unparse(node)!r} is not allowed; only dicts, lists, tuples, numbers, strings and "
        f"activation functions ({', '.join(ACTIVATIONS)}) are"
    )


def _check_plain(value: Any, where: str) -> Any:
    """A YAML-given policy_kwargs value: only plain data (a class here would come from a pickle)."""
    if isinstance(value, dict):
        return {str(k): _check_plain(v, where) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_check_plain(v, where) for v in value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise UsageError(f"{where}: {value!r} is not plain data")


def parse_policy_kwargs(value: Any) -> dict[str, Any]:
    """``policy_kwargs`` from a config: a dict, or a string such as ``"dict(net_arch=[64, 64])"``.

    Strings are parsed with :mod:`ast` (never evaluated). ``activation_fn`` is returned as a class
    name from :data:`ACTIVATIONS` (``"ReLU"``); :func:`torch_policy_kwargs` makes it a class.
    """
    where = "policy_kwargs"
    if isinstance(value, str):
        try:
            tree = ast.parse(value.strip(), mode="eval")
        except SyntaxError as e:
            raise UsageError(f"{where} {value!r} is not a literal: {e.msg}") from None
        value = _literal(tree.body, where)
    else:
        value = _check_plain(value, where)
    if not isinstance(value, dict):
        raise UsageError(f"{where} must be a dict, got {value!r}")
    act = value.get("activation_fn")
    if act is not None:
        name = _activation_name(act) if isinstance(act, str) else None
        if name is None:
            raise UsageError(f"{where}: activation_fn {act!r} is not one of {', '.join(ACTIVATIONS)}")
        value["activation_fn"] = name
    return value


def torch_policy_kwargs(pk: Mapping[str, Any]) -> dict[str, Any]:
    """``policy_kwargs`` for SB3: the activation name becomes the ``torch.nn`` class."""
    out = dict(pk)
    if isinstance(out.get("activation_fn"), str):
        import torch.nn as nn

        out["activation_fn"] = getattr(nn, out["activation_fn"])
    return out


# ---------------------------------------------------------------------------------------------
# Hyperparameter checks
# ---------------------------------------------------------------------------------------------
def _num(k: str, v: Any, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
         hi_open: bool = False, integer: bool = False) -> float | int:
    if isinstance(v, str):
        try:
            v = float(v) if not integer else int(float(v))
        except ValueError:
            raise UsageError(f"hyperparameter {k} must be a number, got {v!r}") from None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise UsageError(f"hyperparameter {k} must be a number, got {v!r}")
    if integer and float(v) != int(v):
        raise UsageError(f"hyperparameter {k} must be an integer, got {v!r}")
    if not math.isfinite(v):
        raise UsageError(f"hyperparameter {k} must be finite, got {v!r}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise UsageError(f"hyperparameter {k} must be {'>' if lo_open else '>='} {lo}, got {v!r}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise UsageError(f"hyperparameter {k} must be {'<' if hi_open else '<='} {hi}, got {v!r}")
    return int(v) if integer else v


#: key -> _num options, for every numeric SB3 kwarg of the five algorithms.
_RULES: dict[str, dict[str, Any]] = {
    "learning_rate": dict(lo=0, lo_open=True),
    "n_steps": dict(lo=1, integer=True),
    "batch_size": dict(lo=1, integer=True),
    "n_epochs": dict(lo=1, integer=True),
    "gamma": dict(lo=0, hi=1, lo_open=True),
    "gae_lambda": dict(lo=0, hi=1),
    "clip_range": dict(lo=0, lo_open=True),
    "clip_range_vf": dict(lo=0, lo_open=True),
    "vf_coef": dict(lo=0),
    "max_grad_norm": dict(lo=0, lo_open=True),
    "target_kl": dict(lo=0, lo_open=True),
    "tau": dict(lo=0, hi=1, lo_open=True),
    "buffer_size": dict(lo=1, integer=True),
    "learning_starts": dict(lo=0, integer=True),
    "gradient_steps": dict(lo=-1, integer=True),
    "policy_delay": dict(lo=1, integer=True),
    "target_policy_noise": dict(lo=0),
    "target_noise_clip": dict(lo=0),
    "target_update_interval": dict(lo=1, integer=True),
    "rms_prop_eps": dict(lo=0, lo_open=True),
    "sde_sample_freq": dict(lo=-1, integer=True),
    "stats_window_size": dict(lo=1, integer=True),
}


#: The widest layer and the most weights of one network ``policy_kwargs`` may ask for (the shipped
#: policies: 64 wide, 5k weights; a 2048 x 2048 network has 4.2M).
MAX_LAYER_WIDTH = 65536
MAX_NET_PARAMS = 20_000_000
#: Observation entries and bytes per stored transition of a replay buffer, for its size estimate:
#: the env's observation plus the action map's features, twice (obs, next_obs), action, reward, done, timeout.
_BUFFER_OBS = 13
_BUFFER_BYTES = 4 * (2 * _BUFFER_OBS + 1 + 3)


def _memory_bytes() -> int | None:
    """This machine's physical memory [bytes] (None if unknown)."""
    import os

    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def check_net_arch(net_arch: Any, n_in: int = _BUFFER_OBS) -> None:
    """UsageError unless ``net_arch`` is SB3's: a list of layer widths, or a dict of such lists (``pi``,
    ``vf``, ``qf``), each width an integer in 1..:data:`MAX_LAYER_WIDTH`, and each network at most
    :data:`MAX_NET_PARAMS` weights."""
    where = "policy_kwargs net_arch"
    nets = net_arch if isinstance(net_arch, dict) else {"": net_arch}
    bad_keys = sorted(set(nets) - {"", "pi", "vf", "qf"})
    if bad_keys:
        raise UsageError(f"{where}: unknown key(s) {bad_keys}; a dict net_arch has pi, vf and/or qf")
    for key, widths in nets.items():
        name = f"{where}{f'[{key!r}]' if key else ''}"
        if not isinstance(widths, (list, tuple)):
            raise UsageError(f"{name} must be a list of layer widths (e.g. [64, 64]) or a dict of them, got {widths!r}")
        for w in widths:
            if isinstance(w, bool) or not isinstance(w, int) or not 1 <= w <= MAX_LAYER_WIDTH:
                raise UsageError(f"{name}: layer width {w!r} must be an integer in 1..{MAX_LAYER_WIDTH}")
        sizes = [n_in, *widths, 1]
        n = sum((a + 1) * b for a, b in zip(sizes, sizes[1:]))
        if n > MAX_NET_PARAMS:
            raise UsageError(f"{name} {list(widths)} has {n:,} weights, more than the {MAX_NET_PARAMS:,} a network may have")


def check_hyperparams(algo: str, hp: Mapping[str, Any], n_envs: int) -> dict[str, Any]:
    """Validated SB3 kwargs: known keys only, numbers in range; UsageError naming the value."""
    import inspect

    from agents.loading import algo_class

    if algo == SELECTOR_ALGO:  # a gain selector's settings live in its config record, not here
        if hp:
            raise UsageError(f"a gain selector takes no hyperparameters (its fit is in the 'selector_fit' record), got {sorted(hp)}")
        return {}
    if algo == NMPC_ALGO:  # the controller's settings live in its nmpc.json
        if hp:
            raise UsageError(f"an NMPC run takes no hyperparameters (its settings are in its nmpc.json), got {sorted(hp)}")
        return {}
    cls = algo_class(algo)
    allowed = set(inspect.signature(cls.__init__).parameters) - {
        "self", "env", "policy", "verbose", "tensorboard_log", "seed", "device", "_init_setup_model"}
    bad = sorted(set(hp) - allowed)
    if bad:
        raise UsageError(
            f"unknown hyperparameter(s) for {algo}: {bad}. Allowed: {sorted(allowed)} "
            f"and the harness keys {sorted(SPECIAL_KEYS)}"
        )
    out = dict(hp)
    for k, v in hp.items():
        if k in _RULES and v is not None:
            out[k] = _num(k, v, **_RULES[k])
    if "ent_coef" in out:
        v = out["ent_coef"]
        if not (algo == "sac" and isinstance(v, str) and v.startswith("auto")):
            out["ent_coef"] = _num("ent_coef", v, lo=0)
    if gs := out.get("gradient_steps"):
        if gs == 0:
            raise UsageError("hyperparameter gradient_steps must be >= 1 or -1, got 0")
    if "train_freq" in out:
        tf = out["train_freq"]
        if isinstance(tf, (list, tuple)):
            if len(tf) != 2 or tf[1] not in ("step", "episode"):
                raise UsageError(f"hyperparameter train_freq must be an int or [int, 'step'|'episode'], got {tf!r}")
            out["train_freq"] = [_num("train_freq", tf[0], lo=1, integer=True), tf[1]]
        else:
            out["train_freq"] = _num("train_freq", tf, lo=1, integer=True)
    if algo in ("ppo", "a2c"):
        n_steps = out.get("n_steps", 2048 if algo == "ppo" else 5)
        if algo == "ppo" and n_steps * n_envs < 2:
            raise UsageError(f"n_steps * n_envs must be > 1 for PPO (advantage normalization), got {n_steps} * {n_envs}")
        if algo == "ppo" and out.get("batch_size", 64) < 2:
            raise UsageError(f"hyperparameter batch_size must be > 1 for PPO, got {out['batch_size']}")
    if "policy_kwargs" in out:
        out["policy_kwargs"] = parse_policy_kwargs(out["policy_kwargs"])
        if out["policy_kwargs"].get("net_arch") is not None:
            check_net_arch(out["policy_kwargs"]["net_arch"])
    if algo in OFF_POLICY:
        n = int(out.get("buffer_size") or 1_000_000)
        need, mem = n * _BUFFER_BYTES, _memory_bytes()
        if mem is not None and need > mem:
            raise UsageError(f"hyperparameter buffer_size {n}: the replay buffer would take about {need / 2**30:,.1f} GiB "
                             f"({_BUFFER_BYTES} bytes a transition), more than this machine's {mem / 2**30:.1f} GiB of memory")
    return out


# ---------------------------------------------------------------------------------------------
# The config
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ActionMapConfig:
    """The learned policy's action map (:class:`agents.action_map.ResidualMixer`); all 0/False: plain.

    ``residual_scale`` takes precedence over ``equilibrium_scale`` when both are set.
    """

    residual_scale: float = 0.0
    residual_base: str = "mission_function"
    equilibrium_scale: float = 0.0
    obs_features: bool = False
    residual_units: str = "equilibrium"
    residual_finish: float | None = None
    #: The base law's gains (a law record, :func:`agents.rate_tracking.law_from_record`); only with
    #: ``residual_base: rate_tracking``, where a run records the gains it trains on.
    residual_base_gains: dict | None = None

    def __post_init__(self) -> None:
        from agents.action_map import ResidualMixer

        for k in ("residual_scale", "equilibrium_scale"):
            v = getattr(self, k)
            if v is None:
                v = 0.0
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise UsageError(f"{k} must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, k, float(v))
        base = self.residual_base or "mission_function"
        if base not in ResidualMixer.BASES:
            raise UsageError(f"residual_base must be one of {ResidualMixer.BASES}, got {base!r}")
        object.__setattr__(self, "residual_base", base)
        units = self.residual_units or "equilibrium"
        if units not in ResidualMixer.UNITS:
            raise UsageError(f"residual_units must be one of {ResidualMixer.UNITS}, got {units!r}")
        object.__setattr__(self, "residual_units", units)
        if not isinstance(self.obs_features, bool):
            raise UsageError(f"obs_features must be true or false, got {self.obs_features!r}")
        try:
            finish = ResidualMixer.check_finish(self.residual_finish)
        except ValueError as e:
            raise UsageError(str(e)) from None
        if finish is not None and not self.residual_scale:
            raise UsageError("residual_finish turns a residual off in the finish; it needs residual_scale > 0")
        object.__setattr__(self, "residual_finish", finish)
        if self.residual_base_gains is not None:
            from agents.rate_tracking import law_from_record

            if base != "rate_tracking" or not self.residual_scale:
                raise UsageError(f"residual_base_gains are the rate_tracking law's gains; they need residual_scale > 0 "
                                 f"and residual_base: rate_tracking, got residual_base {base!r}")
            try:
                law_from_record(self.residual_base_gains)
            except ValueError as e:
                raise UsageError(f"residual_base_gains: {e}") from None

    @property
    def active(self) -> bool:
        return bool(self.residual_scale or self.equilibrium_scale or self.obs_features)

    def as_flat(self) -> dict[str, Any]:
        """The config.yaml keys (only the set ones, as the shipped configs have them)."""
        out: dict[str, Any] = {}
        if self.residual_scale:
            out["residual_scale"] = self.residual_scale
            if self.residual_base != "mission_function":
                out["residual_base"] = self.residual_base
            if self.residual_units != "equilibrium":
                out["residual_units"] = self.residual_units
            if self.residual_finish is not None:
                out["residual_finish"] = self.residual_finish
            if self.residual_base_gains is not None:
                out["residual_base_gains"] = self.residual_base_gains
        if self.equilibrium_scale:
            out["equilibrium_scale"] = self.equilibrium_scale
        if self.obs_features:
            out["obs_features"] = True
        return out


def _plain(obj: Any) -> Any:
    """Plain YAML/JSON data (dicts, lists, numbers, strings)."""
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if obj is None or isinstance(obj, (str, bool, int, float)):
        return obj
    if isinstance(obj, type):
        return obj.__name__
    return repr(obj)


def _pos_int(name: str, v: Any, lo: int = 1) -> int:
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if isinstance(v, str):
        try:
            v = int(float(v))
        except ValueError:
            pass
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise UsageError(f"{name} must be an integer >= {lo}, got {v!r}")
    return v


@dataclass(frozen=True)
class RunConfig:
    """Everything a training/evaluation run needs; frozen and validated at construction.

    Attributes:
        algo: one of :data:`ALGO_NAMES`.
        env_id: one of :data:`ENV_IDS`.
        env_kwargs: TetherEnv kwargs of the training env.
        eval_env_kwargs: TetherEnv kwargs of the comparison env (all policies).
        hyperparams: SB3 algorithm kwargs (``policy_kwargs`` as plain data, see :func:`parse_policy_kwargs`).
        timesteps: training timesteps (for a resume: additional ones).
        n_envs: parallel training envs.
        seed: training seed (>= 0).
        policy: SB3 policy name (``MlpPolicy``).
        normalize: VecNormalize off (False), on (True) or its kwargs (dict).
        action_map: the policy's action map.
        action_noise_std: std of the Gaussian action noise (off-policy; 0: none).
        checkpoint_freq: timesteps between checkpoints.
        val_freq: timesteps between validations (:func:`agents.evaluation.sets.validation_score`,
            training seeds 2000..); the saved model is the best-validated one, the start included
            (0: no validation, the final weights).
        eval_episodes: episodes of the randomized set (the nominal exact case + N-1 randomized).
        eval_seed: base reset seed of the randomized set (12345: disjoint from training's and tuning's).
        eval_sets: the evaluation sets of the comparison (``agents.evaluation.sets.EVAL_SET_NAMES``).
        eval_missions: missions in the mission set.
        eval_mission_seed: base reset seed of the mission set (54321).
        es_finetune: the ES stage after training (:data:`ES_STAGE_DEFAULTS`; ``generations`` 0: none).
        device, torch_threads, verbose, progress, plots, tensorboard_log: how to run (not what).
    """

    algo: str = "ppo"
    env_id: str = "TetherRetrieve-v0"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_env_kwargs: dict[str, Any] = field(default_factory=dict)
    hyperparams: dict[str, Any] = field(default_factory=dict)
    timesteps: int = 100_000
    n_envs: int = 1
    seed: int = 0
    policy: str = "MlpPolicy"
    normalize: bool | dict[str, Any] = False
    action_map: ActionMapConfig = field(default_factory=ActionMapConfig)
    action_noise_std: float = 0.0
    checkpoint_freq: int = 50_000
    val_freq: int = 0
    eval_episodes: int = 10
    eval_seed: int = 12345
    eval_sets: tuple[str, ...] = ("paper", "randomized", "missions")
    eval_missions: int = 40
    eval_mission_seed: int = 54321
    es_finetune: dict[str, Any] = field(default_factory=dict)
    device: str = "cpu"
    torch_threads: int = 1
    verbose: int = 0
    progress: bool = True
    plots: bool = True
    tensorboard_log: str | None = None

    def __post_init__(self) -> None:
        s = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 - frozen: normalize in place
        if self.algo not in ALGO_NAMES + (SELECTOR_ALGO, NMPC_ALGO):
            raise UsageError(f"algo must be one of {ALGO_NAMES} (or {SELECTOR_ALGO!r}, a saved gain selector, or "
                             f"{NMPC_ALGO!r}, an NMPC run), "
                             f"got {self.algo!r}")
        if self.env_id not in ENV_IDS:
            raise UsageError(f"env_id must be one of {ENV_IDS}, got {self.env_id!r}")
        for k in ("env_kwargs", "eval_env_kwargs", "hyperparams"):
            v = getattr(self, k)
            if v is None:
                v = {}
            if not isinstance(v, Mapping):
                raise UsageError(f"{k} must be a mapping, got {v!r}")
            s(k, dict(v))
        s("timesteps", _pos_int("timesteps", self.timesteps, 0))
        s("n_envs", _pos_int("n_envs", self.n_envs))
        s("seed", _pos_int("seed", self.seed, 0))
        s("checkpoint_freq", _pos_int("checkpoint_freq", self.checkpoint_freq))
        s("val_freq", _pos_int("val_freq", self.val_freq, 0))
        s("eval_episodes", _pos_int("eval_episodes", self.eval_episodes))
        s("eval_seed", _pos_int("eval_seed", self.eval_seed, 0))
        s("eval_missions", _pos_int("eval_missions", self.eval_missions))
        s("eval_mission_seed", _pos_int("eval_mission_seed", self.eval_mission_seed, 0))
        s("es_finetune", check_es_stage(self.es_finetune))
        from agents.evaluation.sets import parse_eval_sets

        try:
            s("eval_sets", parse_eval_sets(self.eval_sets))
        except ValueError as e:
            raise UsageError(f"eval_sets: {e}") from None
        s("torch_threads", _pos_int("torch_threads", self.torch_threads))
        s("verbose", _pos_int("verbose", self.verbose, 0))
        if self.policy != "MlpPolicy":
            raise UsageError(f"policy must be MlpPolicy (observations are a flat Box), got {self.policy!r}")
        if not isinstance(self.normalize, (bool, dict)):
            raise UsageError(f"normalize must be true/false or a dict of VecNormalize kwargs, got {self.normalize!r}")
        if isinstance(self.normalize, dict):
            import inspect

            from stable_baselines3.common.vec_env import VecNormalize

            bad = sorted(set(self.normalize) - set(inspect.signature(VecNormalize.__init__).parameters) - {"self", "venv"})
            if bad:
                raise UsageError(f"unknown normalize (VecNormalize) key(s) {bad}")
        if isinstance(self.action_map, Mapping):
            s("action_map", ActionMapConfig(**self.action_map))
        am = self.action_map
        if am.residual_scale and am.residual_base == "rate_tracking" and am.residual_base_gains is None:
            # A residual on the tuned law records the gains it trains on: a later retune of the
            # shipped gains file must not change it.
            from agents.rate_tracking import tuned_law_record
            from tether_env import env_scenario

            s("action_map", dataclasses.replace(am, residual_base_gains=tuned_law_record(env_scenario(self.env_id))))
        v = self.action_noise_std or 0.0
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise UsageError(f"action_noise_std must be a finite number >= 0, got {v!r}")
        s("action_noise_std", float(v))
        s("hyperparams", check_hyperparams(self.algo, self.hyperparams, self.n_envs))

    # -- derived -----------------------------------------------------------------------------
    @property
    def off_policy(self) -> bool:
        return self.algo in OFF_POLICY

    def replace(self, **changes: Any) -> "RunConfig":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    # -- the flat form of config.yaml -------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The saved ``config.yaml`` form (the shipped models' layout, plus the run settings)."""
        d: dict[str, Any] = {
            "algo": self.algo, "env_id": self.env_id, "seed": self.seed, "n_timesteps": self.timesteps,
            "n_envs": self.n_envs, "policy": self.policy, "normalize": self.normalize,
            "env_kwargs": self.env_kwargs, "eval_env_kwargs": self.eval_env_kwargs,
            "checkpoint_freq": self.checkpoint_freq, "eval_episodes": self.eval_episodes, "eval_seed": self.eval_seed,
            "eval_sets": list(self.eval_sets), "eval_missions": self.eval_missions, "eval_mission_seed": self.eval_mission_seed,
            "hyperparams": self.hyperparams, **self.action_map.as_flat(),
        }
        if self.action_noise_std:
            d["action_noise_std"] = self.action_noise_std
        if self.val_freq:
            d["val_freq"] = self.val_freq
        if self.es_finetune["generations"]:
            d["es_finetune"] = dict(self.es_finetune)
        d.update(device=self.device, torch_threads=self.torch_threads, verbose=self.verbose,
                 progress=self.progress, plots=self.plots, tensorboard_log=self.tensorboard_log)
        return _plain(d)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], **overrides: Any) -> "RunConfig":
        """Inverse of :meth:`to_dict`; unknown keys are an error (record keys such as ``vec_env`` are skipped)."""
        d = dict(d)
        for k in _INFO_KEYS:
            d.pop(k, None)
        am = {k: d.pop(k) for k in ("residual_scale", "residual_base", "residual_units", "equilibrium_scale", "obs_features",
                                         "residual_finish", "residual_base_gains")
              if k in d}
        kw: dict[str, Any] = {}
        if "n_timesteps" in d:
            kw["timesteps"] = d.pop("n_timesteps")
        names = {f.name for f in dataclasses.fields(cls)} - {"action_map", "timesteps"}
        bad = sorted(set(d) - names)
        if bad:
            raise UsageError(f"unknown config key(s) {bad}; allowed: {sorted(names | {'n_timesteps', *am})}")
        kw.update(d)
        kw["action_map"] = ActionMapConfig(**am)
        kw.update(overrides)
        return cls(**kw)

    def to_yaml(self) -> str:
        import yaml

        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    @classmethod
    def from_yaml(cls, source: str | Path, **overrides: Any) -> "RunConfig":
        """From YAML text or a ``config.yaml`` path (a :class:`Path`)."""
        from agents.safe_io import load_yaml, read_text_limited

        where = "config"
        try:
            if isinstance(source, Path):
                where = str(source)
                source = read_text_limited(source)
            data = load_yaml(source, where)
        except ValueError as e:
            raise UsageError(str(e)) from None
        if not isinstance(data, dict):
            raise UsageError(f"{where} must be a mapping of config keys, got {type(data).__name__}")
        return cls.from_dict(data, **overrides)


# ---------------------------------------------------------------------------------------------
# Zoo files and overrides
# ---------------------------------------------------------------------------------------------
def load_zoo_config(algo: str, env_id: str, path: Path | None = None) -> dict[str, Any]:
    """The flat settings for ``env_id`` from an rl-zoo-style YAML (``default`` merged under the env's entry)."""
    from agents.safe_io import read_yaml

    cfg_path = Path(path) if path is not None else HYPERPARAMS_DIR / f"{algo}.yml"
    try:
        found = cfg_path.exists()
    except OSError as e:  # e.g. a name component over NAME_MAX bytes
        raise UsageError(f"config file {cfg_path}: not a usable path ({e.strerror or e})") from None
    if not found:
        raise UsageError(f"config file not found: {cfg_path}")
    try:
        data = read_yaml(cfg_path) or {}
    except ValueError as e:
        raise UsageError(f"config: {e}") from None
    if not isinstance(data, dict):
        raise UsageError(f"config {cfg_path} must map env ids to hyperparameter dicts, got {type(data).__name__}")
    unknown_ids = [k for k in data if k not in ENV_IDS and k != "default"]
    if unknown_ids:
        raise UsageError(f"config {cfg_path}: unknown env id(s) {unknown_ids}; allowed: {list(ENV_IDS)} or 'default'")
    out: dict[str, Any] = {}
    for key in ("default", env_id):
        entry = data.get(key)
        if entry is None:
            continue
        if not isinstance(entry, dict):
            raise UsageError(f"config {cfg_path}: the entry for {key} must be a dict of hyperparameters, got {entry!r}")
        out.update(entry)
    return out


_SPECIAL_TO_FIELD = {
    "n_timesteps": "timesteps", "n_envs": "n_envs", "policy": "policy", "normalize": "normalize",
    "env_kwargs": "env_kwargs", "eval_env_kwargs": "eval_env_kwargs", "checkpoint_freq": "checkpoint_freq",
    "eval_episodes": "eval_episodes", "action_noise_std": "action_noise_std", "eval_sets": "eval_sets",
    "eval_missions": "eval_missions", "val_freq": "val_freq", "es_finetune": "es_finetune",
}


def apply_overrides(cfg: RunConfig, flat: Mapping[str, Any]) -> RunConfig:
    """``cfg`` with a flat zoo-style dict applied: harness keys to their fields, the rest to ``hyperparams``.

    This is what ``--hyperparams k=v ...`` does. ``n_timesteps`` etc. replace the field, SB3 keys
    replace single hyperparameters, action-map keys replace single action-map settings.
    """
    changes: dict[str, Any] = {}
    am = dataclasses.asdict(cfg.action_map)
    hp = dict(cfg.hyperparams)
    for k, v in flat.items():
        if k in _SPECIAL_TO_FIELD:
            if k in ("n_timesteps", "checkpoint_freq", "val_freq") and isinstance(v, str):
                v = _num(k, v)
            changes[_SPECIAL_TO_FIELD[k]] = v
        elif k in am:
            am[k] = v
        else:
            hp[k] = v
    return cfg.replace(**changes, hyperparams=hp, action_map=ActionMapConfig(**am))


def from_zoo(algo: str, env_id: str, flat: Mapping[str, Any], **fields: Any) -> RunConfig:
    """A :class:`RunConfig` from a flat zoo dict (the shipped files' defaults for missing keys)."""
    base = RunConfig(algo=algo, env_id=env_id, **fields)
    return apply_overrides(base, flat)


def resume_changes(saved: RunConfig, new: RunConfig) -> dict[str, Any]:
    """The algorithm kwargs a resumed model must take on; UsageError for any change it cannot honour."""
    if new.algo != saved.algo:
        raise UsageError(f"--resume: the run was trained with {saved.algo}; it cannot continue as {new.algo}")
    if new.env_id != saved.env_id:
        raise UsageError(f"--resume: the run was trained on {saved.env_id}; it cannot continue on {new.env_id}")
    refused = []
    if new.action_map != saved.action_map:
        refused.append("the action map (residual_scale/residual_base/residual_units/residual_finish/equilibrium_scale/obs_features)")
    if bool(new.normalize) != bool(saved.normalize):
        refused.append("normalize on/off")
    if new.policy != saved.policy:
        refused.append("policy")
    if new.off_policy and new.n_envs != saved.n_envs:
        refused.append(f"n_envs ({saved.n_envs} -> {new.n_envs}; the replay buffer holds {saved.n_envs} envs)")
    ok = RESUMABLE["off" if new.off_policy else "on"]
    changed = {}
    for k in sorted(set(saved.hyperparams) | set(new.hyperparams)):
        a, b = saved.hyperparams.get(k), new.hyperparams.get(k)
        if a != b:
            if k in ok and b is not None:
                changed[k] = b
            else:
                refused.append(f"{k} ({a!r} -> {b!r})")
    if refused:
        raise UsageError(
            "--resume cannot change: " + "; ".join(refused)
            + f". A resumed {new.algo} model can take new values of {', '.join(ok)}; start a new run for the rest."
        )
    return changed


def check_device(name: str) -> str:
    """A torch device for ``--device``: ``auto``, ``cpu``, ``cuda[:N]`` or ``mps``, present on this
    machine (SB3 would fall back to the CPU silently); UsageError naming it otherwise."""
    import torch

    if name == "auto":
        return name
    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        raise UsageError(f"--device {name!r} is not a torch device; use cpu, cuda, cuda:N, mps or auto") from None
    if dev.type == "cpu":
        return name
    if dev.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0 or (dev.index is not None and dev.index >= n):
            raise UsageError(f"--device {name}: this machine has {n} CUDA device(s); use cpu" + (f" or cuda:0..{n - 1}" if n else ""))
        return name
    if dev.type == "mps" and torch.backends.mps.is_available():
        return name
    raise UsageError(f"--device {name!r} is not available here; use cpu, cuda, cuda:N, mps or auto")


def int_ge(lo: int):
    def conv(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {v}")
        return v

    conv.__name__ = f"integer >= {lo}"
    return conv
