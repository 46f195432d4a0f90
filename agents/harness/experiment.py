"""One run: set up the envs and the model, learn, save, resume, evaluate (rl-zoo's ExperimentManager role).

    exp = Experiment(cfg, out_dir)          # cfg: agents.harness.config.RunConfig
    summary = exp.train()                   # learn + save (SIGINT/SIGTERM/crash: save first)
    comparison = exp.evaluate()             # comparison.json/.md + figures

``Experiment(cfg, out, resume_from=find_run_files(run))`` continues a saved run (the step count,
the replay buffer and the observation statistics carry over; ``resume_changes`` are applied).
"""

from __future__ import annotations

import inspect
import json
import signal
import sys
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from agents.action_map import ResidualMixer
from agents.harness.config import RunConfig, UsageError, resume_changes, torch_policy_kwargs
from agents.harness.report import build_comparison, verdict_lines, write_comparison
from agents.harness.rundir import in_main_thread, save_run, write_command, write_text
from agents.learned import LearnedPolicy
from agents.loading import RunFiles, algo_class, load_model, refuse_legacy_pickle
from agents.obs_stats import ObsNormalizer
from tether_env import env_scenario
from tether_env.envs.core import make_params

__all__ = ["Experiment", "make_training_vec_env"]


def make_training_vec_env(env_id: str, n_envs: int, seed: int | None, env_kwargs: Mapping[str, Any]):
    """``tether_env.sb3.make_vec_env`` (the batched SB3 VecEnv); its import errors surface."""
    from tether_env.sb3 import make_vec_env

    kw = dict(env_kwargs)
    param = inspect.signature(make_vec_env).parameters.get("env_kwargs")
    if param is not None and param.kind is not inspect.Parameter.VAR_KEYWORD:  # SB3-style env_kwargs=
        return make_vec_env(env_id, n_envs, seed=seed, env_kwargs=kw)
    return make_vec_env(env_id, n_envs, seed=seed, **kw)


def _log(msg: str) -> None:
    print(f"[train.py] {msg}", flush=True)


