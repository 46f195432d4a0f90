"""Every reserved block of reset seeds, in one table, and the check that a new use stays clear of them.

Which seeds what uses (episode ``i`` of a block gets ``start + i``):

* training a learned policy: the run's ``--seed s``, env ``i`` of the training VecEnv reset with
  ``s + i`` (small integers);
* tuning the classical gains: :data:`TUNING_SEED`..;
* validation during training and ES (model selection): :data:`VALIDATION_SEED`.. (missions) and
  ``VALIDATION_SEED + 500``.. (paper starts);
* ES training episodes: :func:`es_train_seed` (from :data:`ES_SEED`);
* the gain selector's training episodes: :func:`selector_data_seeds` (from :data:`SELECTOR_SEED`);
* hyperparameter tuning (``train.py --optimize``): the comparison's seed + :data:`HPO_SEED_OFFSET`;
* the comparison: randomized set :data:`EVAL_SEEDS` ``["randomized"]``.., mission set ``["missions"]``...
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

#: Base reset seeds of the evaluation sets (episode i gets base + i). The paper set has no random
#: draw (all widths 0, no mission range); its seed is the randomized set's.
EVAL_SEEDS = {"paper": 12345, "randomized": 12345, "missions": 54321}

#: Seeds of the tuning of the classical gains (a tuning set of at most :data:`TUNING_SEEDS` episodes).
TUNING_SEED = 1000
TUNING_SEEDS = 540

#: Reset seeds of the validation set: disjoint from learned-policy training (small integers),
#: from the classical tuning (1000..1539) and from the comparison (12345.., 54321..).
VALIDATION_SEED = 2000
VALIDATION_MISSIONS = 64
VALIDATION_PAPER_STARTS = 8
#: A larger validation set may use mission seeds up to ``VALIDATION_SEED + VALIDATION_MAX_MISSIONS - 1``,
#: below the paper starts' ``VALIDATION_SEED + 500``; the whole block is reserved.
VALIDATION_MAX_MISSIONS = 500

#: First reset seed of the ES training episodes: ES seed s, generation g starts at
#: ``ES_SEED + 100000 s + 1000 g`` (missions), paper starts 500 above.
ES_SEED = 4000

#: First reset seed of the gain selector's training episodes; per selector seed, the missions'
#: seeds and the paper starts' seeds are two blocks of :data:`SELECTOR_BLOCK`.
SELECTOR_SEED = 10_000_000
SELECTOR_BLOCK = 50_000

#: Offset of the hyperparameter-tuning scenario seeds from the comparison's ``--eval-seed``.
HPO_SEED_OFFSET = 100_000

#: Which seeds what uses; the evaluation seeds are disjoint from the others.
SEED_POLICY = (
    "training: the run's --seed s, env i of the training VecEnv reset with s + i (small integers); "
    "classical-gain tuning (agents.tune_classical): seeds 1000..; evaluation: randomized set 12345.. "
    "(episode 0 the exact case), mission set 54321.."
)


def es_train_seed(seed: int, generation: int) -> int:
    """First reset seed of generation ``generation``'s training episodes for ES seed ``seed``."""
    if seed < 0 or generation < 0:
        raise ValueError(f"seed and generation must be >= 0, got {seed}, {generation}")
    return ES_SEED + 100000 * seed + 1000 * generation


def es_used_seeds(seed: int, generation: int, n_missions: int, n_paper_starts: int) -> tuple[range, range]:
    """The reset seeds an ES generation's episodes use: its missions, then its paper starts."""
    s = es_train_seed(seed, generation)
    return range(s, s + n_missions), range(s + 500, s + 500 + n_paper_starts)


def selector_data_seeds(seed: int, n_missions: int, n_paper_starts: int) -> tuple[range, range]:
    """The reset seeds of selector seed ``seed``'s training episodes: its missions, then its paper starts."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    for name, n in (("episodes", n_missions), ("paper_starts", n_paper_starts)):
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= SELECTOR_BLOCK:
            raise ValueError(f"{name} must be an integer in [0, {SELECTOR_BLOCK}], got {n!r}")
    s = SELECTOR_SEED + 2 * SELECTOR_BLOCK * seed
    return range(s, s + n_missions), range(s + SELECTOR_BLOCK, s + SELECTOR_BLOCK + n_paper_starts)


def reserved_seeds(cfg: Mapping[str, Any]) -> dict[str, range]:
    """Seed blocks that training episodes must not touch: the comparison's (with the run's own set
    sizes, from its config ``cfg``), the validation set's and the classical tuner's."""
    n_rand = int(cfg.get("eval_episodes", 10))
    n_miss = int(cfg.get("eval_missions", 40))
    r_seed = int(cfg.get("eval_seed", EVAL_SEEDS["randomized"]))
    m_seed = int(cfg.get("eval_mission_seed", EVAL_SEEDS["missions"]))
    return {"randomized evaluation set": range(r_seed, r_seed + n_rand),
            "mission evaluation set": range(m_seed, m_seed + n_miss),
            "validation missions": range(VALIDATION_SEED, VALIDATION_SEED + VALIDATION_MAX_MISSIONS),
            "validation paper starts": range(VALIDATION_SEED + 500, VALIDATION_SEED + 500 + VALIDATION_PAPER_STARTS),
            "classical tuning": range(TUNING_SEED, TUNING_SEED + TUNING_SEEDS)}


def check_clear(used_blocks: Sequence[range], cfg: Mapping[str, Any], who: str, advice: str = "",
                kind: str = "training seeds") -> None:
    """ValueError naming ``who`` and the reserved block (:func:`reserved_seeds`) that a block of
    ``used_blocks`` (``kind``, in the message) reaches."""
    reserved = reserved_seeds(cfg)
    for used in used_blocks:
        for what, r in reserved.items():
            if len(used) and len(r) and used.start < r.stop and r.start < used.stop:
                raise ValueError(f"{who}: {kind} {used.start}..{used.stop - 1} overlap the {what} "
                                 f"({r.start}..{r.stop - 1}){advice}")
