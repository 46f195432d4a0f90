"""``train.py nmpc``: the NMPC reference (:mod:`agents.nmpc`) as a run dir, compared with the laws.

    train.py nmpc --env TetherDeploy-v0 --resolve-every 20 --tighten 10 --out DIR
    train.py nmpc --env TetherRetrieve-v0 --resolve-every 100 --tighten 40 --max-iter 300 --out DIR

It writes ``DIR/config.yaml`` (algo ``nmpc``, the evaluation sets) and ``DIR/nmpc.json`` (the
controller's settings, then each flight as it ends), flies the NMPC from every start of the
evaluation sets, and writes the comparison with the laws (``comparison.json``/``.md``), as
``train.py --evaluate`` does for a trained policy. A start takes minutes to an hour (0.2-2.8 s of
compute a control step on one core; ``--workers N`` flies N starts at once), so the same command
again keeps the flights already made and flies only the rest; other settings in an existing run dir
are refused. ``train.py --evaluate DIR`` replays the flights (seconds), and flies any start of its
sets that the run dir lacks.

Needs the ``optimal`` extra (``casadi``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Sequence

from agents.loading import NMPC_ALGO, NMPC_MODEL_FILE


def nmpc_policy(model: str | Path, env_id: str, out: str | Path, log=print):
    """The :class:`agents.nmpc.NMPCPolicy` of an NMPC file ``model`` for ``env_id``, saving every flight
    (those loaded and those it flies) to ``out/nmpc.json``; ValueError for a foreign or bad file."""
    from agents.nmpc import NMPCPolicy

    pol = NMPCPolicy.load(model, save_to=Path(out) / NMPC_MODEL_FILE, log=lambda m: log(m, flush=True))
    if pol.env_id != env_id:
        raise ValueError(f"{model} holds NMPC flights of {pol.env_id}, not of {env_id}")
    return pol


def run_nmpc(env_id: str, out: str | Path, settings: dict[str, Any], eval_sets: Any = None,
             eval_env_kwargs: dict[str, Any] | None = None, eval_episodes: int | None = None,
             eval_missions: int | None = None, plots: bool = True, log=print, workers: int = 1) -> dict[str, Any]:
    """Fly the NMPC with ``settings`` (:meth:`agents.nmpc.NMPCController.settings`) on the
    evaluation sets of ``env_id`` into the run dir ``out`` (module docstring), ``workers`` starts at
    once; returns the comparison. ValueError for bad settings, or an existing run dir of other
    settings or env."""
    import yaml

    from agents.harness.config import RunConfig
    from agents.harness.experiment import Experiment
    from agents.nmpc import NMPCController, NMPCPolicy
    from tether_env.atomic import write_text_atomic

    ctl = NMPCController(**settings)
    say = lambda m: log(m, flush=True)  # noqa: E731
    changes: dict[str, Any] = {"eval_env_kwargs": dict(eval_env_kwargs or {}), "plots": plots}
    for k, v in (("eval_sets", eval_sets), ("eval_episodes", eval_episodes), ("eval_missions", eval_missions)):
        if v is not None:
            changes[k] = v
    cfg = RunConfig(algo=NMPC_ALGO, env_id=env_id, timesteps=0, **changes)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / NMPC_MODEL_FILE
    if path.exists():  # the same command again: keep the flights made
        pol = NMPCPolicy.load(path, save_to=path, log=say, workers=workers)
        if pol.env_id != env_id or pol.controller.settings() != ctl.settings():
            raise ValueError(f"{path} holds NMPC flights of {pol.env_id} with {pol.controller.settings()}; this run is "
                             f"{env_id} with {ctl.settings()}: pick another --out, or the same settings to continue")
        say(f"[nmpc] {path}: {len(pol.flights)} flights kept")
    else:
        pol = NMPCPolicy(env_id, ctl, save_to=path, log=say, workers=workers)
        pol.save(path)
    write_text_atomic(out / "config.yaml", yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    return Experiment(cfg, out).evaluate(pol)


def main(argv: Sequence[str] | None = None, prog: str = "python -m agents.harness.nmpc_run") -> int:
    from agents.harness.config import RunConfig, UsageError, parse_kv
    from agents.nmpc import NMPCController
    from tether_env import env_scenario
    from tether_env.envs.core import make_params

    d = NMPCController().settings()
    ap = argparse.ArgumentParser(prog=prog, description="The NMPC reference as a run dir: it flies every start of the "
                                 "evaluation sets and compares itself with the laws (train.py --evaluate replays it).",
                                 epilog="A kill keeps every finished flight: the same command continues.")
    ap.add_argument("--env", required=True, choices=("TetherDeploy-v0", "TetherRetrieve-v0"))
    ap.add_argument("--out", required=True, type=Path, help="the run dir (the same one again continues it)")
    ap.add_argument("--resolve-every", type=int, default=d["resolve_every"], help="control intervals between re-solves")
    ap.add_argument("--tighten", type=int, default=d["tighten"], help="the first tightening step (intervals)")
    ap.add_argument("--growth", type=float, default=d["growth"], help="the tightening step's factor after an adopted plan")
    ap.add_argument("--max-iter", type=int, default=d["max_iter"], help="IPOPT iterations per NLP")
    ap.add_argument("--max-tries", type=int, default=d["max_tries"], help="NLPs per re-solve step")
    ap.add_argument("--eval-sets", default=None, metavar="SET[,SET...]",
                    help="evaluation sets (default paper,randomized,missions; see train.py --help)")
    ap.add_argument("--eval-episodes", type=int, default=None, help="episodes of the randomized set (default 10)")
    ap.add_argument("--eval-missions", type=int, default=None, help="missions in the mission set (default 40)")
    ap.add_argument("--eval-env-kwargs", nargs="*", metavar="KEY=VALUE", default=None,
                    help="env kwargs of the comparison env, e.g. l0_km=5 lm_km=1 control_interval_min=2")
    ap.add_argument("--workers", type=int, default=1,
                    help="processes that fly starts at once, a core each (default 1; the flights are the same)")
    ap.add_argument("--no-plots", action="store_true", help="skip the matplotlib figures")
    args = ap.parse_args(argv)
    settings = {"resolve_every": args.resolve_every, "tighten": args.tighten, "growth": args.growth,
                "max_iter": args.max_iter, "max_recounts": d["max_recounts"], "theta_max_deg": d["theta_max_deg"],
                "max_tries": args.max_tries}
    from agents.harness.rundir import check_out_dir, sigterm_as_ctrl_c, write_command

    try:
        check_out_dir(args.out)
        if args.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {args.workers}")
        kw = parse_kv(args.eval_env_kwargs, "--eval-env-kwargs") if args.eval_env_kwargs is not None else None
        NMPCController(**settings)
        RunConfig(algo=NMPC_ALGO, env_id=args.env, timesteps=0, **{k: v for k, v in (
            ("eval_sets", args.eval_sets), ("eval_episodes", args.eval_episodes), ("eval_missions", args.eval_missions),
            ("eval_env_kwargs", kw)) if v is not None})  # the sets' settings, checked before anything is written
        make_params(env_scenario(args.env), **{k: v for k, v in (kw or {}).items() if k != "render_mode"})
    except (UsageError, ValueError) as e:
        ap.error(str(e))
    try:
        import casadi  # noqa: F401
    except ImportError:
        ap.exit(2, f"{ap.prog}: error: the NMPC needs casadi: pip install 'tether-env[optimal]'\n")
    try:
        with sigterm_as_ctrl_c():  # kill keeps the flights as Ctrl-C does
            args.out.mkdir(parents=True, exist_ok=True)
            write_command(args.out)
            run_nmpc(args.env, args.out, settings, args.eval_sets, kw, args.eval_episodes, args.eval_missions,
                     plots=not args.no_plots, workers=args.workers)
    except (UsageError, ValueError) as e:
        ap.error(str(e))
    except KeyboardInterrupt:
        print(f"{ap.prog}: interrupted; the finished flights are in {args.out / NMPC_MODEL_FILE} "
              "(the same command continues)", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
