"""Loading saved policies: the algorithm registry, a run dir's files, any run dir
(:func:`load_policy`) and the recommended policy of each env (:func:`load_pretrained`).

The recommended policies ship inside the package (``agents/pretrained/``), so they load the same
from a wheel as from a checkout. A learned policy loads from its pickle-free ``policy.npz``
(:mod:`agents.safe_model`); SB3's ``model.zip`` holds pickled objects (cloudpickle), which can run
code when loaded, so a run with only a zip loads only with ``trust=True`` (``--trust``). A gain
selector's run is plain JSON.
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.action_map import ResidualMixer
from agents.gain_selector import GainSelector, GainSelectorPolicy
from agents.learned import LearnedPolicy
from agents.obs_stats import LEGACY_NORMALIZER_FILE, NORMALIZER_FILE, ObsNormalizer
from agents.safe_io import (
    MAX_MODEL_BYTES,
    MAX_SELECTOR_BYTES,
    _one_line,
    check_zip_size,
    parse_json_limited,
    read_json_limited,
    read_yaml,
)
from agents.safe_model import SAFE_MODEL_FILE, load_policy_npz
from tether_env import env_scenario
from tether_env.envs.core import make_params

#: The env ids a saved run's ``config.yaml`` may name.
TETHER_ENV_IDS = ("TetherDeploy-v0", "TetherRetrieve-v0")

#: Algorithms the harness knows, by name, as ``(module, class)``.
ALGOS = {
    "ppo": ("stable_baselines3", "PPO"),
    "sac": ("stable_baselines3", "SAC"),
    "td3": ("stable_baselines3", "TD3"),
    "a2c": ("stable_baselines3", "A2C"),
    "ddpg": ("stable_baselines3", "DDPG"),
}


def algo_class(name: str):
    """The SB3 class of an algorithm name in :data:`ALGOS`."""
    import importlib

    if name not in ALGOS:
        raise ValueError(f"unknown algorithm {name!r}; choose from {sorted(ALGOS)}")
    mod, cls = ALGOS[name]
    return getattr(importlib.import_module(mod), cls)


def _model_data(model_zip: str | os.PathLike) -> dict:
    """The JSON ``data`` entry of an SB3 zip; ValueError naming the file for anything else."""
    if not Path(model_zip).is_file():
        raise ValueError(f"{model_zip} is not a regular file")
    check_zip_size(model_zip, MAX_MODEL_BYTES, "a Stable-Baselines3 model zip")
    try:
        with zipfile.ZipFile(model_zip) as zf:
            raw = zf.read("data")
        data = parse_json_limited(raw.decode(), f"the 'data' entry of {model_zip}")
    except (zipfile.BadZipFile, KeyError, UnicodeDecodeError, OSError, EOFError) as e:
        raise ValueError(f"{model_zip} is not a Stable-Baselines3 model zip: {type(e).__name__}: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{model_zip} is not a Stable-Baselines3 model zip: its 'data' entry is not a JSON object")
    return data


def detect_algo(model_zip: str | os.PathLike) -> str:
    """The algorithm of a saved SB3 ``.zip`` (from its stored policy class module); ``"selector"``
    for a gain selector's ``selector.json``."""
    if Path(model_zip).name == SELECTOR_MODEL_FILE:
        return SELECTOR_ALGO
    if Path(model_zip).name == NMPC_MODEL_FILE:
        return NMPC_ALGO
    if Path(model_zip).suffix == ".npz":
        return load_policy_npz(model_zip).algo
    data = _model_data(model_zip)
    pc = data.get("policy_class")
    module = str(pc.get("__module__", "")) if isinstance(pc, dict) else ""
    for name in ("sac", "td3", "ddpg"):
        if f".{name}." in module:
            return "ddpg" if name == "td3" and data.get("policy_delay") == 1 and data.get("target_policy_noise") == 0.0 else name
    if "clip_range" in data or "n_epochs" in data:
        return "ppo"
    if "normalize_advantage" in data or "rms_prop_eps" in str(data.get("policy_kwargs", "")):
        return "a2c"
    raise ValueError(f"cannot tell the algorithm of {model_zip} (policy module {module!r}); pass --algo")