class Experiment:
    """A training/evaluation run of ``cfg`` writing into ``out``.

    Args:
        cfg: the run's configuration.
        out: the run directory (created).
        resume_from: a saved run to continue (its files); ``cfg`` must only change what a resumed
            model can take (:func:`agents.harness.config.resume_changes`).
        saved_cfg: the resumed run's saved config (default: read from ``resume_from.config``).
    """

    def __init__(self, cfg: RunConfig, out: Path | str, resume_from: RunFiles | None = None,
                 saved_cfg: RunConfig | None = None):
        self.cfg = cfg
        self.out = Path(out)
        self.resume_from = resume_from
        self.resume_kwargs: dict[str, Any] = {}
        if resume_from is not None:
            try:
                refuse_legacy_pickle(resume_from)
            except ValueError as e:
                raise UsageError(f"--resume: {e}") from None
            if saved_cfg is None and resume_from.config is not None:
                saved_cfg = RunConfig.from_yaml(resume_from.config)
            if saved_cfg is not None:
                self.resume_kwargs = resume_changes(saved_cfg, cfg)
                if saved_cfg.normalize and resume_from.vecnormalize is None:
                    raise UsageError(f"--resume {resume_from.model}: the run normalizes observations but "
                                     f"{resume_from.model.parent} has no vecnormalize.npz")
        self.model = None
        self.venv = None
        self.backend = ""
        self.summary: dict[str, Any] = {}

    # -- setup ---------------------------------------------------------------------------------
    def mixer(self, env_kwargs: Mapping[str, Any]) -> ResidualMixer | None:
        """The policy's action map for an env with ``env_kwargs``."""
        kw = {k: v for k, v in env_kwargs.items() if k != "render_mode"}
        return ResidualMixer.from_config(make_params(env_scenario(self.cfg.env_id), **kw), self.cfg.action_map.as_flat())

    def setup(self) -> None:
        """Make the training VecEnv (action map, VecNormalize) and the model (new or resumed)."""
        import torch
        from stable_baselines3.common.vec_env import VecNormalize

        cfg = self.cfg
        torch.set_num_threads(cfg.torch_threads)
        venv = make_training_vec_env(cfg.env_id, cfg.n_envs, cfg.seed, cfg.env_kwargs)
        self.backend = type(venv).__module__ + "." + type(venv).__name__
        self.obs_dim = int(venv.observation_space.shape[0])
        mixer = self.mixer(cfg.env_kwargs)
        if mixer is not None:
            from agents.harness.wrappers import ResidualVecEnv

            venv = ResidualVecEnv(venv, mixer)
        files = self.resume_from
        if cfg.normalize:
            nkw = dict(cfg.normalize) if isinstance(cfg.normalize, dict) else {}
            nkw.setdefault("gamma", cfg.hyperparams.get("gamma", 0.99))
            venv = VecNormalize(venv, **nkw)
            if files is not None and files.vecnormalize is not None:
                try:
                    ObsNormalizer.load(files.vecnormalize).apply_to(venv)
                except ValueError as e:
                    venv.close()
                    raise UsageError(f"--resume: {e}") from None
                venv.training = True
        self.venv = venv
        tb = cfg.tensorboard_log
        if files is not None:
            try:
                self.model = load_model(files.model, cfg.algo, env=venv, device=cfg.device, tensorboard_log=tb,
                                        verbose=cfg.verbose, **self.resume_kwargs)
            except ValueError as e:
                venv.close()
                raise UsageError(f"--resume: {e}") from None
            if cfg.off_policy and files.replay_buffer is not None:
                self.model.load_replay_buffer(str(files.replay_buffer))
            _log(f"resuming {files.model} at step {self.model.num_timesteps}"
                 + (f" with {self.resume_kwargs}" if self.resume_kwargs else ""))
        else:
            hp = dict(cfg.hyperparams)
            if "policy_kwargs" in hp:
                hp["policy_kwargs"] = torch_policy_kwargs(hp["policy_kwargs"])
            if cfg.action_noise_std:
                from stable_baselines3.common.noise import NormalActionNoise

                hp["action_noise"] = NormalActionNoise(np.zeros(1), cfg.action_noise_std * np.ones(1))
            try:
                self.model = algo_class(cfg.algo)(cfg.policy, venv, seed=cfg.seed, device=cfg.device,
                                                  tensorboard_log=tb, verbose=cfg.verbose, **hp)
            except (ValueError, AssertionError, TypeError) as e:
                venv.close()
                raise UsageError(f"{cfg.algo} rejects these hyperparameters: {e}") from None

    # -- train ---------------------------------------------------------------------------------
    def write_config(self) -> None:
        d = self.cfg.to_dict()
        d["obs_dim"] = getattr(self, "obs_dim", None)
        d["vec_env"] = self.backend
        if self.resume_from is not None:
            d["resumed_from"] = str(self.resume_from.model)
        import yaml

        write_text(self.out / "config.yaml", yaml.safe_dump(d, sort_keys=False))

    def callbacks(self) -> list:
        from agents.harness.callbacks import Checkpoint, EpisodeLog, Progress

        cbs = [EpisodeLog(self.out, on_start=lambda n: _log(f"training started at step {n}")),
               Checkpoint(self.out, self.cfg.checkpoint_freq, self.cfg.off_policy)]
        if self.cfg.progress:
            cbs.append(Progress(self.cfg.timesteps))
        return cbs

    def train(self, extra_callbacks: list | None = None) -> dict[str, Any]:
        """Learn ``cfg.timesteps`` (more) steps and save; returns the train summary.

        SIGINT and SIGTERM stop learning and the model is saved (then ``evaluate`` can follow); an
        exception inside ``learn`` saves the model too, then propagates. ``extra_callbacks`` (SB3
        callbacks) run after the harness's own.
        """
        self.out.mkdir(parents=True, exist_ok=True)
        if self.model is None:
            self.setup()
        cfg, model = self.cfg, self.model
        self.write_config()
        write_command(self.out)
        start = int(model.num_timesteps)
        cbs = self.callbacks()
        val_cb = None
        if cfg.val_freq:
            from agents.evaluation.sets import validation_score
            from agents.harness.callbacks import BestOnValidation

            val_cb = BestOnValidation(lambda: validation_score(self._validation_policy, cfg.env_id), self.venv,
                                      cfg.val_freq, _log)
            cbs.append(val_cb)
        cbs += list(extra_callbacks or [])
        from agents.harness.callbacks import StopOnSignal

        stop = StopOnSignal()
        cbs.insert(0, stop)
        t0 = time.time()
        interrupted, error = False, None
        old_handlers = stop.install() if in_main_thread() else None
        try:
            model.learn(cfg.timesteps, callback=cbs, reset_num_timesteps=self.resume_from is None,
                        tb_log_name=f"{cfg.algo}_{cfg.env_id}_seed{cfg.seed}")
        except KeyboardInterrupt:  # a second signal, or one outside the step loop
            interrupted = True
        except Exception as e:  # noqa: BLE001 - save the work, then let it propagate
            error = e
            _log(f"error at step {model.num_timesteps}: {type(e).__name__}: {e}; saving the model")
        finally:
            for cb in cbs:  # close files and bars that learn() did not reach the end of
                close = getattr(cb, "close", None)
                if close is not None:
                    close()
        interrupted = interrupted or stop.signum is not None
        if interrupted:
            name = signal.Signals(stop.signum).name if stop.signum is not None else "KeyboardInterrupt"
            _log(f"{name} at step {model.num_timesteps}; saving and evaluating what was trained")
        validation = {}
        if val_cb is not None and error is None and not interrupted:  # Ctrl-C saves what was trained, at once
            try:  # the final validation: a signal here counts as one during learn()
                validation = val_cb.restore_best()
            except KeyboardInterrupt:  # a second signal: save the weights as they are
                validation = {}
            if stop.signum is not None:
                interrupted = True
                _log(f"{signal.Signals(stop.signum).name} during the final validation; saving "
                     + ("the best-validated weights" if validation else "the final weights"))
            if validation:
                _log(f"keeping the weights of step {validation['best_step']} (validation score "
                     f"{validation['best_score_min']:.2f} min)")
        # Defer further SIGINT/SIGTERM while the final model is written.
        old = _block_signals()
        try:
            save_run(model, self.venv, self.out, cfg.off_policy)
            self.summary = {
                "num_timesteps": int(model.num_timesteps), "start_timesteps": start, "interrupted": interrupted,
                "wall_time_s": round(time.time() - t0, 1), "vec_env": self.backend,
            }
            if validation:
                self.summary["validation"] = validation
            if error is not None:
                self.summary["error"] = f"{type(error).__name__}: {error}"
            write_text(self.out / "train_summary.json", json.dumps(self.summary, indent=2))
        finally:
            _restore_signals(old)
            _restore_signals(old_handlers)
        _log(f"{model.num_timesteps} timesteps in {time.time() - t0:.0f} s; model saved to {self.out / 'model.zip'}")
        if error is not None:
            raise error
        return self.summary

    def learned_policy(self, env_kwargs: Mapping[str, Any] | None = None) -> LearnedPolicy:
        """The trained model as a policy for an env with ``env_kwargs`` (default: the comparison's)."""
        kw = self.cfg.eval_env_kwargs if env_kwargs is None else env_kwargs
        return self._policy(self.mixer(kw))

    def _validation_policy(self, fam) -> LearnedPolicy:
        """The live model as a policy on the validation family ``fam`` (its action map on ``fam``)."""
        return self._policy(ResidualMixer.from_config(fam, self.cfg.action_map.as_flat()))

    def _policy(self, mixer: ResidualMixer | None) -> LearnedPolicy:
        from stable_baselines3.common.vec_env import VecNormalize

        norm = ObsNormalizer.from_vecnormalize(self.venv) if isinstance(self.venv, VecNormalize) else None
        return LearnedPolicy(self.model, norm, name=self.cfg.algo, residual=mixer, obs_dim=getattr(self, "obs_dim", None))

    def close(self) -> None:
        if self.venv is not None:
            self.venv.close()

    # -- evaluate ------------------------------------------------------------------------------
    def evaluate(self, policy: Any = None, n_episodes: int | None = None, seed: int | None = None,
                 env_kwargs: Mapping[str, Any] | None = None, write: bool = True, plots: bool | None = None,
                 name: str | None = None, sets: Any = None, n_missions: int | None = None,
                 mission_seed: int | None = None) -> dict[str, Any]:
        """Compare ``policy`` (default: the trained model) with the classical laws on the evaluation
        sets; returns the comparison (``comparison.json``'s content, see
        :func:`agents.harness.report.build_comparison`).

        The policies: ``mission_function`` (the paper's law), ``policy`` under its name,
        ``length_rate`` and ``rate_tracking`` (``agents.rate_tracking.RateTrackingPolicy``, when that
        module exists; else listed in ``policies_skipped``). The sets (default ``cfg.eval_sets``):
        ``paper``, ``randomized`` (``n_episodes``, ``seed``), ``missions`` (``n_missions``,
        ``mission_seed``), see :mod:`agents.evaluation.sets`. When both ``paper`` and
        ``randomized`` run, the paper set's episode is the randomized set's episode 0 (the same env,
        seed and zero widths), not run twice. All episodes of a set run in lockstep, one batched
        ``predict`` per step (:func:`agents.evaluation.sets.run_scenarios`).

        ``write``: write comparison.json/.md (and the figures of the paper case if ``plots``,
        default ``cfg.plots``), then print one verdict line per set of at least 2 episodes
        (``policy`` against the tuned law, :func:`agents.harness.report.verdict_lines`).
        """
        from agents.action_map import base_law
        from agents.evaluation.rollout import make_eval_env
        from agents.evaluation.seeds import SEED_POLICY
        from agents.evaluation.sets import eval_sets, run_set

        cfg = self.cfg
        kw = dict(cfg.eval_env_kwargs if env_kwargs is None else env_kwargs)
        if policy is None:
            policy = self.learned_policy(kw)
        name = name or getattr(policy, "name", cfg.algo)
        built = eval_sets(cfg.env_id, kw, cfg.eval_sets if sets is None else sets,
                          n_episodes=cfg.eval_episodes if n_episodes is None else n_episodes,
                          n_missions=cfg.eval_missions if n_missions is None else n_missions,
                          seed=cfg.eval_seed if seed is None else seed,
                          mission_seed=cfg.eval_mission_seed if mission_seed is None else mission_seed)
        skipped: dict[str, str] = {}
        results: dict[str, dict[str, Any]] = {}
        for set_name, es in built.items():
            if set_name == "paper" and "randomized" in built and _same_first_episode(es, built["randomized"]):
                continue  # filled in from the randomized set's episode 0 below
            probe = make_eval_env(cfg.env_id, es.env_kwargs)
            try:
                laws = {"mission_function": base_law("mission_function", probe), name: policy,
                        "length_rate": base_law("length_rate", probe)}
                try:
                    laws["rate_tracking"] = base_law("rate_tracking", probe)
                except ValueError as e:
                    skipped["rate_tracking"] = str(e)
            finally:
                probe.close()
            # The history (for the figures) is the exact case's: episode 0 of the paper/randomized sets.
            hist = set_name in ("paper", "randomized")
            results[set_name] = {k: run_set(pol, cfg.env_id, es, record_history=hist) for k, pol in laws.items()}
        if "paper" in built and "paper" not in results:
            from agents.evaluation.rollout import EvalResult

            results["paper"] = {k: EvalResult([r.episodes[0]], r.history) for k, r in results["randomized"].items()}
        results = {k: results[k] for k in built}  # the sets in their documented order
        from agents.optimal import SHIPPED_BOUNDS, load_bounds, set_bounds

        table = load_bounds(cfg.env_id)
        bounds = {k: set_bounds(cfg.env_id, es, table) for k, es in built.items()} if table else None
        comp = build_comparison(cfg.env_id, kw, {k: es.info() for k, es in built.items()},
                                {k: {p: r.episodes for p, r in res.items()} for k, res in results.items()},
                                seed_policy=SEED_POLICY, skipped=skipped, learned=name, bounds=bounds,
                                bounds_source="agents/" + SHIPPED_BOUNDS.format(env_id=cfg.env_id))
        if write:
            self.out.mkdir(parents=True, exist_ok=True)
            print(write_comparison(self.out, comp), flush=True)
            fig_set = next((k for k in ("paper", "randomized") if k in results), None)
            if (cfg.plots if plots is None else plots) and fig_set is not None:
                from agents.harness.plots import make_plots

                try:
                    make_plots(results[fig_set], comp, self.out, cfg.env_id, name)
                except Exception as e:  # noqa: BLE001 - a figure must not lose the comparison
                    print(f"[train.py] warning: plotting failed: {e!r}", file=sys.stderr)
            md = self.out / "comparison.md"
            for line in verdict_lines(comp, md) or [f"verdict: none (no set with 2 or more paired episodes; see {md})"]:
                print(line, flush=True)
        return comp


def _same_first_episode(a: Any, b: Any) -> bool:
    """Do two evaluation sets start with the same episode (env kwargs, seed and options)?"""
    return a.env_kwargs == b.env_kwargs and a.scenarios[0] == b.scenarios[0]


def _block_signals():
    if not in_main_thread():
        return None
    return {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}


def _restore_signals(old) -> None:
    if old:
        for s, h in old.items():
            signal.signal(s, h)
