"""Learned policies saved without pickle: ``policy.npz``, the network's weights and its architecture.

An SB3 ``model.zip`` holds cloudpickled objects, and loading one can run code. ``policy.npz`` holds
only arrays: every entry of the policy's ``state_dict`` (``w:<name>``) and one JSON string
(``meta``) with the algorithm, the policy class, the observation and action spaces (Box bounds)
and the constructor arguments (the layer sizes, the activation by name, ...). It is read with
``numpy.load(allow_pickle=False)``; the JSON with a depth limit; every name is checked against
an allowlist before a class is built from it, and every weight against the built network's shape
and dtype. The network is rebuilt from those arguments and gets the saved weights, so its actions
are the SB3 policy's own, bit for bit.

:class:`SafeModel` is what :func:`load_policy_npz` returns: the policy module plus the ``predict``,
spaces and ``save`` that the evaluation and the ES use from an SB3 algorithm.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from agents.safe_io import MAX_MODEL_BYTES, check_zip_size, parse_json_limited

__all__ = ["FORMAT", "SAFE_MODEL_FILE", "SafeModel", "load_policy_npz", "save_policy_npz"]

#: The file name of a pickle-free policy in a run dir.
SAFE_MODEL_FILE = "policy.npz"
#: The format tag in the file's ``meta``.
FORMAT = "tether-env-policy/1"

#: algo -> (module, class) of the SB3 policy it saves.
_POLICY_CLASSES = {
    "ppo": ("stable_baselines3.common.policies", "ActorCriticPolicy"),
    "a2c": ("stable_baselines3.common.policies", "ActorCriticPolicy"),
    "sac": ("stable_baselines3.sac.policies", "SACPolicy"),
    "td3": ("stable_baselines3.td3.policies", "TD3Policy"),
    "ddpg": ("stable_baselines3.td3.policies", "TD3Policy"),
}
#: Activation modules by name (``torch.nn``).
_ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "SiLU", "GELU", "Sigmoid")
#: Features extractors by name (``stable_baselines3.common.torch_layers``).
_EXTRACTORS = ("FlattenExtractor",)
#: Constructor arguments kept as plain data (anything else a policy takes is refused on save).
_PLAIN_ARGS = ("net_arch", "use_sde", "log_std_init", "squash_output", "full_std", "use_expln", "ortho_init",
               "normalize_images", "n_critics", "share_features_extractor", "clip_mean")
#: Constructor arguments rebuilt from names or dropped (the optimizer is not part of a policy's actions).
_NAMED_ARGS = ("activation_fn", "features_extractor_class", "features_extractor_kwargs", "observation_space",
               "action_space", "lr_schedule", "optimizer_class", "optimizer_kwargs")
_MAX_DIM = 1 << 16  # the largest space or layer size accepted


def _box_json(space: Any) -> dict:
    from gymnasium import spaces

    if not isinstance(space, spaces.Box):
        raise ValueError(f"only Box spaces can be saved without pickle, got {type(space).__name__}")
    return {"shape": [int(v) for v in space.shape], "dtype": str(space.dtype),
            "low": [float(v) for v in space.low.reshape(-1)], "high": [float(v) for v in space.high.reshape(-1)]}


def _box(d: Any, where: str):
    from gymnasium import spaces

    if not isinstance(d, dict) or set(d) != {"shape", "dtype", "low", "high"}:
        raise ValueError(f"{where}: a space must be {{shape, dtype, low, high}}, got {d!r:.200}")
    shape = d["shape"]
    if (not isinstance(shape, list) or len(shape) != 1 or not all(isinstance(v, int) and 0 < v <= _MAX_DIM for v in shape)
            or d["dtype"] != "float32"):
        raise ValueError(f"{where}: a space must be a 1-D float32 Box of 1..{_MAX_DIM} entries, got shape {shape!r:.100} "
                         f"dtype {d['dtype']!r:.50}")
    n = shape[0]
    lo, hi = d["low"], d["high"]
    if not (isinstance(lo, list) and isinstance(hi, list) and len(lo) == len(hi) == n
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in lo + hi)):
        raise ValueError(f"{where}: a space's low and high must be {n} numbers each")
    low, high = np.array(lo, dtype=np.float32), np.array(hi, dtype=np.float32)
    if np.isnan(low).any() or np.isnan(high).any() or (low > high).any():
        raise ValueError(f"{where}: a space's bounds must be numbers with low <= high")
    return spaces.Box(low, high, dtype=np.float32)


def _plain(v: Any, depth: int = 0) -> bool:
    if depth > 4:
        return False
    if v is None or isinstance(v, (bool, int, float, str)):
        return True
    if isinstance(v, list):
        return len(v) <= 64 and all(_plain(x, depth + 1) for x in v)
    if isinstance(v, dict):
        return len(v) <= 16 and all(isinstance(k, str) and _plain(x, depth + 1) for k, x in v.items())
    return False


def _meta(policy: Any, algo: str) -> dict:
    if algo not in _POLICY_CLASSES:
        raise ValueError(f"cannot save a {algo!r} policy without pickle; algorithms: {sorted(_POLICY_CLASSES)}")
    mod, cls = _POLICY_CLASSES[algo]
    if type(policy).__name__ != cls or type(policy).__module__ != mod:
        raise ValueError(f"a {algo} policy must be {mod}.{cls} to be saved without pickle, got "
                         f"{type(policy).__module__}.{type(policy).__name__}")
    cp = policy._get_constructor_parameters()
    unknown = sorted(set(cp) - set(_PLAIN_ARGS) - set(_NAMED_ARGS))
    if unknown:
        raise ValueError(f"the {cls} takes arguments that a policy.npz cannot hold: {unknown}")
    kwargs = {k: (list(v) if isinstance(v, tuple) else v) for k, v in cp.items() if k in _PLAIN_ARGS}
    if not all(_plain(v) for v in kwargs.values()):
        raise ValueError(f"the {cls}'s arguments are not plain data: {kwargs!r:.300}")
    act, ext = cp.get("activation_fn"), cp.get("features_extractor_class")
    if act is not None and act.__name__ not in _ACTIVATIONS:
        raise ValueError(f"activation {act.__name__!r} cannot be saved without pickle; allowed: {_ACTIVATIONS}")
    if ext is not None and ext.__name__ not in _EXTRACTORS:
        raise ValueError(f"features extractor {ext.__name__!r} cannot be saved without pickle; allowed: {_EXTRACTORS}")
    if cp.get("features_extractor_kwargs"):
        raise ValueError(f"features_extractor_kwargs {cp['features_extractor_kwargs']!r} cannot be saved without pickle")
    return {"format": FORMAT, "algo": algo, "policy_class": cls, "observation_space": _box_json(cp["observation_space"]),
            "action_space": _box_json(cp["action_space"]), "kwargs": kwargs,
            "activation_fn": None if act is None else act.__name__,
            "features_extractor_class": None if ext is None else ext.__name__}


def save_policy_npz(model: Any, path: str | os.PathLike, algo: str | None = None) -> None:
    """Write ``model``'s policy (an SB3 algorithm's or a :class:`SafeModel`'s) to ``path`` as a
    pickle-free ``policy.npz`` (the module docstring). ``algo``: the algorithm name (default: the
    SafeModel's, else from the class name of an SB3 algorithm)."""
    policy = model.policy
    algo = algo or getattr(model, "algo", None) or type(model).__name__.lower()
    meta = model.meta if isinstance(model, SafeModel) else _meta(policy, algo)
    arrays = {f"w:{k}": v.detach().cpu().numpy() for k, v in policy.state_dict().items()}
    buf = io.BytesIO()
    np.savez(buf, meta=np.array(json.dumps(meta, sort_keys=True)), **arrays)
    Path(path).write_bytes(buf.getvalue())


class SafeModel:
    """A policy loaded from ``policy.npz``: what the evaluation uses of an SB3 algorithm.

    ``policy`` is the SB3 policy module (in eval mode), ``algo`` the algorithm name, ``meta`` the
    file's architecture record; ``predict`` is ``policy.predict``; ``save(path)`` writes a
    ``policy.npz`` again.
    """

    def __init__(self, policy: Any, algo: str, meta: dict):
        self.policy = policy
        self.algo = algo
        self.meta = meta
        self.observation_space = policy.observation_space
        self.action_space = policy.action_space

    @property
    def device(self):
        return self.policy.device

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]:
        """SB3's ``BaseAlgorithm.predict``: the policy's actions (and no recurrent state)."""
        return self.policy.predict(observation, state, episode_start, deterministic)

    def save(self, path: str | os.PathLike) -> None:
        save_policy_npz(self, path)


