"""Command line: a GIF (and optionally the ground tracks) of one episode of a chosen policy.

    python -m agents.render_cli --env TetherDeploy-v0 --out episode.gif --track track.png
    python -m agents.render_cli --env TetherRetrieve-v0 --policy length_rate --out retrieve.gif
    python -m agents.render_cli --env TetherRetrieve-v0 --model agents/pretrained/ppo_TetherRetrieve-v0 --out learned.gif

It prints the GIF's path, then the episode's outcome (termination reason, mission time, final
length, success). ``python -m tether_env.render`` runs this same command line. The choice of policy is made here,
in the policies package, so that the library (:func:`tether_env.render.record_episode`, which
takes a policy object) does not depend on it.
"""

from __future__ import annotations

import argparse
from typing import Any, Callable

from agents.harness.config import ENV_IDS, int_ge
from agents.length_rate import LengthRatePolicy
from agents.mission_function import MissionFunctionPolicy

__all__ = ["POLICIES", "build_parser", "keep_outcome", "main", "outcome_line", "policy_factory"]

#: The law-based policies the command line can pick by name (each is built from the env).
POLICIES: dict[str, Callable[[Any], Any]] = {
    "mission_function": MissionFunctionPolicy,
    "length_rate": LengthRatePolicy,
}


def policy_factory(name: str | None = None, model: str | None = None, env_id: str | None = None,
                   env_kwargs: dict[str, Any] | None = None, trust: bool = False) -> Callable[[Any], Any]:
    """A callable ``env -> policy`` for :func:`tether_env.render.record_episode`.

    ``model`` (a run directory or an SB3 ``.zip``, loaded with
    :func:`agents.loading.load_policy` together with the statistics saved beside it)
    takes precedence over ``name`` (a key of :data:`POLICIES`; default ``mission_function``).
    ``trust``: a run with only an SB3 zip may be loaded (see :func:`agents.loading.load_policy`).
    """
    if model is not None:
        if name is not None:
            raise ValueError(f"give either a policy name ({name!r}) or a model ({model!r}), not both")
        from agents.loading import load_policy

        def load(_env):
            return load_policy(model, env_id=env_id, env_kwargs=env_kwargs, trust=trust)

        return load
    name = "mission_function" if name is None else name
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; choose from {sorted(POLICIES)} or pass --model PATH")
    return POLICIES[name]


def keep_outcome(factory: Callable[[Any], Any], outcome: dict[str, Any]) -> Callable[[Any], Any]:
    """``factory`` (env -> policy) that also makes the env it is given keep the episode's outcome in
    ``outcome``: the last step's info plus ``max_time_min`` (the env's time limit, min)."""
    def make(env: Any) -> Any:
        step = env.step
        outcome["max_time_min"] = float(env.unwrapped.params.max_time_min)

        def step_and_keep(action: Any) -> tuple:
            result = step(action)
            outcome.update(result[4])
            return result

        env.step = step_and_keep
        return factory(env)

    return make


def outcome_line(outcome: dict[str, Any]) -> str:
    """The episode's outcome in one line: termination reason and time, mission time (the time of
    success; an episode that does not succeed counts ``max_time_min``, as in the comparison),
    final length [km] and success."""
    success = bool(outcome["is_success"])
    mission = outcome["t_min"] if success else outcome["max_time_min"]
    counted = "" if success else ", max_time_min: the episode did not succeed"
    return (f"outcome: {outcome['termination_reason']} at {outcome['t_min']:.1f} min; mission time {mission:.1f} min"
            f"{counted}; final length {outcome['l_km']:.2f} km; success {success}")


def model_env_id(model: str) -> str:
    """The env id a saved run was trained on (its ``config.yaml``), for ``--model`` without ``--env``."""
    from agents.loading import find_run_files, read_config

    files = find_run_files(model)
    cfg = read_config(files.config) if files.config else None
    if not isinstance(cfg, dict) or not isinstance(cfg.get("env_id"), str):
        raise ValueError(f"{model}: no config.yaml with an env_id beside the model; pass --env")
    return cfg["env_id"]


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=prog or "python -m agents.render_cli",
        description="Save a GIF of one episode of a policy: the mission-function baseline by default, "
                    "a named law-based policy (--policy) or a learned SB3 model (--model).")
    ap.add_argument("--env", default=None, choices=ENV_IDS,
                    help="env id (default: the --model's training env, else TetherDeploy-v0)")
    ap.add_argument("--out", default="episode.gif", help="GIF path (default: %(default)s)")
    ap.add_argument("--every", type=int, default=20,
                    help="keep a frame every N control steps (default: %(default)s)")
    ap.add_argument("--seed", type=int_ge(0), default=0,
                    help="seed of the episode's reset; the default env starts from the paper's exact "
                         "case whatever the seed (default: %(default)s)")
    ap.add_argument("--track", default=None, help="also write the host's and the subsatellite's ground tracks to this PNG")
    who = ap.add_mutually_exclusive_group()
    who.add_argument("--policy", choices=sorted(POLICIES), default=None,
                     help="law-based policy to run (default: mission_function)")
    who.add_argument("--model", default=None, metavar="PATH",
                     help="a learned policy: a train.py run directory (e.g. agents/pretrained/ppo_TetherRetrieve-v0) "
                          "or an SB3 .zip with its statistics beside it")
    ap.add_argument("--trust", action="store_true",
                    help="with --model: load a run that has only an SB3 model.zip (unpickling it can run code)")
    return ap


def main(argv: list[str] | None = None, prog: str | None = None) -> int:
    """Parse ``argv``, record the episode, print the GIF's path and then the episode's outcome
    (:func:`outcome_line`); returns the exit code."""
    from agents.harness.rundir import check_out_file
    from tether_env.render import record_episode

    ap = build_parser(prog)
    args = ap.parse_args(argv)
    try:
        check_out_file(args.out)
        if args.track is not None:
            check_out_file(args.track, "--track")
        if args.env is None:
            args.env = model_env_id(args.model) if args.model is not None else "TetherDeploy-v0"
        factory = policy_factory(args.policy, args.model, env_id=args.env, trust=args.trust)
        outcome: dict[str, Any] = {}
        path = record_episode(args.env, args.out, policy=keep_outcome(factory, outcome), every=args.every,
                              seed=args.seed, track_path=args.track)
    except (ValueError, FileNotFoundError, ImportError) as exc:
        ap.error(str(exc))
    print(path)
    print(outcome_line(outcome))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