def load_model(model_zip: str | os.PathLike, algo: str, **kwargs: Any):
    """``algo_class(algo).load(model_zip, **kwargs)``; a corrupt file raises ValueError naming it."""
    cls = algo_class(algo)
    _model_data(model_zip)  # a clear error for a zip that is not a model at all
    try:
        return cls.load(str(model_zip), **kwargs)
    except Exception as e:  # noqa: BLE001 - SB3/torch raise many types for a damaged zip
        raise ValueError(f"cannot load {algo} model {model_zip}: {type(e).__name__}: {_one_line(e)}") from None


@dataclass
class RunFiles:
    """Where a saved run's pieces are; any but ``model`` may be None."""

    model: Path
    vecnormalize: Path | None = None
    replay_buffer: Path | None = None
    config: Path | None = None
    #: A ``vecnormalize.pkl`` found where no ``.npz`` is (refused on load; convert it).
    legacy_vecnormalize: Path | None = None


def _visible(p: Path) -> bool:
    # Atomic-write temp files and temp checkpoint dirs start with "." and are never a run's pieces.
    return not p.name.startswith(".")


def _regular(p: Path) -> bool:
    """True for a regular file (or a link to one); False if nothing is there; ValueError naming
    anything else (a link to /dev/zero, a FIFO, a directory), which a run's piece must never be."""
    if p.is_file():
        return True
    if p.is_symlink() and not p.exists():
        raise ValueError(f"{p} is a broken symbolic link")
    if p.exists():
        raise ValueError(f"{p} is not a regular file")
    return False


def find_run_files(path: str | os.PathLike, resume: bool = False) -> RunFiles:
    """Locate a model zip and its companions from a run directory, a checkpoint directory or a ``.zip``.

    In a directory: ``policy.npz``, else ``model.zip``, else ``checkpoint/``'s (or
    ``.checkpoint.old/model.zip``), else a learned
    gain selector's ``selector.json``, else an NMPC run's ``nmpc.json``, else the single visible ``*.zip`` (hidden files, such as
    atomic-write temp files, are ignored). Companions are looked
    for next to the zip as ``vecnormalize.npz`` / ``replay_buffer.pkl`` / ``config.yaml`` or as
    ``<stem>_vecnormalize.npz`` etc.; a checkpoint directory's ``../config.yaml`` is used too.
    ``resume``: the SB3 zip that ``--resume`` continues (its optimizer state), never ``policy.npz``.
    """
    p = Path(path)
    try:
        p.exists()
    except OSError as e:  # e.g. a name component over NAME_MAX bytes
        raise FileNotFoundError(f"model not found: {path} ({e.strerror or e})") from None
    if p.is_dir():
        # ".checkpoint.old" is complete when a kill hit the checkpoint swap (agents.harness.rundir).
        for cand in (p / SAFE_MODEL_FILE, p / "model.zip", p / "checkpoint" / SAFE_MODEL_FILE,
                     p / "checkpoint" / "model.zip", p / ".checkpoint.old" / "model.zip", p / SELECTOR_MODEL_FILE,
                     p / NMPC_MODEL_FILE):
            if resume and cand.name == SAFE_MODEL_FILE:
                continue
            if _regular(cand):
                p = cand
                break
        else:
            zips = sorted(z for z in p.glob("*.zip") if _visible(z) and z.is_file())
            if len(zips) != 1:
                found = ", ".join(z.name for z in zips) or "none"
                raise FileNotFoundError(f"no model.zip (or single .zip) in {path}; .zip files found: {found}")
            p = zips[0]
    elif not _regular(p):
        if _regular(p.with_suffix(".zip")):
            p = p.with_suffix(".zip")
        else:
            raise FileNotFoundError(f"model not found: {path}")
    d, stem = p.parent, p.stem

    def first(*names):
        for n in names:
            c = d / n
            if _regular(c):
                return c
        return None

    npz = first(f"{stem}_{NORMALIZER_FILE}", NORMALIZER_FILE)
    return RunFiles(
        model=p,
        vecnormalize=npz,
        replay_buffer=first(f"{stem}_replay_buffer.pkl", "replay_buffer.pkl"),
        config=first(f"{stem}_config.yaml", "config.yaml", "../config.yaml"),
        legacy_vecnormalize=None if npz else first(f"{stem}_{LEGACY_NORMALIZER_FILE}", LEGACY_NORMALIZER_FILE),
    )


