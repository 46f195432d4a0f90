"""``train.py`` / ``tether-train``: argparse -> :class:`RunConfig` -> :class:`Experiment`.

    python train.py                                   # quick default: PPO on TetherRetrieve-v0
    python train.py --algo sac --env TetherRetrieve-v0 --timesteps 300000 --seed 0 1 2
    python train.py --evaluate agents/pretrained/ppo_TetherRetrieve-v0   # re-make a shipped model's comparison
    python train.py --evaluate agents/pretrained/ppo_TetherDeploy-v0 --eval-env-kwargs l0_km=2 lm_km=15
    python train.py --resume runs/<run> --timesteps 100000

Nothing heavy (PyYAML, torch, Stable-Baselines3) is imported before the flags are parsed, so
``--help`` works without the ``train`` extra.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.harness.config import int_ge

__all__ = ["build_parser", "main", "resolve"]

ROOT = Path(__file__).resolve().parents[2]
ENV_IDS = ("TetherDeploy-v0", "TetherRetrieve-v0")
ALGO_NAMES = ("ppo", "sac", "td3", "a2c", "ddpg")
INSTALL_HINT = 'pip install -e ".[train]"  (from a clone of tether-env)'


def build_parser() -> argparse.ArgumentParser:
    """The flags (no heavy imports)."""
    ap = argparse.ArgumentParser(
        prog="train.py",
        description="Train a Stable-Baselines3 policy on TetherDeploy-v0 / TetherRetrieve-v0 and compare it with "
        "the mission-function baseline on a fixed, seeded scenario set.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=(
            "Other engines, behind the same entry point: train.py es|selector|tune-law|recipe|nmpc|render --help\n"
            "(the output-layer ES, the gain selector, the law's gains, the recipes of the shipped policies,\n"
            "the NMPC reference, a GIF).\n\n"
            "Hyperparameters come from tether_env/hyperparams/<algo>.yml (rl-zoo3 style, keyed by env id);\n"
            "--config replaces that file, --hyperparams overrides single keys. With --resume/--evaluate the run's\n"
            "saved config.yaml is the base instead. The comparison evaluates the trained policy (deterministic),\n"
            "MissionFunctionPolicy, LengthRatePolicy and RateTrackingPolicy (when agents.rate_tracking exists) on\n"
            "three sets (agents/evaluation/sets.py): paper (the exact case), randomized (seeds 12345..,\n"
            "EVAL_RANDOMIZE) and missions (seeds 54321.., MISSION_RANGES); training uses the run's --seed (small\n"
            "ints), classical tuning 1000..\n"
            "Outputs (in --out): model.zip, vecnormalize.npz, replay_buffer.pkl (off-policy), config.yaml,\n"
            "command.txt, episodes.csv, train_summary.json, checkpoint/, comparison.json/.md and figures."
        ),
    )
    ap.add_argument("--algo", choices=ALGO_NAMES, default=None, help="RL algorithm (default ppo; with --evaluate/--resume: the saved run's)")
    ap.add_argument("--env", choices=ENV_IDS, default=None, help="environment id (default TetherRetrieve-v0; with --evaluate/--resume: the saved run's)")
    ap.add_argument(
        "--env-kwargs", nargs="+", metavar="KEY=VALUE", default=None,
        help="env constructor kwargs for training and evaluation, values as Python/YAML literals, "
        "e.g. max_time_min=20 'randomize={l_km: 5}'. Unknown keys and empty values are an error.",
    )
    ap.add_argument(
        "--eval-env-kwargs", nargs="*", metavar="KEY=VALUE", default=None,
        help="env kwargs of the comparison env (all policies), e.g. l0_km=2 lm_km=15 for another mission; default: "
        "the training kwargs without 'randomize', 'l0_range_km', 'lm_range_km' (or the config's eval_env_kwargs "
        "when --env-kwargs is not given). The paper and randomized sets fly its nominal mission (l0_km, lm_km); "
        "the mission set draws from its l0_range_km/lm_range_km if given, else from the standard ranges "
        "(deploy l0 0.5-5 km, lm 20-150 km; retrieve the reverse). Give the flag with no values for the env's defaults.",
    )
    ap.add_argument("--timesteps", type=int_ge(0), default=None, help="training timesteps per seed; with --resume: additional ones (default: config n_timesteps)")
    ap.add_argument("--n-envs", type=int_ge(1), default=None, help="parallel training envs (default: config n_envs)")
    ap.add_argument("--seed", type=int_ge(0), nargs="+", default=[0], help="training seed(s) >= 0; one run per seed, in --out/seed<S> when several (default 0)")
    ap.add_argument("--config", type=Path, default=None, help="hyperparameter YAML keyed by env id (default: the shipped tether_env/hyperparams/<algo>.yml)")
    ap.add_argument("--hyperparams", nargs="+", metavar="KEY=VALUE", default=None, help="override single hyperparameters, e.g. learning_rate=1e-4 'policy_kwargs=dict(net_arch=[64,64])'")
    ap.add_argument("--eval-episodes", type=int_ge(1), default=None, help="episodes of the randomized set: the exact case + N-1 randomized (default: config eval_episodes or 10)")
    ap.add_argument("--eval-sets", default=None, metavar="SET[,SET...]",
                    help="evaluation sets of the comparison, comma-separated: paper (the exact case), randomized "
                    "(--eval-episodes starts, seeds 12345..), missions (--eval-missions missions drawn from the "
                    "mission ranges, seeds 54321..); default: config eval_sets or all three")
    ap.add_argument("--eval-missions", type=int_ge(1), default=None, help="missions in the mission set (default: config eval_missions or 40)")
    ap.add_argument("--eval-mission-seed", type=int_ge(0), default=None, help="base reset seed of the mission set (default 54321)")
    ap.add_argument("--eval-seed", type=int_ge(0), default=None, help="base reset seed of the randomized set (default 12345)")
    ap.add_argument("--out", type=Path, default=None, help="output dir (default runs/<algo>_<env>_seed<S>_<YYYYmmdd-HHMMSS>); with several seeds, one subdir per seed")
    ap.add_argument("--force", action="store_true", help="allow writing into an existing non-empty --out")
    ap.add_argument("--tensorboard", type=Path, default=None, help="tensorboard log dir (needs the tensorboard package)")
    ap.add_argument("--resume", type=Path, default=None, help="continue training from a run dir, checkpoint dir or model .zip (replay buffer, observation statistics and step count carry over)")
    ap.add_argument("--evaluate", type=Path, default=None, help="evaluate a saved model (run dir or .zip) without training and write the comparison")
    ap.add_argument("--trust", action="store_true", help="with --evaluate: load a run that has only an SB3 model.zip "
                    "(unpickling it can run code; runs made here also hold the pickle-free policy.npz, which needs no --trust)")
    ap.add_argument("--checkpoint-freq", type=int_ge(1), default=None, help="timesteps between atomic checkpoints (default: config checkpoint_freq or 50000)")
    ap.add_argument("--val-freq", type=int_ge(0), default=None, help="timesteps between validations on training-seed missions (seeds 2000..); the best-validated weights are saved (default: config val_freq or 0 = off)")
    ap.add_argument("--es-generations", type=int_ge(0), default=None,
                    help="after training, fine-tune the output layer by CMA-ES for this many generations into "
                         "--out/es (config es_finetune's other settings; default: config es_finetune, 0 = off)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar (on by default, via tqdm)")
    ap.add_argument("--no-plots", action="store_true", help="skip the matplotlib figures")
    ap.add_argument("--torch-threads", type=int_ge(1), default=1, help="torch.set_num_threads, in training and in --evaluate (default 1: results do not depend on the machine's cores)")
    ap.add_argument("--device", default="cpu", help="torch device (default cpu)")
    ap.add_argument("--verbose", type=int_ge(0), default=0, help="SB3 verbosity (0, 1, 2)")
    from agents.harness.tuning import add_arguments

    add_arguments(ap)  # --optimize, --n-trials, --storage, --workers, ...
    return ap


@dataclass
class Plan:
    """What :func:`main` runs: one config and out dir per seed."""

    mode: str  # "train", "resume" or "evaluate"
    configs: list = field(default_factory=list)
    outs: list[Path] = field(default_factory=list)
    files: Any = None
    saved: Any = None
    trust: bool = False  # --trust: an SB3 zip may be loaded for --evaluate


def _check_out_dir(path: Path, force: bool) -> None:
    from agents.harness.config import UsageError
    from agents.harness.rundir import check_out_dir

    try:
        check_out_dir(path)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if path.is_dir() and any(path.iterdir()) and not force:
        raise UsageError(f"--out {path} exists and is not empty; pick another dir or pass --force to write into it")


def _check_env_kwargs(env_id: str, kw: dict[str, Any], what: str) -> None:
    """Construct the env once (and reset it) so unknown or bad kwargs fail before training."""
    from agents.evaluation.rollout import make_eval_env
    from agents.harness.config import UsageError

    try:
        env = make_eval_env(env_id, kw)
        env.reset(seed=0)
        env.close()
    except (TypeError, ValueError) as e:
        raise UsageError(f"{what} for {env_id}: {e}") from None
    except OverflowError as e:  # e.g. max_time_min=1e308: the step count overflows
        raise UsageError(f"{what} for {env_id}: a value is too large ({e}) in {kw}") from None


def _check_eval_sets(cfg) -> None:
    """Build what the comparison builds before it flies: its sets, each set's env (reset on the set's
    first start) and the policy's action map there, so that eval env kwargs it cannot fly fail now,
    not after training."""
    from agents.evaluation.rollout import make_eval_env
    from agents.evaluation.sets import eval_sets
    from agents.harness.config import UsageError
    from tether_env import env_scenario

    try:
        built = eval_sets(cfg.env_id, cfg.eval_env_kwargs, cfg.eval_sets, n_episodes=cfg.eval_episodes,
                          n_missions=cfg.eval_missions, seed=cfg.eval_seed, mission_seed=cfg.eval_mission_seed)
        for es in built.values():
            env = make_eval_env(cfg.env_id, es.env_kwargs)
            env.reset(seed=es.scenarios[0]["seed"], options=es.scenarios[0]["options"])
            env.close()
            if cfg.action_map.active:
                from agents.action_map import ResidualMixer
                from tether_env.envs.core import make_params

                kw = {k: v for k, v in es.env_kwargs.items() if k != "render_mode"}
                ResidualMixer.from_config(make_params(env_scenario(cfg.env_id), **kw), cfg.action_map.as_flat())
    except (TypeError, ValueError) as e:
        raise UsageError(f"--eval-env-kwargs / config eval_env_kwargs for {cfg.env_id}: {e}") from None


def resolve(args: argparse.Namespace) -> Plan:
    """Resolve and validate everything (UsageError); nothing is trained or written here."""
    from agents.harness import config as C
    from agents.harness.rundir import default_out
    from agents.loading import detect_algo, find_run_files

    UsageError = C.UsageError
    if args.evaluate and args.resume:
        raise UsageError("--evaluate and --resume are exclusive")
    mode = "evaluate" if args.evaluate else ("resume" if args.resume else "train")
    files, saved = None, None
    src = args.evaluate or args.resume
    if src is not None:
        try:
            files = find_run_files(src, resume=mode == "resume")
        except FileNotFoundError as e:
            raise UsageError(str(e)) from None
        if files.config is not None:
            saved = C.RunConfig.from_yaml(files.config)
        algo = saved.algo if saved else detect_algo(files.model)
        if args.algo is not None and args.algo != algo:
            raise UsageError(f"--{mode}: {files.model} is a {algo} model; --algo {args.algo} cannot apply")
        env_id = args.env or (saved.env_id if saved else "TetherRetrieve-v0")
        if saved is not None and env_id != saved.env_id:
            raise UsageError(f"--{mode}: the run was trained on {saved.env_id}; --env {env_id} would switch the task")
        if len(args.seed) > 1:
            raise UsageError("--evaluate/--resume take a single --seed")
    else:
        algo = args.algo or "ppo"
        env_id = args.env or "TetherRetrieve-v0"
    if args.tensorboard is not None and mode != "evaluate":
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            raise UsageError("--tensorboard needs the tensorboard package (pip install tensorboard)") from None

    cli_env_kw = C.parse_kv(args.env_kwargs, "--env-kwargs")
    cli_eval_kw = C.parse_kv(args.eval_env_kwargs, "--eval-env-kwargs") if args.eval_env_kwargs is not None else None
    overrides = C.parse_kv(args.hyperparams, "--hyperparams")
    runtime = dict(device=C.check_device(args.device), torch_threads=args.torch_threads, verbose=args.verbose,
                   progress=not args.no_progress, plots=not args.no_plots,
                   tensorboard_log=str(args.tensorboard) if args.tensorboard else None)

    # The base: the saved run's config (resume/evaluate) -- the saved one wins over the shipped file --
    # else the zoo file; --config's entries then apply over a saved base like --hyperparams.
    if saved is not None:
        base = saved.replace(**runtime)
        if args.config is not None:
            base = C.apply_overrides(base, C.load_zoo_config(algo, env_id, args.config))
    else:
        base = C.from_zoo(algo, env_id, C.load_zoo_config(algo, env_id, args.config), **runtime)
    cfg = C.apply_overrides(base, overrides)

    env_kwargs = {**cfg.env_kwargs, **cli_env_kw}
    if cli_eval_kw is not None:
        eval_kwargs = cli_eval_kw
    elif cli_env_kw:
        # The comparison flies fixed missions: the training draws (start widths, mission ranges) stay out.
        eval_kwargs = {k: v for k, v in env_kwargs.items() if k not in ("randomize", "l0_range_km", "lm_range_km")}
    else:
        eval_kwargs = cfg.eval_env_kwargs
    changes: dict[str, Any] = dict(env_kwargs=env_kwargs, eval_env_kwargs=eval_kwargs)
    for flag, fld in (("timesteps", "timesteps"), ("n_envs", "n_envs"), ("eval_episodes", "eval_episodes"),
                      ("checkpoint_freq", "checkpoint_freq"), ("eval_seed", "eval_seed"), ("eval_sets", "eval_sets"),
                      ("eval_missions", "eval_missions"), ("eval_mission_seed", "eval_mission_seed"),
                      ("val_freq", "val_freq")):
        if getattr(args, flag) is not None:
            changes[fld] = getattr(args, flag)
    if args.es_generations is not None:
        changes["es_finetune"] = {**cfg.es_finetune, "generations": args.es_generations}
    if mode != "train" or args.seed != [0] or saved is None:
        changes["seed"] = args.seed[0]
    cfg = cfg.replace(**changes)
    if mode != "evaluate" and cfg.algo == C.SELECTOR_ALGO:
        raise UsageError(f"--{mode}: a gain selector is not trained by train.py; fit one with "
                         "python -m agents.harness.selector (train.py --evaluate reloads it)")
    if mode != "evaluate" and cfg.algo == C.NMPC_ALGO:
        raise UsageError(f"--{mode}: an NMPC run is not trained; fly one with train.py nmpc "
                         "(train.py --evaluate reloads it)")
    if mode != "evaluate":
        if env_kwargs.get("render_mode") not in (None, "rgb_array"):  # the training envs (tether_env.sb3) draw no window
            raise UsageError(f"--env-kwargs / config env_kwargs: render_mode of the training envs must be None or "
                             f"'rgb_array', got {env_kwargs['render_mode']!r}")
        _check_env_kwargs(env_id, env_kwargs, "--env-kwargs / config env_kwargs")
    _check_env_kwargs(env_id, eval_kwargs, "--eval-env-kwargs / config eval_env_kwargs")
    _check_eval_sets(cfg)
    if mode == "resume" and saved is not None:
        C.resume_changes(saved, cfg)  # refuse early what cannot be honoured

    seeds = list(dict.fromkeys(args.seed))
    plan = Plan(mode=mode, files=files, saved=saved, trust=bool(getattr(args, "trust", False)))
    for s in seeds:
        if args.out is None:
            out = default_out(ROOT, cfg.algo if mode != "evaluate" else f"eval_{cfg.algo}", env_id, s)
        elif len(seeds) == 1:
            out = args.out
        else:
            out = args.out / f"seed{s}"
        # A study's --out is reused on purpose: a rerun resumes the study.
        _check_out_dir(out, args.force or getattr(args, "optimize", False) or getattr(args, "storage", None) is not None
                       or getattr(args, "workers", 1) > 1)
        plan.configs.append(cfg.replace(seed=s))
        plan.outs.append(out)
    return plan


def _evaluate(plan: Plan, cfg, out: Path) -> None:
    import yaml

    from agents.harness import config as C
    from agents.harness.config import UsageError
    from agents.harness.experiment import Experiment
    from agents.harness.rundir import write_command, write_text
    from agents.loading import load_policy

    try:
        if cfg.algo == C.NMPC_ALGO:
            from agents.harness.nmpc_run import nmpc_policy

            out.mkdir(parents=True, exist_ok=True)
            policy = nmpc_policy(plan.files.model, cfg.env_id, out)
        else:
            policy = load_policy(plan.files.model, algo=cfg.algo, env_id=cfg.env_id, env_kwargs=cfg.eval_env_kwargs,
                                 device=cfg.device, trust=plan.trust)
    except ValueError as e:  # a corrupt or foreign file: the user's input
        raise UsageError(f"--evaluate: {e}") from None
    from agents.loading import read_config, warn_untrained_missions
    from tether_env import env_scenario

    try:
        warn_untrained_missions(read_config(plan.files.config), env_scenario(cfg.env_id), cfg.eval_env_kwargs,
                                mission_set="missions" in cfg.eval_sets, name=f"--evaluate {plan.files.model.parent}")
    except ValueError as e:
        raise UsageError(f"--evaluate: {e}") from None
    import torch

    # Float32 matmuls round differently with other thread counts (final states by ~1e-5), so the
    # comparison follows --torch-threads (default 1, as in training and ES), not the machine's cores.
    torch.set_num_threads(cfg.torch_threads)
    out.mkdir(parents=True, exist_ok=True)
    d = cfg.to_dict()
    from agents.loading import ES_RECORD_KEY, SELECTOR_RECORD_KEY

    saved = read_config(plan.files.config) if plan.files.config else {}
    for key in (ES_RECORD_KEY, SELECTOR_RECORD_KEY):  # keep the training record (and so the policy's name)
        if saved.get(key) is not None:
            d[key] = saved[key]
    d["evaluated"] = str(plan.files.model)
    write_text(out / "config.yaml", yaml.safe_dump(d, sort_keys=False))
    write_command(out)
    ep = plan.files.model.parent / "episodes.csv"
    if ep.is_file() and ep.resolve() != (out / "episodes.csv").resolve():
        write_text(out / "episodes.csv", ep.read_text())
    Experiment(cfg, out).evaluate(policy)


def _train(plan: Plan, cfg, out: Path) -> None:
    from agents.harness.experiment import Experiment

    exp = Experiment(cfg, out, resume_from=plan.files if plan.mode == "resume" else None, saved_cfg=plan.saved)
    try:
        summary = exp.train()
        exp.evaluate()
    finally:
        exp.close()
    if cfg.es_finetune["generations"]:
        if summary.get("interrupted"):
            print(f"[train.py] training was interrupted: no ES stage; run it with: python train.py es "
                  f"{' '.join(es_stage_argv(cfg, out))}", flush=True)
        else:
            _es_stage(cfg, out)


def es_stage_argv(cfg, out: Path) -> list[str]:
    """The ES engine's command line (``train.py es``) of a run's ES stage (config ``es_finetune``)."""
    es = cfg.es_finetune
    return ["--model", str(out), "--out", str(out / "es"), "--seed", str(cfg.seed), "--generations", str(es["generations"]),
            "--popsize", str(es["popsize"]), "--sigma0", repr(es["sigma0"]), "--missions", str(es["missions"]),
            "--paper-starts", str(es["paper_starts"]), "--validation-missions", str(es["validation_missions"])]


def _es_stage(cfg, out: Path) -> None:
    """The ES stage on the run just trained, in ``out/es``: the ES engine's own run (and comparison, whose
    verdict ends the job); an interrupted stage resumes with the printed ``train.py es`` command."""
    from agents.harness.es import main as es_main

    argv = es_stage_argv(cfg, out)
    print(f"[train.py] ES stage: python train.py es {' '.join(argv)}", flush=True)
    code = es_main(argv, prog="train.py es")
    if code == 130:
        print(f"[train.py] the ES stage was interrupted; resume it with: python train.py es {' '.join(argv)}", flush=True)
        raise KeyboardInterrupt
    if code:
        raise SystemExit(code)


#: ``train.py <command> ...``: every engine's command line behind the one entry point (each is also
#: ``python -m <module>`` and a console script).
SUBCOMMANDS = {
    "es": "agents.harness.es",
    "selector": "agents.harness.selector",
    "tune-law": "agents.tune_classical",
    "recipe": "agents.harness.recipes",
    "render": "agents.render_cli",
    "nmpc": "agents.harness.nmpc_run",
}


def subcommand_main(name: str, prog: str | None = None):
    """The ``main(argv)`` of :data:`SUBCOMMANDS` ``[name]``, with its usage line under ``prog``."""
    import functools
    import importlib

    return functools.partial(importlib.import_module(SUBCOMMANDS[name]).main, prog=prog or f"train.py {name}")


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv``, resolve the run(s), train/evaluate; usage errors exit 2 with the message.
    ``train.py <command> ...`` (:data:`SUBCOMMANDS`) runs another engine's command line."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in SUBCOMMANDS:
        return int(subcommand_main(argv[0])(argv[1:]) or 0)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        import stable_baselines3  # noqa: F401
        import torch  # noqa: F401
        import yaml  # noqa: F401
    except ImportError as e:
        parser.exit(2, f"train.py: error: {e.name or e} is missing; install the training extra: {INSTALL_HINT}\n")
    from agents.harness.config import UsageError

    try:
        plan = resolve(args)
    except (UsageError, ValueError) as e:
        parser.error(str(e))
    from agents.harness import multiseed, tuning

    try:
        if tuning.uses_study(args, plan):  # --optimize, or seeds on --workers/--storage
            return tuning.optimize_main(args, plan) if args.optimize else multiseed.seeds_main(args, plan)
    except (UsageError, ValueError, tuning.StorageUnreachable) as e:
        parser.error(str(e))
    except tuning.WorkersLost as e:
        print(f"train.py: {e}", file=sys.stderr)
        return 1
    for cfg, out in zip(plan.configs, plan.outs):
        print(f"[train.py] {plan.mode} {cfg.algo} on {cfg.env_id} seed {cfg.seed} -> {out}", flush=True)
        try:
            if plan.mode == "evaluate":
                _evaluate(plan, cfg, out)
            else:
                _train(plan, cfg, out)
        except UsageError as e:
            parser.error(str(e))
    if plan.mode == "train" and len(plan.configs) > 1:
        return multiseed.write_plan_summary(args, plan)
    return 0


if __name__ == "__main__":
    sys.exit(main())
