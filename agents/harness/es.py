"""Evolution-strategy fine-tuning of a saved policy's output layer: CMA-ES on the deterministic
policy, run as a study on the project's search engine (:mod:`agents.harness.tuning`).

Why: PPO's exploration noise wrecks the tuned law that a residual policy starts from, so its
gradient mostly teaches the policy to live with its own noise. An evolution strategy (Salimans et
al., 2017) needs no action noise: it perturbs the weights and scores each candidate by running the
*deterministic* policy, so it optimizes what the comparison measures.

What it searches: the weights and bias of the policy's last layer (PPO's ``action_net``, SAC's
``actor.mu``): 65 numbers for a 64-unit network; the hidden layers, the observation statistics and
the action map stay as saved. ``--residual-finish G`` sets the action map's finish gate (the base law
flies alone once the tether is within a length ratio G of lm; :class:`agents.action_map.ResidualMixer`)
for the run and its output; ``--generations 0`` then only validates and writes the start with it.

How it runs: each candidate is one trial of an Optuna study whose sampler is CMA-ES (Optuna's
``CmaEsSampler``; popsize trials a generation, the state restored from the stored trials), so the
study's storage, workers, heartbeat, retry and signals are the engine's: ``--workers N`` evaluates N
candidates of a generation at once, and ``--storage postgresql+psycopg://...`` spreads one run over
processes and machines. A worker asks a generation's candidates together (popsize / workers of
them) and flies them in one batch of episodes, each candidate's network on its own rows, so each
score is the one that candidate gets alone, bit for bit (:class:`_Heads`). The start is trial 0.
Then the mean of each generation (CMA-ES's own, after
the generation's update) is scored on the validation set in a second study of enqueued trials, run
by the same workers, and the best-validated weights are kept, the start included, so the result
is never worse on validation than its start. The same command again resumes both studies; a resume
with other settings is refused.

Each generation draws fresh training episodes (so the search cannot fit one fixed set): ``n_missions``
missions from the mission ranges and ``n_paper_starts`` randomized paper-case starts, on reset seeds
:func:`agents.evaluation.seeds.es_train_seed` ``(seed, generation)`` and onwards, disjoint from every
other reserved block (:mod:`agents.evaluation.seeds`); every candidate of a generation flies the
same episodes, and :func:`check_disjoint` refuses a run whose seeds would reach a reserved block.
The score is :func:`agents.evaluation.sets.policy_score` (success-weighted mission time, min), the
validation :func:`agents.evaluation.sets.validation_score` (``--validation-missions``, 64 by default,
up to 500). With several workers a generation may hold a candidate more than popsize (asked while
the last ones ran); CMA-ES uses the first popsize that finish.

Output, in ``--out`` (``seed<s>/`` per seed): ``study.db`` (the two studies, unless ``--storage``),
a run dir that ``train.py --evaluate`` reloads (``policy.npz``, ``vecnormalize.npz``, ``config.yaml``
with an ``es_finetuned`` record), written once the run is complete, ``es_log.csv`` (one row per
generation), ``train_summary.json`` and the comparison. With several seeds: ``summary.json`` /
``summary.md`` (mean and 95 % bootstrap CI) and ``es_curve_seeds.png`` in ``--out``. Ctrl-C or SIGTERM
ends the running trials cleanly (they are run again on resume) and exits with status 130.

    python -m agents.harness.es --model runs/ppo_deploy/seed{seed} --seed 0 1 2 --out runs/es_deploy --workers 2
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import pickle
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from agents.action_map import ResidualMixer
from agents.evaluation.seeds import VALIDATION_MISSIONS, check_clear, es_train_seed, es_used_seeds
from agents.evaluation.sets import (
    check_validation_missions,
    policy_score,
    policy_scores,
    validation_score,
    validation_scores,
)
from agents.harness.rundir import check_out_dir, sigterm_as_ctrl_c, write_command
from agents.harness.tuning import (
    StorageUnreachable,
    TuneConfig,
    WorkersLost,
    add_study_arguments,
    check_resume,
    default_storage_url,
    enqueue_fixed,
    open_study,
    run_study,
    run_worker,
)
from agents.learned import LearnedPolicy
from agents.loading import (
    ES_RECORD_KEY,
    SELECTOR_ALGO,
    SELECTOR_MODEL_FILE,
    find_run_files,
    load_policy,
    policy_label,
    read_config,
)
from agents.safe_model import SAFE_MODEL_FILE, save_policy_npz
from tether_env import env_scenario
from tether_env.atomic import atomic_write, write_csv_atomic, write_text_atomic

__all__ = ["BOX_HALF_WIDTH", "ESObjective", "ESValidation", "OutputLayer", "check_disjoint", "finetune", "generation_means",
           "main"]

#: Config-record key of a fine-tuned run (skipped when a config is read back; names the policy ``<algo>_es``).
RECORD_KEY = ES_RECORD_KEY
#: Half-width of each parameter's search box around its start, in the layer's weight units: wide
#: enough that CMA-ES never meets it (steps are ~0.01), so the box only maps the search onto [0, 1].
BOX_HALF_WIDTH = 1.0
#: How often (s) a worker that waits for the rest of its generation looks at the study again: a
#: look is one read of the study under its lock, and a generation takes seconds.
POLL_INTERVAL_S = 0.1
#: Generation means a worker validates in one batch (each flies the whole validation set).
VALIDATION_BATCH = 16
#: Optuna's CmaEsSampler keeps its generation and optimizer in trial system attributes with this prefix.
_CMA = "cma:"


class OutputLayer:
    """The last linear layer of an SB3 policy as one flat float64 vector (weights, then bias)."""

    def __init__(self, model: Any):
        policy = model.policy
        if hasattr(policy, "action_net"):  # PPO, A2C
            self.layer = policy.action_net
        elif hasattr(getattr(policy, "actor", None), "mu") and hasattr(policy.actor.mu, "weight"):  # SAC
            self.layer = policy.actor.mu
        else:
            raise ValueError(f"{type(model).__name__}: no linear output layer to fine-tune (PPO, A2C and SAC have one)")

    def get(self) -> np.ndarray:
        w, b = self.layer.weight.detach(), self.layer.bias.detach()
        return np.concatenate([w.cpu().numpy().ravel(), b.cpu().numpy().ravel()]).astype(np.float64)

    def tensors(self, x: np.ndarray) -> tuple[Any, Any]:
        """``(weight, bias)`` of ``x`` as tensors of the layer's shapes and dtype (what :meth:`set` copies in)."""
        import torch

        x = np.asarray(x, dtype=np.float64)
        nw = self.layer.weight.numel()
        if x.shape != (nw + self.layer.bias.numel(),):
            raise ValueError(f"expected {nw + self.layer.bias.numel()} parameters, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("output-layer parameters must be finite")
        return (torch.as_tensor(x[:nw].reshape(self.layer.weight.shape), dtype=self.layer.weight.dtype),
                torch.as_tensor(x[nw:], dtype=self.layer.bias.dtype))

    def set(self, x: np.ndarray) -> None:
        import torch

        w, b = self.tensors(x)
        with torch.no_grad():
            self.layer.weight.copy_(w)
            self.layer.bias.copy_(b)


class _Heads:
    """Several candidates' output layers flown in one batch (:func:`agents.evaluation.rollout.run_policy`
    with ``replicas``): replica ``k``'s rows fly ``xs[k]``.

    Everything but the network is elementwise per row (the action map, the features, the
    observation statistics), so it runs once on the whole batch. The network runs once per
    candidate and part (:meth:`set_parts`) on that candidate's active rows of the part, after its
    weights are copied into the output layer, exactly as a run of that candidate on that part alone
    calls it (a matmul's rounding can depend on its row count, so the rows are not pooled): each
    candidate's episodes are those of its own run, bit for bit.
    """

    def __init__(self, policy: LearnedPolicy, layer: "OutputLayer", xs: Sequence[np.ndarray]):
        self.policy, self.layer = policy, layer
        # Each candidate's weights as the layer's own tensors, converted once as OutputLayer.set converts them.
        self.heads = [layer.tensors(x) for x in xs]
        self.n = None
        self.rows = None
        self.starts = np.zeros(1, dtype=np.int64)

    def set_replicas(self, n: int) -> None:
        self.n = int(n)

    def set_parts(self, starts: np.ndarray) -> None:
        """The offset of each part within a replica (:func:`agents.evaluation.rollout.run_parts`):
        the network runs on each candidate's rows of each part alone, as a run of that part does."""
        self.starts = np.asarray(starts, dtype=np.int64)

    def set_rows(self, idx: np.ndarray) -> None:
        self.rows = np.asarray(idx)

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        if self.n is None or self.rows is None or len(self.rows) != len(observation):
            raise RuntimeError("_Heads flies replicas: run_policy(replicas=...) calls set_replicas and set_rows first")
        pol = self.policy
        full, batch, decoded = pol.network_input(np.asarray(observation, dtype=np.float32))
        net = pol._predictor()
        head = self.rows // self.n
        group = head * len(self.starts) + np.searchsorted(self.starts, self.rows % self.n, side="right") - 1
        action = np.empty((len(full), 1), dtype=np.float32)
        params = self.layer.layer._parameters  # the dict the network reads the layer's tensors from
        saved = params["weight"], params["bias"]
        try:
            for g in np.unique(group):  # each candidate's rows of each part, in the order its own run has them
                sel = np.flatnonzero(group == g)
                params["weight"], params["bias"] = self.heads[int(g) // len(self.starts)]
                sub = batch[sel]
                a = net(sub) if net is not None else pol.model.predict(sub, deterministic=True)[0]
                action[sel] = np.asarray(a, dtype=np.float32).reshape(len(sel), -1)
        finally:
            params["weight"], params["bias"] = saved
        return pol.env_action(full, action, decoded), state


class _Candidate:
    """The loaded policy with swappable output weights, as ``make_policy(family_params)``."""

    def __init__(self, model_dir: Path, residual_finish: float | None = None):
        self.files = find_run_files(model_dir)
        self.cfg = read_config(self.files.config)
        if self.files.model.name == SELECTOR_MODEL_FILE or self.cfg.get("algo") == SELECTOR_ALGO:
            raise ValueError(f"{model_dir} is a gain selector ({SELECTOR_MODEL_FILE}): it has no output layer to "
                             "fine-tune; the ES fine-tunes a PPO, A2C or SAC run")
        if "env_id" not in self.cfg:
            raise ValueError(f"{model_dir}: no config.yaml with an env_id beside the model")
        self.env_id = self.cfg["env_id"]
        if self.cfg.get("residual_base") == "rate_tracking" and self.cfg.get("residual_scale") and \
                self.cfg.get("residual_base_gains") is None:
            # The run dir records the base law's gains it was fine-tuned on.
            from agents.rate_tracking import tuned_law_record

            self.cfg["residual_base_gains"] = tuned_law_record(env_scenario(self.env_id))
        if residual_finish is not None:
            if not self.cfg.get("residual_scale"):
                raise ValueError(f"{model_dir}: residual_finish needs a residual policy (residual_scale in its config)")
            self.cfg["residual_finish"] = ResidualMixer.check_finish(residual_finish)
        self.policy = load_policy(model_dir)
        self.layer = OutputLayer(self.policy.model)

    def __call__(self, fam: Any) -> LearnedPolicy:
        p = self.policy
        return LearnedPolicy(p.model, p.obs_norm, name=p.name, residual=ResidualMixer.from_config(fam, self.cfg),
                             obs_dim=p.obs_dim)

    def score(self, x: np.ndarray, seed: int, n_missions: int, n_paper: int) -> tuple[float, float]:
        self.layer.set(x)
        return policy_score(self, self.env_id, seed, n_missions, n_paper)

    def validate(self, x: np.ndarray, n_missions: int) -> tuple[float, float]:
        self.layer.set(x)
        return validation_score(self, self.env_id, n_missions)

    def heads(self, xs: Sequence[np.ndarray]):
        """``make_policy`` of the candidates ``xs`` flown together (:class:`_Heads`)."""
        return lambda fam: _Heads(self(fam), self.layer, xs)

    def score_batch(self, xs: Sequence[np.ndarray], seed: int, n_missions: int, n_paper: int) -> list[tuple[float, float]]:
        """:meth:`score` of every candidate of ``xs``, flown in one batch (the same numbers)."""
        return policy_scores(self.heads(xs), self.env_id, seed, n_missions, n_paper, len(xs))

    def validate_batch(self, xs: Sequence[np.ndarray], n_missions: int) -> list[tuple[float, float]]:
        """:meth:`validate` of every candidate of ``xs``, flown in one batch (the same numbers)."""
        return validation_scores(self.heads(xs), self.env_id, len(xs), n_missions)


def _write_run(cand: _Candidate, x: np.ndarray, out: Path, record: dict[str, Any]) -> None:
    """The run dir: the observation statistics, config.yaml with the ES record, then policy.npz
    (pickle-free, :mod:`agents.safe_model`), each atomically. The policy goes first out and last in,
    so a run killed while it is written leaves no model to load with another run's config or
    statistics (the same command writes it again)."""
    import yaml

    cand.layer.set(x)
    out.mkdir(parents=True, exist_ok=True)
    (out / SAFE_MODEL_FILE).unlink(missing_ok=True)
    (out / "model.zip").unlink(missing_ok=True)  # an older run's zip would load (with --trust) in place of it
    if cand.files.vecnormalize is not None:
        atomic_write(out / cand.files.vecnormalize.name, lambda tmp: shutil.copyfile(cand.files.vecnormalize, tmp))
    cfg = dict(cand.cfg)
    cfg.pop("es_finetune", None)  # the stage that made this run, not one for it to run
    cfg[RECORD_KEY] = record
    write_text_atomic(out / "config.yaml", yaml.safe_dump(cfg, sort_keys=False))
    atomic_write(out / SAFE_MODEL_FILE, lambda tmp: save_policy_npz(cand.policy.model, tmp, cand.cfg.get("algo")))


def base_law_validation(model_dir: str | Path) -> tuple[str, float] | None:
    """(name, validation score) of the base law of a residual policy, or None for a plain policy."""
    from agents.action_map import base_law

    cfg = read_config(find_run_files(model_dir).config)
    name = cfg.get("residual_base") if cfg.get("residual_scale") else None
    if name is None:
        return None
    return name, validation_score(lambda fam: base_law(name, fam, cfg.get("residual_base_gains")), cfg["env_id"])[0]


def plot_validation_curves(curves: dict[int, tuple[np.ndarray, np.ndarray]], path: Path, xlabel: str,
                           reference: tuple[str, float] | None = None) -> bool:
    """Validation score against ``curves[seed] = (x, score)``, one line per seed, with the seed band
    and (``reference``) a law's score; False when matplotlib is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for s, (g, v) in curves.items():
        ax.plot(g, v, lw=1, label=f"seed {s}")
    n = min(len(g) for g, _ in curves.values())
    if len(curves) > 1 and n > 1:
        vs = np.array([v[:n] for _, v in curves.values()])
        g0 = next(iter(curves.values()))[0][:n]
        ax.fill_between(g0, vs.min(0), vs.max(0), alpha=0.2, label="seed range")
    if reference is not None:
        ax.axhline(reference[1], color="k", ls="--", lw=1, label=f"{reference[0]} law ({reference[1]:.1f})")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("validation score [min]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    plt.close(fig)
    return True


def plot_curves(outs: dict[int, Path], path: Path, reference: tuple[str, float] | None = None) -> bool:
    """Validation score of the CMA mean per generation, one line per seed, with the seed band and
    (``reference``) the base law's score."""
    curves = {}
    for s, o in outs.items():
        rows = list(csv.DictReader(io.StringIO((o / "es_log.csv").read_text())))
        curves[s] = (np.array([int(r["generation"]) + 1 for r in rows]), np.array([float(r["validation_score"]) for r in rows]))
    return plot_validation_curves(curves, path, "CMA generation (0: the starting weights)", reference)


def check_disjoint(seed: int, generations: int, n_missions: int, n_paper_starts: int, cfg: dict[str, Any]) -> None:
    """ValueError naming the first generation whose training episodes would reuse a reserved seed."""
    for g in range(generations):
        check_clear(es_used_seeds(seed, g, n_missions, n_paper_starts), cfg, f"ES seed {seed}, generation {g}",
                    "; use fewer missions, generations or another seed")


def _names(n: int) -> list[str]:
    """The study's parameter names of an ``n``-parameter layer (sorted as they are indexed)."""
    return [f"w{i:04d}" for i in range(n)]


class ESObjective:
    """One CMA-ES candidate: the output layer's parameters as the trial's, scored by
    :func:`agents.evaluation.sets.policy_score` on its generation's training episodes (min, lower is
    better). Picklable (the policy loads once per worker process); ends the study after
    ``generations`` generations (:meth:`study_done`)."""

    def __init__(self, model_dir: str, x_start: Sequence[float], seed: int, generations: int, n_missions: int,
                 n_paper_starts: int, residual_finish: float | None = None, n_val: int = VALIDATION_MISSIONS,
                 verbose: bool = True):
        self.model_dir, self.x_start, self.seed, self.generations = str(model_dir), [float(v) for v in x_start], seed, generations
        self.n_missions, self.n_paper_starts, self.residual_finish, self.n_val = n_missions, n_paper_starts, residual_finish, n_val
        self.verbose = verbose
        self._cand: _Candidate | None = None
        self._gens: dict[int, int | None] = {}  # trial id -> CMA-ES generation, of the trials this process asked

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_cand": None, "_gens": {}}

    def candidate(self) -> "_Candidate":
        if self._cand is None:
            import torch

            torch.set_num_threads(1)  # results must not depend on the machine's cores
            self._cand = _Candidate(Path(self.model_dir), self.residual_finish)
        return self._cand

    def params(self, trial: Any) -> np.ndarray:
        return np.array([trial.suggest_float(n, x - BOX_HALF_WIDTH, x + BOX_HALF_WIDTH)
                         for n, x in zip(_names(len(self.x_start)), self.x_start)])

    def __call__(self, trial: Any) -> float:
        """One trial alone: :meth:`evaluate_batch` of it (a trial past the run is pruned)."""
        import optuna

        (value,) = self.evaluate_batch([trial])
        if value is None:
            raise optuna.TrialPruned(f"trial {trial.number} is past the run's {self.generations} generations")
        return value

    #: Candidates a worker flies in one batch (:meth:`evaluate_batch`; set by :func:`finetune`:
    #: popsize / workers, so that the workers together ask one generation).
    batch_size = 1

    def _generation(self, trial: Any) -> int | None:
        if trial._trial_id in self._gens:
            return self._gens[trial._trial_id]
        # Optuna samples a trial's relative parameters (and writes its generation) at its first
        # suggest; the other suggests (a storage write each) wait for evaluate_batch, outside the lock.
        name, x = _names(1)[0], self.x_start[0]
        trial.suggest_float(name, x - BOX_HALF_WIDTH, x + BOX_HALF_WIDTH)
        attrs = trial.storage.get_trial_system_attrs(trial._trial_id)
        gen = attrs.get(_CMA + "generation")
        if gen is None and "fixed_params" not in attrs:
            raise ValueError(f"trial {trial.number} was not sampled by CMA-ES (the start must finish first)")
        self._gens[trial._trial_id] = gen
        return gen

    #: Candidates per generation (set by :func:`finetune`); 0: no limit on asks (the sampler's own).
    popsize = 0

    @staticmethod
    def _asked(trials: Sequence[Any]) -> tuple[int | None, int, int]:
        """(the latest generation, its trials asked, its trials complete) among the running and
        complete ones of the study's ``trials``."""
        from optuna.trial import TrialState

        rows = [(t.system_attrs.get(_CMA + "generation"), t.state)
                for t in trials if t.state in (TrialState.RUNNING, TrialState.COMPLETE)]
        gens = [g for g, _ in rows if g is not None]
        if not gens:
            return None, 0, 0
        g = max(gens)
        return g, sum(1 for x, _ in rows if x == g), sum(1 for x, st in rows if x == g and st == TrialState.COMPLETE)

    def ready(self, study: Any, trials: Sequence[Any]) -> bool:
        """False while the latest generation has all its candidates asked but not all finished: a
        candidate asked now would be a surplus of that generation (the workers wait instead).
        ``trials``: the study's, read under the lock."""
        if not self.popsize or self.batch_size >= self.popsize:
            return True  # one worker asks each generation whole: nothing of it runs elsewhere
        g, asked, complete = self._asked(trials)
        return g is None or asked < self.popsize or complete >= self.popsize

    def batch_ends(self, batch: Sequence[Any], before: Sequence[Any]) -> bool:
        """No more asks in this batch after the start (trial 0: CMA-ES reads its search space from
        it), nor once the last trial's generation has all its candidates. ``batch``: the trials
        asked so far in this batch, ``before``: the study's trials before its first ask (under
        the lock nobody else asks meanwhile)."""
        gen = self._generation(batch[-1])
        if gen is None:
            return True
        if not self.popsize or self.batch_size >= self.popsize:
            return False  # one worker: its batch of popsize is the generation
        g, asked, _ = self._asked(before)
        asked = (asked if g == gen else 0) + sum(1 for t in batch if self._generation(t) == gen)
        return asked >= self.popsize

    def evaluate_batch(self, trials: Sequence[Any]) -> list[float | None]:
        """The values of ``trials`` (None: past the run, pruned), each scored as :meth:`__call__`
        scores it, the candidates of one generation flown in one batch (:meth:`_Candidate.score_batch`)."""
        gens = [self._generation(t) for t in trials]
        xs = [self.params(t) for t in trials]
        values: list[float | None] = [None] * len(trials)
        todo: dict[int, list[int]] = {}
        for i, g in enumerate(gens):
            g = -1 if g is None else int(g)
            if g < self.generations:
                todo.setdefault(max(g, 0), []).append(i)  # the start flies generation 0's episodes
        for g, idx in todo.items():
            res = self.candidate().score_batch([xs[i] for i in idx], es_train_seed(self.seed, g), self.n_missions,
                                               self.n_paper_starts)
            for i, (f, succ) in zip(idx, res):
                gen = -1 if gens[i] is None else int(gens[i])
                trials[i].set_user_attr("generation", gen)
                trials[i].set_user_attr("success_rate", succ)
                values[i] = f
                if self.verbose:
                    print(f"[es] seed {self.seed} gen {gen} trial {trials[i].number}: train {f:.2f} min ({succ:.3f})",
                          flush=True)
        return values

    def study_done(self, study: Any, trials: Sequence[Any]) -> bool:
        """True once CMA-ES has made its last generation's update (the next ask is past the run).
        ``trials``: the study's, read under the lock."""
        return any(t.system_attrs.get(_CMA + "generation", -1) >= self.generations for t in trials)


class ESValidation(ESObjective):
    """The validation score of one generation's mean (an enqueued trial: ``generation`` and the parameters)."""

    def __call__(self, trial: Any) -> float:
        return self.evaluate_batch([trial])[0]

    study_done = None  # the enqueued trials end the study
    batch_ends = None
    ready = None

    def evaluate_batch(self, trials: Sequence[Any]) -> list[float | None]:
        """The validation scores of ``trials``' means, flown in one batch (:meth:`_Candidate.validate_batch`)."""
        gens = [t.suggest_int("generation", -1, 10**6) for t in trials]
        res = self.candidate().validate_batch([self.params(t) for t in trials], self.n_val)
        for t, g, (val, succ) in zip(trials, gens, res):
            t.set_user_attr("success_rate", succ)
            if self.verbose:
                print(f"[es] seed {self.seed} gen {g}: the mean validates at {val:.2f} min ({succ:.3f})", flush=True)
        return [v for v, _ in res]


def generation_means(study: Any, x_start: np.ndarray) -> dict[int, tuple[np.ndarray, float]]:
    """``{g: (mean, sigma)}``: CMA-ES's mean and step size after generation ``g``'s update, in the
    layer's units, read from the optimizer that Optuna's sampler stores with the trial that asked next."""
    lo, width = np.asarray(x_start) - BOX_HALF_WIDTH, 2.0 * BOX_HALF_WIDTH
    out: dict[int, tuple[np.ndarray, float]] = {}
    for t in study.get_trials(deepcopy=False):
        keys = sorted((k for k in t.system_attrs if k.startswith(_CMA + "optimizer:")), key=lambda k: int(k.rsplit(":", 1)[1]))
        if keys:
            opt = pickle.loads(bytes.fromhex("".join(t.system_attrs[k] for k in keys)))  # noqa: S301 - the study's own
            out[int(opt.generation) - 1] = (lo + np.asarray(opt.mean) * width, float(opt._sigma) * width)
    return out


def finetune(model_dir: str | Path, out: str | Path, seed: int = 0, generations: int = 20, popsize: int = 12,
             sigma0: float = 0.02, n_missions: int = 40, n_paper_starts: int = 8, evaluate: bool = True,
             validation_missions: int | None = None, residual_finish: float | None = None, workers: int = 1,
             storage: str | None = None, study_name: str | None = None, heartbeat_interval_s: int = 30,
             log=print, verbose: bool = True) -> dict[str, Any]:
    """CMA-ES on the output layer of the policy saved in ``model_dir``; writes the run dir ``out``.

    Args:
        model_dir: a run dir, checkpoint dir or ``.zip`` with ``config.yaml`` beside it.
        seed: the ES seed: CMA-ES's sampler and the training episodes (:func:`agents.evaluation.seeds.es_train_seed`).
        generations: CMA-ES generations in all (the same call again continues up to this number).
        popsize: candidates per generation.
        sigma0: initial step size, in the units of the layer's weights.
        n_missions, n_paper_starts: training episodes per generation.
        evaluate: run the comparison (``train.py --evaluate``'s) on the kept weights at the end.
        validation_missions: missions of the validation set that picks the kept weights
            (:func:`agents.evaluation.sets.validation_score`; default its 64).
        residual_finish: set the policy's ``residual_finish`` (:class:`agents.action_map.ResidualMixer`)
            for the whole run and the saved run dir; None keeps the saved config's.
        workers, storage, study_name, heartbeat_interval_s: the study's (:class:`agents.harness.tuning.TuneConfig`;
            default storage: ``study.db`` in ``out``).
        log: where the run's own lines go; verbose: print a line per trial (from every worker).

    Returns ``{"best_generation", "validation_score", "validation_success", "wall_time_s", ...}``.
    Raises KeyboardInterrupt after SIGINT/SIGTERM (the studies keep what finished; the same call resumes).
    """
    for name, v, lo in (("generations", generations, 0), ("popsize", popsize, 4), ("n_missions", n_missions, 0),
                        ("n_paper_starts", n_paper_starts, 0), ("seed", seed, 0)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    if n_missions + n_paper_starts < 1:
        raise ValueError("n_missions + n_paper_starts must be >= 1")
    if n_missions > 500 or n_paper_starts > 500 or generations > 100:
        raise ValueError(f"at most 500 missions, 500 paper starts and 100 generations (the seed blocks of "
                         f"es_train_seed), got {n_missions}, {n_paper_starts}, {generations}")
    if not (isinstance(sigma0, (int, float)) and math.isfinite(sigma0) and 0 < sigma0 < BOX_HALF_WIDTH):
        raise ValueError(f"sigma0 must be a number in (0, {BOX_HALF_WIDTH}), got {sigma0!r}")
    n_val = VALIDATION_MISSIONS if validation_missions is None else validation_missions
    check_validation_missions(n_val)
    out = Path(out)
    cand = _Candidate(Path(model_dir), residual_finish)
    check_disjoint(seed, generations, n_missions, n_paper_starts, cand.cfg)
    x_start = cand.layer.get()
    out.mkdir(parents=True, exist_ok=True)
    name = study_name or f"es_seed{seed}"
    settings = {"model": str(model_dir), "seed": seed, "popsize": popsize, "sigma0": sigma0, "n_missions": n_missions,
                "n_paper_starts": n_paper_starts, "residual_finish": cand.cfg.get("residual_finish"),
                "validation_missions": n_val, "parameters": int(x_start.size)}
    url = storage or default_storage_url(out)
    kw = dict(storage_url=url, workers=workers, heartbeat_interval_s=heartbeat_interval_s, seed=seed, pruner="none",
              n_evaluations=1, poll_interval_s=POLL_INTERVAL_S)
    search = TuneConfig(study_name=name, n_trials=1 + (generations + 1) * (popsize + workers), sampler="cmaes",
                        sampler_options={"x0": dict(zip(_names(x_start.size), x_start.tolist())),
                                         "sigma0": sigma0 / (2.0 * BOX_HALF_WIDTH), "popsize": popsize}, **kw)
    objective = ESObjective(str(model_dir), x_start, seed, generations, n_missions, n_paper_starts,
                            cand.cfg.get("residual_finish"), n_val, verbose)
    objective.batch_size = -(-popsize // workers)  # the workers together ask one generation
    objective.popsize = popsize
    t0 = time.perf_counter()
    study = open_study(search)
    check_resume(study, settings)
    if not study.trials:
        enqueue_fixed(study, [dict(zip(_names(x_start.size), x_start.tolist()))])
    interrupted = False
    try:
        # The start first: CMA-ES's search space is read from a finished trial.
        interrupted = run_worker(TuneConfig(**{**search.__dict__, "n_trials": 1, "workers": 1}), objective).interrupted
        if not interrupted and generations:
            study, reports = run_study(search, objective)
            interrupted = any(r.interrupted for r in reports)
        means = {-1: (x_start, sigma0), **{g: m for g, m in generation_means(study, x_start).items() if g < generations}}
        val_cfg = TuneConfig(study_name=f"{name}-validation", n_trials=len(means), sampler="random", enqueued_only=True, **kw)
        val_study = open_study(val_cfg)
        if not interrupted:
            enqueue_fixed(val_study, [{"generation": g, **dict(zip(_names(x_start.size), m[0].tolist()))}
                                      for g, m in sorted(means.items())])
            validation = ESValidation(str(model_dir), x_start, seed, generations, n_missions, n_paper_starts,
                                      cand.cfg.get("residual_finish"), n_val, verbose)
            validation.batch_size = min(VALIDATION_BATCH, -(-len(means) // workers))
            val_study, reports = run_study(val_cfg, validation)
            interrupted = any(r.interrupted for r in reports)
    finally:
        study.set_user_attr("wall_time_s", float(study.user_attrs.get("wall_time_s", 0.0)) + time.perf_counter() - t0)
    if interrupted:
        log(f"[es] interrupted: {out} keeps the finished trials; the same command resumes")
        raise KeyboardInterrupt
    return _finish(cand, study, val_study, means, out, model_dir, settings, generations, evaluate, log)


def _finish(cand: "_Candidate", study: Any, val_study: Any, means: dict, out: Path, model_dir: str | Path,
            settings: dict[str, Any], generations: int, evaluate: bool, log) -> dict[str, Any]:
    """Pick the best-validated mean, write the run dir, es_log.csv, train_summary.json and the comparison."""
    from optuna.trial import TrialState

    vals = {t.params["generation"]: (float(t.value), float(t.user_attrs["success_rate"]))
            for t in val_study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))}
    missing = sorted(set(means) - set(vals))
    if missing:
        raise RuntimeError(f"validation of generation(s) {missing} did not finish; run the same command again")
    best_gen = min(sorted(vals), key=lambda g: vals[g][0])  # ties: the earliest (the start first)
    train = {}
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        train.setdefault(int(t.user_attrs["generation"]), []).append(float(t.value))
    rows = [{"generation": g, "train_best": min(train.get(g, [math.nan])), "train_median": float(np.median(train.get(g, [math.nan]))),
             "validation_score": vals[g][0], "validation_success": vals[g][1], "sigma": means[g][1]} for g in sorted(means)]
    write_csv_atomic(out / "es_log.csv", rows)
    best_val, best_succ = vals[best_gen]
    record = {"from": str(model_dir), "seed": settings["seed"], "generations": generations, "popsize": settings["popsize"],
              "sigma0": settings["sigma0"], "n_missions": settings["n_missions"], "n_paper_starts": settings["n_paper_starts"],
              "train_seed": es_train_seed(settings["seed"], 0), "best_generation": best_gen, "validation_score": best_val,
              "validation_success": best_succ, "validation_missions": settings["validation_missions"],
              "parameters": settings["parameters"], "residual_finish": settings["residual_finish"],
              "engine": "optuna CmaEsSampler", "study": study.study_name,
              **({"previous": cand.cfg[RECORD_KEY]} if cand.cfg.get(RECORD_KEY) else {})}
    _write_run(cand, means[best_gen][0], out, record)
    wall = float(study.user_attrs.get("wall_time_s", 0.0))
    summary = {"best_generation": best_gen, "validation_score": best_val, "validation_success": best_succ,
               "validation_missions": settings["validation_missions"], "wall_time_s": wall, "generations": generations,
               "seed": settings["seed"], "from": str(model_dir)}
    write_text_atomic(out / "train_summary.json", json.dumps(summary, indent=2) + "\n")
    log(f"[es] seed {settings['seed']}: kept generation {best_gen}, validation {best_val:.2f} min ({best_succ:.3f}); "
        f"the start {vals[-1][0]:.2f}")
    if evaluate:
        from agents.harness.config import RunConfig
        from agents.harness.experiment import Experiment

        cfg = RunConfig.from_dict(read_config(out / "config.yaml"))
        pol = load_policy(out, algo=cfg.algo, env_id=cfg.env_id, env_kwargs=cfg.eval_env_kwargs)
        Experiment(cfg, out).evaluate(pol)
    return summary


def main(argv: Sequence[str] | None = None, prog: str = "python -m agents.harness.es") -> int:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="run dir / checkpoint / .zip to start from; '{seed}' is replaced by each seed")
    ap.add_argument("--out", required=True, type=Path, help="output dir (seed<s>/ per seed when several seeds)")
    ap.add_argument("--seed", type=int, nargs="+", default=[0])
    ap.add_argument("--generations", type=int, default=20, help="CMA-ES generations in all (default 20); the same command "
                    "with more continues the run")
    ap.add_argument("--popsize", type=int, default=12)
    ap.add_argument("--sigma0", type=float, default=0.02)
    ap.add_argument("--missions", type=int, default=40, help="training missions per generation")
    ap.add_argument("--paper-starts", type=int, default=8, help="randomized paper starts per generation")
    ap.add_argument("--validation-missions", type=int, default=None,
                    help="missions of the validation set that picks the kept weights (default 64, at most 500)")
    ap.add_argument("--residual-finish", type=float, default=None,
                    help="the base law flies alone once l is within this length ratio (>= 1) of lm; "
                         "with --generations 0 this only validates and writes the start with it")
    ap.add_argument("--no-evaluate", action="store_true", help="skip the comparison at the end")
    add_study_arguments(ap)
    args = ap.parse_args(argv)
    if len(set(args.seed)) != len(args.seed) or min(args.seed) < 0:
        ap.error(f"--seed: distinct integers >= 0, got {args.seed}")
    if args.storage is not None and args.study_name is not None and len(args.seed) > 1:
        ap.error("--study-name names one study; with several --seed the names are es_seed<s>")
    try:
        for o in [args.out] + ([args.out / f"seed{s}" for s in args.seed] if len(args.seed) > 1 else []):
            check_out_dir(o)
    except ValueError as e:
        ap.error(str(e))
    import optuna
    import torch

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    torch.set_num_threads(1)
    outs = {s: (args.out / f"seed{s}" if len(args.seed) > 1 else args.out) for s in args.seed}
    results = {}
    for s, o in outs.items():
        model = args.model.replace("{seed}", str(s))
        try:
            with sigterm_as_ctrl_c():  # kill ends the run as Ctrl-C does
                finetune(model, o, seed=s, generations=args.generations, popsize=args.popsize, sigma0=args.sigma0,
                         n_missions=args.missions, n_paper_starts=args.paper_starts, evaluate=not args.no_evaluate,
                         validation_missions=args.validation_missions, residual_finish=args.residual_finish,
                         workers=args.workers, storage=args.storage, study_name=args.study_name,
                         heartbeat_interval_s=args.heartbeat_interval)
        except (ValueError, FileNotFoundError, StorageUnreachable) as e:
            ap.error(str(e))
        except WorkersLost as e:
            print(f"{prog}: {e}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            return 130
        write_command(o)
        if not args.no_evaluate:
            from agents.harness.multiseed import run_result

            saved = read_config(o / "config.yaml")
            results[s] = run_result(o, policy_label(saved, saved["algo"]))
    if len(outs) > 1:
        ref = base_law_validation(args.model.replace("{seed}", str(args.seed[0])))
        if ref is not None:
            print(f"[es] the base law ({ref[0]}) validates at {ref[1]:.2f} min")
        plot_curves(outs, args.out / "es_curve_seeds.png", ref)
        if results:
            from agents.harness.multiseed import write_summary

            write_summary(results, args.out, title="ES fine-tuning across seeds")
    return 0


if __name__ == "__main__":
    sys.exit(main())