def untrusted_zip_message(model_zip: Path) -> str:
    """Why a run with only an SB3 zip is not loaded, and the two ways on."""
    return (f"{model_zip} is a Stable-Baselines3 zip with no {SAFE_MODEL_FILE} beside it; loading it unpickles "
            f"objects, which can run code. If you trust its source, convert it once: python -m agents.harness.rundir "
            f"--convert-model {model_zip.parent} --trust (or load it as it is: --trust on train.py --evaluate and "
            f"the render command, trust=True in agents.load_policy)")


def refuse_legacy_pickle(files: RunFiles) -> None:
    """ValueError with the conversion command when a run has only the old pickled statistics."""
    if files.vecnormalize is None and files.legacy_vecnormalize is not None:
        raise ValueError(
            f"{files.legacy_vecnormalize} is a pickle, which is not loaded (unpickling can run code). If you "
            f"made it yourself, convert it once with: python -m agents.harness.rundir --convert-pickle "
            f"{files.legacy_vecnormalize}"
        )


def read_config(path: Path | None) -> dict[str, Any]:
    """A saved ``config.yaml`` as a dict ({} for None); ValueError naming the file if it is not a mapping."""
    if path is None:
        return {}
    data = read_yaml(path)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{path} must be a mapping of config keys, got {type(data).__name__}")
    return data


def model_obs_dim(model: Any, residual: "ResidualMixer | None") -> int | None:
    """The env observation entries a model was trained on (its input less the mixer's features)."""
    shape = getattr(getattr(model, "observation_space", None), "shape", None)
    if not shape:
        return None
    return int(shape[0]) - (ResidualMixer.N_FEATURES if residual is not None and residual.features else 0)


def _check_obs_dim(files: RunFiles, cfg: dict[str, Any], model: Any, residual: "ResidualMixer | None") -> int | None:
    """The env observation entries of a loaded model: its config's ``obs_dim``, which must be a
    positive integer that fits the model's input (less the action map's features); ValueError naming
    the file otherwise, and for a model without its config.yaml whose input is not the env's observation."""
    from tether_env.envs.core import OBS_DIM

    fits = model_obs_dim(model, residual)
    if files.config is None:
        if fits is not None and fits != OBS_DIM:
            raise ValueError(
                f"{files.model.parent} has no config.yaml: the model takes {fits} observation entries and the env "
                f"gives {OBS_DIM}; the run's config.yaml would say how it reads them (its action map: obs_features "
                f"adds {ResidualMixer.N_FEATURES} entries, residual_scale/equilibrium_scale; and obs_dim): copy it beside the model")
        return fits
    obs_dim = cfg.get("obs_dim")
    if obs_dim is None:
        return fits
    if isinstance(obs_dim, bool) or not isinstance(obs_dim, int) or obs_dim < 1:
        raise ValueError(f"{files.config}: obs_dim must be a positive integer (the env observation entries), got {obs_dim!r}")
    if fits is not None and obs_dim != fits:
        n_in = fits + (ResidualMixer.N_FEATURES if residual is not None and residual.features else 0)
        raise ValueError(f"{files.config}: obs_dim {obs_dim} does not fit the model {files.model}, which takes {n_in} "
                         f"entries" + (f" ({fits} of the env and {n_in - fits} features)" if n_in != fits else ""))
    return obs_dim


