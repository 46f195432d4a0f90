"""Training callbacks: the episode log, periodic checkpoints and the progress bar."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

from stable_baselines3.common.callbacks import BaseCallback

from agents.harness.rundir import save_checkpoint

__all__ = ["Checkpoint", "EpisodeLog", "Progress", "expected_final_timesteps"]


class EpisodeLog(BaseCallback):
    """Appends every finished training episode to ``episodes.csv`` (timesteps, return, length, success)."""

    def __init__(self, out: Path, on_start: Callable[[int], None] | None = None):
        super().__init__()
        self.path = Path(out) / "episodes.csv"
        self.on_start = on_start
        self.f = None

    def _on_training_start(self) -> None:
        new = not self.path.exists()
        self.f = open(self.path, "a")
        if new:
            self.f.write("timesteps,return,length,success\n")
            self.f.flush()
        if self.on_start is not None:
            self.on_start(self.model.num_timesteps)

    def _on_step(self) -> bool:
        wrote = False
        for info in self.locals.get("infos", []):
            ep = info.get("episode")
            if ep is not None:
                self.f.write(f"{self.num_timesteps},{ep['r']:.6g},{ep['l']},{int(bool(info.get('is_success', False)))}\n")
                wrote = True
        if wrote:  # a line per finished episode survives a kill; no flush on the other steps
            self.f.flush()
        return True

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        if self.f is not None:
            self.f.close()
            self.f = None


class Checkpoint(BaseCallback):
    """Every ``freq`` timesteps: ``checkpoint/`` (model, statistics, buffer, step.txt) as one unit."""

    def __init__(self, out: Path, freq: int, with_buffer: bool):
        super().__init__()
        self.out, self.freq, self.with_buffer = Path(out), int(freq), with_buffer
        self.last = 0

    def _on_training_start(self) -> None:
        self.last = self.num_timesteps

    def _on_step(self) -> bool:
        if self.num_timesteps - self.last >= self.freq:
            self.last = self.num_timesteps
            save_checkpoint(self.model, self.model.get_env(), self.out, self.with_buffer, self.num_timesteps)
        return True


def expected_final_timesteps(model, total: int) -> int:
    """The ``num_timesteps`` SB3's ``learn`` will stop at for ``total`` new ones from ``model.num_timesteps``.

    On-policy algorithms collect whole rollouts of ``n_steps * n_envs``; off-policy ones whole
    ``train_freq`` chunks of ``n_envs`` (steps), so the run can end a little past ``total``. For
    ``train_freq`` in episodes the end is not known in advance: ``total`` is returned.
    """
    n_envs = model.n_envs
    if hasattr(model, "n_steps") and hasattr(model, "rollout_buffer"):
        chunk = model.n_steps * n_envs
    else:
        tf = getattr(model, "train_freq", None)
        unit = getattr(getattr(tf, "unit", None), "value", "step")
        if unit != "step":
            return total
        chunk = int(getattr(tf, "frequency", 1)) * n_envs
    return int(math.ceil(total / chunk) * chunk) if total > 0 else 0


class Progress(BaseCallback):
    """A tqdm bar over the timesteps this ``learn`` call will run (never past its total)."""

    def __init__(self, timesteps: int):
        super().__init__()
        self.timesteps = int(timesteps)
        self.bar = None

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.n0 = self.num_timesteps
        total = expected_final_timesteps(self.model, self.timesteps)
        self.bar = tqdm(total=total, initial=0, unit="step", dynamic_ncols=True, desc="train")

    def _update(self) -> None:
        done = self.num_timesteps - self.n0
        if done > self.bar.total:  # an episode-unit train_freq can run past the estimate
            self.bar.total = done
        self.bar.n = done

    def _on_step(self) -> bool:
        self._update()
        if self.n_calls % 50 == 0:
            self.bar.refresh()
        return True

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        if self.bar is not None:
            self._update()
            self.bar.close()
            self.bar = None


class BestOnValidation(BaseCallback):
    """Score the deterministic policy on the validation set every ``freq`` steps (and before the
    first update), keep the weights and observation statistics of the best score, and put them
    back when training ends: the saved model is the best-validated one, as rl-zoo's EvalCallback
    keeps its best model. The validation seeds are training seeds (see
    :func:`agents.evaluation.sets.validation_score`), never the comparison's.

    Args:
        score: ``() -> (score, success_rate)`` of the current policy (lower is better).
        venv: the training VecEnv (its VecNormalize statistics are snapshotted), or None.
        freq: timesteps between validations.
        log: a one-line logger.
    """

    def __init__(self, score, venv, freq: int, log=print):
        super().__init__()
        self.score_fn, self.venv, self.freq, self.log = score, venv, int(freq), log
        self.history: list[tuple[int, float, float]] = []
        self.best: tuple[float, int] | None = None
        self._snap = None
        self._last = None

    def _validate(self) -> None:
        import copy

        from agents.obs_stats import ObsNormalizer

        step = int(self.model.num_timesteps)
        val, succ = self.score_fn()
        self.history.append((step, float(val), float(succ)))
        if self.best is None or val < self.best[0]:
            self.best = (float(val), step)
            norm = ObsNormalizer.from_vecnormalize(self.venv) if hasattr(self.venv, "obs_rms") else None
            self._snap = (copy.deepcopy(self.model.policy.state_dict()), norm)
        self.log(f"validation at step {step}: score {val:.2f} min, success {succ:.2f} "
                 f"(best {self.best[0]:.2f} at step {self.best[1]})")
        self._last = step

    def _on_training_start(self) -> None:
        self._validate()

    def _on_step(self) -> bool:
        if self.model.num_timesteps - self._last >= self.freq:
            self._validate()
        return True

    def restore_best(self) -> dict:
        """Validate the final weights, load the best ones; returns the record for train_summary.json."""
        if self._last is not None and self._last != self.model.num_timesteps:
            self._validate()
        if self._snap is None:
            return {}
        state, norm = self._snap
        self.model.policy.load_state_dict(state)
        if norm is not None:
            norm.apply_to(self.venv)
        return {"best_step": self.best[1], "best_score_min": round(self.best[0], 3),
                "history": [[s, round(v, 3), round(r, 3)] for s, v, r in self.history]}


class StopOnSignal(BaseCallback):
    """SIGINT and SIGTERM during ``learn()`` stop training at the next step (this callback returns
    False), so the run saves and evaluates what was trained. The signal does not raise in the middle
    of whatever code is running: numpy can turn an exception raised inside its own code into another
    error (a TypeError from ``np.unique``, seen in CI). A second signal raises KeyboardInterrupt."""

    def __init__(self):
        super().__init__()
        self.signum: int | None = None

    def handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def install(self) -> dict:
        """Install the handler for SIGINT and SIGTERM (main thread only); returns the old handlers."""
        import signal

        return {s: signal.signal(s, self.handle) for s in (signal.SIGINT, signal.SIGTERM)}

    def _on_step(self) -> bool:
        return self.signum is None