def load_policy_npz(path: str | os.PathLike, device: str = "cpu") -> SafeModel:
    """Read a ``policy.npz`` (see the module docstring) without unpickling anything; ValueError
    naming the file for anything that is not such a file."""
    import importlib

    import torch as th

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path} is not a regular file")
    check_zip_size(path, MAX_MODEL_BYTES, "a policy.npz")
    try:
        with np.load(path, allow_pickle=False) as z:
            names = list(z.files)
            if "meta" not in names:
                raise ValueError("it has no meta entry")
            raw = z["meta"]
            if not isinstance(raw, np.ndarray) or raw.dtype.kind != "U" or raw.shape != ():
                raise ValueError("its meta entry is not one string")
            meta = parse_json_limited(str(raw[()]), f"the meta entry of {path}")
            weights = {n[2:]: z[n] for n in names if n.startswith("w:")}
            extra = [n for n in names if n != "meta" and not n.startswith("w:")]
            # numpy hands back the raw bytes of an entry that is no .npy array
            not_arrays = [k for k, w in weights.items() if not isinstance(w, np.ndarray)]
            if not_arrays:
                raise ValueError(f"its weight entries {not_arrays[:5]} are not arrays")
    except ValueError as e:
        raise ValueError(f"{path} is not a policy.npz: {e}") from None
    except Exception as e:  # noqa: BLE001 - numpy raises many types for a damaged file
        raise ValueError(f"{path} is not a policy.npz: {type(e).__name__}: {e}") from None
    if extra:
        raise ValueError(f"{path}: unknown entries {extra[:5]}")
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"{path}: meta format must be {FORMAT!r}, got {meta.get('format') if isinstance(meta, dict) else meta!r:.80}")
    algo = meta.get("algo")
    if algo not in _POLICY_CLASSES or meta.get("policy_class") != _POLICY_CLASSES[algo][1]:
        raise ValueError(f"{path}: algo {algo!r:.40} / policy class {meta.get('policy_class')!r:.60} is not one of "
                         f"{ {a: c for a, (_, c) in _POLICY_CLASSES.items()} }")
    kwargs = meta.get("kwargs")
    if not isinstance(kwargs, dict) or not set(kwargs) <= set(_PLAIN_ARGS) or not all(_plain(v) for v in kwargs.values()):
        raise ValueError(f"{path}: kwargs must be plain data with keys from {_PLAIN_ARGS}, got {kwargs!r:.200}")
    arch = kwargs.get("net_arch")
    sizes = arch if isinstance(arch, list) else sum((v for v in (arch or {}).values() if isinstance(v, list)), [])
    if not all(isinstance(v, int) and not isinstance(v, bool) and 0 < v <= _MAX_DIM for v in sizes) or len(sizes) > 32:
        raise ValueError(f"{path}: net_arch must hold layer sizes in 1..{_MAX_DIM}, got {arch!r:.200}")
    act, ext = meta.get("activation_fn"), meta.get("features_extractor_class")
    if act is not None and act not in _ACTIVATIONS or ext is not None and ext not in _EXTRACTORS:
        raise ValueError(f"{path}: activation {act!r:.40} must be one of {_ACTIVATIONS} and features extractor "
                         f"{ext!r:.40} one of {_EXTRACTORS}")
    obs_space = _box(meta.get("observation_space"), f"{path}: observation_space")
    act_space = _box(meta.get("action_space"), f"{path}: action_space")
    mod, cls = _POLICY_CLASSES[algo]
    build = dict(kwargs)
    if act is not None:
        build["activation_fn"] = getattr(th.nn, act)
    if ext is not None:
        from stable_baselines3.common import torch_layers

        build["features_extractor_class"] = getattr(torch_layers, ext)
    if "ortho_init" in build:
        build["ortho_init"] = False  # the saved weights replace any initialisation
    try:
        policy = getattr(importlib.import_module(mod), cls)(obs_space, act_space, lambda _: 0.0, **build)
    except (TypeError, ValueError, RuntimeError) as e:
        raise ValueError(f"{path}: cannot build the {cls}: {type(e).__name__}: {e}") from None
    own = policy.state_dict()
    if set(own) != set(weights):
        raise ValueError(f"{path}: its weights {sorted(set(weights) ^ set(own))[:6]} do not match the {cls}'s")
    for k, v in own.items():
        w = weights[k]
        if tuple(w.shape) != tuple(v.shape) or str(w.dtype) != str(v.dtype).replace("torch.", ""):
            raise ValueError(f"{path}: weight {k} is {w.dtype}{tuple(w.shape)}, the network needs "
                             f"{str(v.dtype).replace('torch.', '')}{tuple(v.shape)}")
        if not np.isfinite(w).all():
            raise ValueError(f"{path}: weight {k} holds a NaN or inf")
    policy.load_state_dict({k: th.as_tensor(np.ascontiguousarray(w)) for k, w in weights.items()})
    policy.set_training_mode(False)
    policy = policy.to(device)
    return SafeModel(policy, algo, meta)