def load_policy(
    path: str | os.PathLike,
    algo: str | None = None,
    name: str | None = None,
    env_id: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    device: str = "cpu",
    trust: bool = False,
) -> "LearnedPolicy | GainSelectorPolicy":
    """Load a saved model (+ observation statistics and config found beside it) as a :class:`LearnedPolicy`.

    A model with an action map (``residual_scale``, ``equilibrium_scale`` or ``obs_features`` in
    its ``config.yaml``) needs the env it will run in (``env_id``, ``env_kwargs``; default: the
    saved config's ``env_id`` and ``eval_env_kwargs``) for the law's gains and tension range.
    A gain selector's run (``selector.json``) loads as an
    :class:`agents.gain_selector.GainSelectorPolicy` (the same ``predict``).
    The network loads from ``policy.npz`` (no pickle); a run with only an SB3 ``model.zip`` loads
    only with ``trust=True`` (unpickling can run code), else a ValueError says how to convert it.
    Bad or corrupt files raise ValueError naming the file.
    """
    files = find_run_files(path)
    refuse_legacy_pickle(files)
    cfg = read_config(files.config)
    saved_id = cfg.get("env_id")
    if saved_id is not None and saved_id not in TETHER_ENV_IDS:  # a list or a foreign id would reach gymnasium's registry
        raise ValueError(f"{files.config}: env_id must be one of {TETHER_ENV_IDS}, got {saved_id!r}")
    if env_id is not None and isinstance(cfg.get("env_id"), str) and cfg["env_id"] != env_id:
        raise ValueError(f"{files.model} was trained on {cfg['env_id']}, not on {env_id}")
    algo = algo or cfg.get("algo") or detect_algo(files.model)
    if algo == NMPC_ALGO or files.model.name == NMPC_MODEL_FILE:
        # the NMPC plans from the env's exact state (an evaluation-layer tool), not from observations
        raise ValueError(f"{files.model.parent} is an NMPC run dir: load it with agents.nmpc.NMPCPolicy.load, or "
                         f"compare it with train.py --evaluate")
    if algo == SELECTOR_ALGO or files.model.name == SELECTOR_MODEL_FILE:
        if not isinstance(read_json_limited(files.model, MAX_SELECTOR_BYTES), dict):  # size and depth first
            raise ValueError(f"{files.model}: not a gain selector (a JSON object)")
        sel = GainSelector.load(files.model)
        kw = env_kwargs if env_kwargs is not None else (cfg.get("eval_env_kwargs") or {})
        params = make_params(sel.scenario, **{k: v for k, v in kw.items() if k != "render_mode"})
        if env_id is not None and env_scenario(env_id) != sel.scenario:
            raise ValueError(f"{files.model} is a gain selector for {sel.scenario!r} missions, not for {env_id}")
        return GainSelectorPolicy(params, sel, name=name or SELECTOR_ALGO)
    if cfg.get("normalize") and files.vecnormalize is None:
        raise ValueError(f"{files.model.parent}: its config says normalize: {cfg['normalize']!r}, but there is no "
                         f"{NORMALIZER_FILE} (the observation statistics the model was trained with) beside the model")
    if files.model.suffix == ".npz":
        model = load_policy_npz(files.model, device=device)
        if cfg.get("algo") is not None and model.algo != algo:
            raise ValueError(f"{files.model} holds a {model.algo} policy, but its config says algo: {algo!r}")
    elif not trust:
        raise ValueError(untrusted_zip_message(files.model))
    else:
        model = load_model(files.model, algo, device=device)
    norm = ObsNormalizer.load(files.vecnormalize) if files.vecnormalize else None
    n_in = getattr(getattr(model, "observation_space", None), "shape", None)
    if norm is not None and n_in and norm.obs_mean.shape[0] != int(n_in[0]):
        raise ValueError(f"{files.vecnormalize} holds statistics of {norm.obs_mean.shape[0]} observation entries; "
                         f"the model {files.model} takes {int(n_in[0])}")
    residual = None
    if cfg.get("residual_scale") or cfg.get("equilibrium_scale") or cfg.get("obs_features"):
        eid = env_id or cfg.get("env_id")
        if eid is None:
            raise ValueError(f"{files.config} has an action map but no env_id; pass env_id")
        kw = env_kwargs if env_kwargs is not None else (cfg.get("eval_env_kwargs") or {})
        params = make_params(env_scenario(eid), **{k: v for k, v in kw.items() if k != "render_mode"})
        residual = ResidualMixer.from_config(params, cfg)
    obs_dim = _check_obs_dim(files, cfg, model, residual)
    return LearnedPolicy(model, norm, name=name or policy_label(cfg, algo), residual=residual, obs_dim=obs_dim)


