"""Run-dir IO: corrupt models get clear errors, temp files are never picked, a checkpoint is one unit,
the observation statistics are data (npz), not pickles."""

from __future__ import annotations

import json
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.action_map import ResidualMixer
from agents.harness import cli
from agents.harness.rundir import checkpoint_dir, convert_pickle, save_checkpoint
from agents.loading import find_run_files, load_policy
from agents.obs_stats import ObsNormalizer
from tests.sb3_zip import shipped_zip, zip_run
from tether_env.envs.core import OBS_DIM

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "agents" / "pretrained" / "ppo_TetherDeploy-v0"


def _rezip(src: Path, dst: Path, edit) -> None:
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(dst, "w") as zo:
        for item in zi.infolist():
            data = edit(item.filename, zi.read(item.filename))
            if data is not None:
                zo.writestr(item, data)


def _corrupt(kind: str, d: Path) -> None:
    src, dst = shipped_zip(), d / "model.zip"
    raw = src.read_bytes()
    rng = np.random.default_rng(0)
    if kind == "truncated":
        dst.write_bytes(raw[: len(raw) // 2])
    elif kind == "random":
        dst.write_bytes(rng.bytes(5000))
    elif kind == "empty":
        dst.write_bytes(b"")
    elif kind == "no_data":
        _rezip(src, dst, lambda n, b: None if n == "data" else b)
    elif kind == "bad_policy_pth":
        _rezip(src, dst, lambda n, b: b[:100] if n == "policy.pth" else b)
    elif kind == "bad_json":
        _rezip(src, dst, lambda n, b: b"{not json" if n == "data" else b)
    elif kind == "bad_pkl":
        def edit(n, b):
            if n != "data":
                return b
            data = json.loads(b)
            data["policy_class"][":serialized:"] = "gAWVbm90IGEgcGlja2xl"
            data.pop("observation_space")
            return json.dumps(data).encode()
        _rezip(src, dst, edit)
    elif kind == "no_policy":
        _rezip(src, dst, lambda n, b: None if n == "policy.pth" else b)
    elif kind == "data_not_object":
        _rezip(src, dst, lambda n, b: b"[1, 2]" if n == "data" else b)
    if kind == "bad_config":
        shutil.copy(src, dst)
        (d / "config.yaml").write_text("algo: ppo\nenv_id: [unclosed\n")
    else:
        shutil.copy(SHIPPED / "config.yaml", d / "config.yaml")
    shutil.copy(SHIPPED / "vecnormalize.npz", d / "vecnormalize.npz")


KINDS = ["truncated", "random", "empty", "no_data", "bad_policy_pth", "bad_json", "bad_pkl", "no_policy",
         "data_not_object", "bad_config"]


@pytest.mark.parametrize("kind", KINDS)
def test_corrupt_model_zip_is_a_clear_error(tmp_path, capsys, kind):
    run = tmp_path / "run"
    run.mkdir()
    _corrupt(kind, run)
    with pytest.raises(SystemExit) as e:
        cli.main(["--evaluate", str(run), "--out", str(tmp_path / "ev"), "--no-plots", "--eval-episodes", "1", "--trust"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and ("model" in err or "config" in err), err
    assert "--trust" not in err.strip().splitlines()[-1], err  # the zip itself was read


def test_corrupt_statistics_file(tmp_path):
    bad = tmp_path / "vecnormalize.npz"
    bad.write_bytes(b"PK\x03\x04junk")
    with pytest.raises(ValueError, match="vecnormalize.npz"):
        ObsNormalizer.load(bad)


def test_lookup_ignores_atomic_temp_files(tmp_path):
    shutil.copy(shipped_zip(), tmp_path / ".model.k3j2x.zip")  # an atomic-write leftover
    with pytest.raises(FileNotFoundError, match="no model.zip"):
        find_run_files(tmp_path)
    shutil.copy(shipped_zip(), tmp_path / "mine.zip")
    assert find_run_files(tmp_path).model.name == "mine.zip"


def test_statistics_are_npz_and_pickles_are_refused(tmp_path):
    files = find_run_files(SHIPPED)
    assert files.vecnormalize.name == "vecnormalize.npz" and not list(SHIPPED.glob("*.pkl"))
    with np.load(files.vecnormalize, allow_pickle=False) as z:  # plain arrays only
        n_in = z["obs_mean"].shape[0]  # the network's input: the observation and the mixer's features
    assert n_in == OBS_DIM + ResidualMixer.N_FEATURES
    # An old run with only the pickle: refused, with the conversion command.
    run = tmp_path / "old"
    run.mkdir()
    shutil.copy(shipped_zip(), run / "model.zip")
    shutil.copy(SHIPPED / "config.yaml", run / "config.yaml")
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    import tether_env  # noqa: F401

    def env_n():  # an env with the network input's length, only to carry the statistics
        env = gym.make("TetherDeploy-v0")
        pad = n_in - OBS_DIM
        box = gym.spaces.Box(-np.inf, np.inf, (n_in,), np.float32)
        return gym.wrappers.TransformObservation(env, lambda o: np.concatenate([o, np.zeros(pad, np.float32)]), box)

    vn = VecNormalize(DummyVecEnv([env_n]))
    stats = ObsNormalizer.load(files.vecnormalize)
    stats.apply_to(vn)
    vn.save(str(run / "vecnormalize.pkl"))
    with pytest.raises(ValueError, match="--convert-pickle"):
        load_policy(run)
    convert_pickle(run / "vecnormalize.pkl")
    pol = load_policy(run, trust=True)
    np.testing.assert_array_equal(pol.obs_norm.obs_mean, stats.obs_mean)


def test_a_run_with_only_an_sb3_zip_loads_only_with_trust_and_converts_to_the_same_policy(tmp_path, capsys):
    from agents.harness import rundir
    from agents.loading import load_pretrained

    run = zip_run(tmp_path / "old")
    with pytest.raises(ValueError, match=r"no policy.npz beside it; .* --convert-model .* --trust .* trust=True"):
        load_policy(run)
    with pytest.raises(SystemExit) as e:
        cli.main(["--evaluate", str(run), "--out", str(tmp_path / "ev"), "--no-plots"])
    assert e.value.code == 2 and "--trust" in capsys.readouterr().err.strip().splitlines()[-1]
    import gymnasium as gym

    env = gym.make("TetherDeploy-v0")
    obs = np.array([env.reset(seed=s, options={"randomize": {"theta_deg": 5.0, "phi_deg": 5.0}})[0] for s in range(64)])
    env.close()
    ref = load_pretrained("ppo_TetherDeploy-v0").predict(obs, deterministic=True)[0]
    trusted = load_policy(run, trust=True)
    np.testing.assert_array_equal(trusted.predict(obs, deterministic=True)[0], ref)
    with pytest.raises(SystemExit):  # converting unpickles too: only with --trust
        rundir.main(["--convert-model", str(run)])
    assert rundir.main(["--convert-model", str(run), "--trust"]) == 0
    safe = load_policy(run)
    assert type(safe.model).__name__ == "SafeModel" and safe.net_kind == "actor_critic_mean"
    np.testing.assert_array_equal(safe.predict(obs, deterministic=True)[0], ref)


class _FakeModel:
    def __init__(self, tag: str, fail: bool = False):
        self.tag, self.fail, self.replay_buffer = tag, fail, None

    def save(self, path):
        if self.fail:
            raise RuntimeError("disk full")
        Path(path).write_text(self.tag)


def test_checkpoint_is_one_unit(tmp_path):
    save_checkpoint(_FakeModel("a"), None, tmp_path, False, 100)
    ck = tmp_path / "checkpoint"
    assert (ck / "model.zip").read_text() == "a" and (ck / "step.txt").read_text() == "100\n"
    # A save that fails midway leaves the previous unit as it was, and no temp dirs.
    with pytest.raises(RuntimeError):
        save_checkpoint(_FakeModel("b", fail=True), None, tmp_path, False, 200)
    assert (ck / "model.zip").read_text() == "a" and (ck / "step.txt").read_text() == "100\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint"]
    # A kill between the two renames: the old unit is found under .checkpoint.old.
    os.replace(ck, tmp_path / ".checkpoint.old")
    assert checkpoint_dir(tmp_path) == tmp_path / ".checkpoint.old"
    assert find_run_files(tmp_path).model == tmp_path / ".checkpoint.old" / "model.zip"
    save_checkpoint(_FakeModel("c"), None, tmp_path, False, 300)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint"]
    assert (ck / "model.zip").read_text() == "c" and (ck / "step.txt").read_text() == "300\n"
