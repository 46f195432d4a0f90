"""The paper case's mission time along a line between two policies' output layers, and around the end.

Is a policy's time on the exact paper start (one deterministic episode) a smooth function of its
weights, or a lottery? This flies the exact start with the output layer (the layer the ES engine
tunes, ``agents.harness.es.OutputLayer``) set to ``(1 - a) x_from + a x_to`` for ``--points``
values of ``a`` in [0, 1], then to ``x_to`` plus ``--draws`` normal changes of each sd in
``--perturb``. Everything else (the network below the layer, the observation statistics, the
action map) is the ``--to`` policy's, so both runs must come from the same network (an ES run and
the run it started from, or two ES runs of one seed). Each value is the validation score's
(``agents.evaluation.sets.policy_score`` with the exact start alone): the mission time of a
success, or ``max_time_min`` + 50..100 min for a failure.

Usage: ``python benchmarks/paper_case_line.py --from runs/es_retrieve_v4/seed0 --to
runs/es_retrieve_v5/seed0 --points 11 --perturb 0.001 0.003 --draws 20``
"""

from __future__ import annotations

import argparse

import numpy as np

from agents.evaluation.sets import policy_score
from agents.harness.es import OutputLayer
from agents.loading import find_run_files, load_policy, read_config


def paper_time(policy, env_id: str) -> float:
    """Score of ``policy`` on the exact paper start, in min (see the module docstring)."""
    return policy_score(lambda fam: policy, env_id, 0, 0, 0, exact=1)[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--from", dest="src", required=True, help="run dir whose output layer starts the line")
    ap.add_argument("--to", dest="dst", required=True, help="run dir whose policy flies, and whose layer ends the line")
    ap.add_argument("--points", type=int, default=11, help="points on the line, both ends included (>= 2)")
    ap.add_argument("--perturb", type=float, nargs="*", default=[], help="sd of the changes around --to's layer")
    ap.add_argument("--draws", type=int, default=20, help="changes per sd")
    ap.add_argument("--seed", type=int, default=12, help="seed of the changes")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)  # as in training, ES and train.py --evaluate
    if args.points < 2:
        ap.error(f"--points must be >= 2, got {args.points}")
    if args.draws < 1:
        ap.error(f"--draws must be >= 1, got {args.draws}")
    if any(not (np.isfinite(sd) and sd > 0) for sd in args.perturb):
        ap.error(f"--perturb: positive sds, got {args.perturb}")
    try:
        env_ids = [read_config(find_run_files(p).config)["env_id"] for p in (args.src, args.dst)]
        if env_ids[0] != env_ids[1]:
            raise ValueError(f"--from is a {env_ids[0]} policy and --to a {env_ids[1]} one")
        start, policy = load_policy(args.src), load_policy(args.dst)
        if not (hasattr(start, "model") and hasattr(policy, "model")):
            raise ValueError("both runs must be SB3 policies (a gain selector has no output layer)")
        layer_from, layer = OutputLayer(start.model), OutputLayer(policy.model)
    except (ValueError, FileNotFoundError, KeyError) as e:
        ap.error(str(e))
    x_from, x_to = layer_from.get(), layer.get()
    if x_from.shape != x_to.shape:
        ap.error(f"--from's output layer has {x_from.size} parameters and --to's {x_to.size}: not the same network")
    env_id = env_ids[1]

    def at(x: np.ndarray) -> float:
        layer.set(x)
        return paper_time(policy, env_id)

    line = [at(x_from + a * (x_to - x_from)) for a in np.linspace(0.0, 1.0, args.points)]
    print(f"{env_id} exact paper start; |x_to - x_from| = {np.linalg.norm(x_to - x_from):.4f} over {x_to.size} parameters")
    print("along the line from --from to --to [min]:", " ".join(f"{t:.1f}" for t in line), flush=True)
    rng = np.random.default_rng(args.seed)
    for sd in args.perturb:
        ts = np.sort([at(x_to + sd * rng.standard_normal(x_to.size)) for _ in range(args.draws)])
        print(f"{args.draws} changes of sd {sd:g} around --to: mean {ts.mean():.1f}, min {ts.min():.1f}, "
              f"max {ts.max():.1f} min; sorted", " ".join(f"{t:.1f}" for t in ts), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