def training_missions(cfg: dict[str, Any], scenario: str) -> dict[str, tuple[float, float]]:
    """The missions a saved policy was trained on, ``{"l0_km": (lo, hi), "lm_km": (lo, hi)}`` [km]:
    its config's training ``env_kwargs`` ``l0_range_km`` / ``lm_range_km``, else the fixed ``l0_km`` /
    ``lm_km`` it trained on (the scenario's by default); a gain selector is fitted on the supported
    ranges (:data:`tether_env.envs.core.MISSION_RANGES_KM`). ValueError for a malformed entry."""
    from tether_env.envs.core import MISSION_RANGES_KM

    if cfg.get("algo") == SELECTOR_ALGO:
        return dict(MISSION_RANGES_KM[scenario])
    kw = cfg.get("env_kwargs") or {}
    nominal = make_params(scenario)
    out = {}
    for key in ("l0_km", "lm_km"):
        rng = kw.get(f"{key[:2]}_range_km")
        try:
            out[key] = (float(rng[0]), float(rng[1])) if rng is not None else (float(kw.get(key, getattr(nominal, key))),) * 2
        except (TypeError, ValueError, IndexError, KeyError):
            raise ValueError(f"the config's env_kwargs {key[:2]}_range_km / {key} must be lengths in km, got {rng!r}") from None
    return out


def warn_untrained_missions(cfg: dict[str, Any], scenario: str, env_kwargs: dict[str, Any] | None,
                            mission_set: bool = False, name: str = "the policy") -> str | None:
    """Warn once (:func:`warnings.warn`) if the evaluation with ``env_kwargs`` flies a mission outside
    :func:`training_missions` of the policy's config ``cfg``; returns the message (None: all covered,
    or no config to tell). The evaluation flies ``env_kwargs``' nominal mission (``l0_km``, ``lm_km``;
    the scenario's by default) and its ``l0_range_km`` / ``lm_range_km``, which the mission set
    (``mission_set``) replaces by the supported ranges where they are not given."""
    import warnings

    from tether_env.envs.core import MISSION_RANGES_KM

    if not cfg or cfg.get("algo") == NMPC_ALGO:  # an NMPC is not trained: it plans each start
        return None
    trained = training_missions(cfg, scenario)
    kw = {k: v for k, v in (env_kwargs or {}).items() if v is not None}
    nominal = make_params(scenario)
    flown, outside = {}, []
    for key in ("l0_km", "lm_km"):
        v = float(kw.get(key, getattr(nominal, key)))
        lo, hi = v, v
        rng = kw.get(f"{key[:2]}_range_km") or (MISSION_RANGES_KM[scenario][key] if mission_set else None)
        if rng is not None:
            lo, hi = min(lo, float(rng[0])), max(hi, float(rng[1]))
        flown[key] = (lo, hi)
        t = trained[key]
        if lo < t[0] or hi > t[1]:
            outside.append(f"{key[:2]} {lo:g} km" if lo == hi else f"{key[:2]} {lo:g}-{hi:g} km")
    if not outside:
        return None
    span = lambda r: f"{r[0]:g} km" if r[0] == r[1] else f"{r[0]:g}-{r[1]:g} km"  # noqa: E731
    n0, nm = (float(kw.get(k, getattr(nominal, k))) for k in ("l0_km", "lm_km"))
    wrong = " (a retrieval: l0 > lm)" if scenario == "deploy" and n0 > nm else \
        " (a deployment: l0 < lm)" if scenario == "retrieve" and n0 < nm else ""
    msg = (f"{name} was trained on {scenario} missions with l0 {span(trained['l0_km'])} and lm {span(trained['lm_km'])}, "
           f"but this evaluation flies {' and '.join(outside)}{wrong}: its results there are outside what it was trained for")
    warnings.warn(msg, UserWarning, stacklevel=2)
    return msg


#: The config record of a run whose output layer was fine-tuned by :mod:`agents.harness.es`.
ES_RECORD_KEY = "es_finetuned"


#: The config record of a learned gain selector (:mod:`agents.harness.selector`).
SELECTOR_RECORD_KEY = "selector_fit"


#: The algorithm name of a learned gain selector (not an SB3 algorithm; :mod:`agents.gain_selector`).
SELECTOR_ALGO = "selector"


#: Its model file in a run dir (what :meth:`agents.gain_selector.GainSelector.save` writes there).
SELECTOR_MODEL_FILE = "selector.json"


#: The algorithm name of an NMPC run dir (:class:`agents.nmpc.NMPCPolicy`: flights planned per start).
NMPC_ALGO = "nmpc"


#: Its model file: the controller's settings and every flight it made, keyed by start.
NMPC_MODEL_FILE = "nmpc.json"


def policy_label(cfg: dict[str, Any], algo: str) -> str:
    """A saved policy's name in tables: its algorithm, ``<algo>_es`` after ES fine-tuning."""
    return f"{algo}_es" if isinstance(cfg.get(ES_RECORD_KEY), dict) else algo


#: The shipped policies' directory (package data).
PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained"
#: The recommended policy of each env: a directory of :data:`PRETRAINED_DIR`.
RECOMMENDED = {
    "TetherDeploy-v0": "selector_TetherDeploy-v0",
    "TetherRetrieve-v0": "ppo_es_TetherRetrieve-v0",
}


def shipped_policy_names() -> list[str]:
    """The directories of :data:`PRETRAINED_DIR` that are shipped policies (a run dir with its
    ``config.yaml``; ``bounds/`` holds the time-optimal tables and ``nmpc_*`` the NMPC reference's
    flights, not policies of the observation)."""
    if not PRETRAINED_DIR.is_dir():
        return []
    return sorted(p.name for p in PRETRAINED_DIR.iterdir()
                  if (p / "config.yaml").is_file() and not (p / NMPC_MODEL_FILE).exists())


def pretrained_dir(name: str) -> Path:
    """The directory of a shipped policy: an env id (its recommended policy, :data:`RECOMMENDED`)
    or the name of a directory of :data:`PRETRAINED_DIR`; ValueError naming what is allowed."""
    shipped = shipped_policy_names()
    d = RECOMMENDED.get(name, name)
    if d not in shipped:
        raise ValueError(f"no shipped policy {name!r}; give an env id {sorted(RECOMMENDED)} or one of {shipped}")
    return PRETRAINED_DIR / d


def load_pretrained(env_id: str, env_kwargs: dict[str, Any] | None = None, device: str = "cpu"
                    ) -> "LearnedPolicy | GainSelectorPolicy":
    """The recommended policy of ``env_id`` (``"TetherDeploy-v0"`` or ``"TetherRetrieve-v0"``), or a
    shipped policy by its directory name (see :func:`pretrained_dir`), loaded by :func:`load_policy`
    for the eval env ``env_kwargs`` (default: the one it was evaluated on, the paper's mission).

    Example::

        import gymnasium, tether_env, agents
        env = gymnasium.make("TetherRetrieve-v0")
        policy = agents.load_pretrained("TetherRetrieve-v0")
        action, _ = policy.predict(env.reset(seed=0)[0])
    """
    d = pretrained_dir(env_id)
    eid = env_id if env_id in RECOMMENDED else None
    policy = load_policy(d, env_id=eid, env_kwargs=env_kwargs, device=device)  # shipped as policy.npz: no trust
    if env_kwargs is not None:
        cfg = read_config(find_run_files(d).config)
        warn_untrained_missions(cfg, env_scenario(cfg.get("env_id", eid)), env_kwargs, name=f"the shipped policy {d.name}")
    return policy
