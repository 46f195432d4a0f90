"""The pickle-free policy format (agents.safe_model): the shipped policies load from it with the
SB3 policy's own actions, and a crafted file is refused before any class is built from it."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from agents.safe_model import FORMAT, load_policy_npz, save_policy_npz

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "agents" / "pretrained" / "ppo_TetherRetrieve-v0" / "policy.npz"


def _entries(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _write(path: Path, entries: dict) -> Path:
    buf = io.BytesIO()
    np.savez(buf, **entries)
    path.write_bytes(buf.getvalue())
    return path


def test_a_saved_policy_reloads_with_the_same_weights_and_actions(tmp_path):
    m = load_policy_npz(SHIPPED)
    assert m.algo == "ppo" and m.meta["format"] == FORMAT and not m.policy.training
    save_policy_npz(m, tmp_path / "p.npz")
    again = load_policy_npz(tmp_path / "p.npz")
    a, b = m.policy.state_dict(), again.policy.state_dict()
    assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)
    obs = np.random.default_rng(0).normal(size=(50, m.observation_space.shape[0])).astype(np.float32)
    np.testing.assert_array_equal(m.predict(obs, deterministic=True)[0], again.predict(obs, deterministic=True)[0])


def _meta_edit(tmp_path: Path, edit) -> Path:
    e = _entries(SHIPPED)
    meta = json.loads(str(e["meta"][()]))
    edit(meta)
    e["meta"] = np.array(json.dumps(meta))
    return _write(tmp_path / "p.npz", e)


@pytest.mark.parametrize("edit, words", [
    (lambda m: m.update(activation_fn="os.system"), "activation"),
    (lambda m: m.update(features_extractor_class="NatureCNN"), "features extractor"),
    (lambda m: m.update(algo="recurrentppo"), "algo"),
    (lambda m: m.update(format="other/9"), "format"),
    (lambda m: m["kwargs"].update(net_arch=[10 ** 9]), "net_arch"),
    (lambda m: m["kwargs"].update(optimizer_class="x"), "kwargs"),
    (lambda m: m["observation_space"].update(shape=[5]), "low and high"),
    (lambda m: m["observation_space"].update(dtype="object"), "float32"),
    (lambda m: m["kwargs"].update(net_arch=[32, 32]), "do not match|weight"),
])
def test_a_crafted_meta_is_refused(tmp_path, edit, words):
    with pytest.raises(ValueError, match=words):
        load_policy_npz(_meta_edit(tmp_path, edit))


def test_pickles_and_bad_weights_are_refused(tmp_path):
    e = _entries(SHIPPED)
    bad = dict(e)
    bad["meta"] = np.array([{"format": FORMAT}], dtype=object)  # an object array is a pickle
    with pytest.raises(ValueError, match="not a policy.npz"):
        load_policy_npz(_write(tmp_path / "obj.npz", bad))
    k = next(n for n in e if n.startswith("w:") and e[n].ndim == 2)
    for name, w in (("nan", np.full_like(e[k], np.nan)), ("shape", e[k][:, :-1]), ("dtype", e[k].astype(np.float64))):
        with pytest.raises(ValueError, match="weight"):
            load_policy_npz(_write(tmp_path / f"{name}.npz", {**e, k: w}))
    with pytest.raises(ValueError, match="unknown entries"):
        load_policy_npz(_write(tmp_path / "extra.npz", {**e, "payload": np.zeros(3)}))
    with pytest.raises(ValueError, match="no meta"):
        load_policy_npz(_write(tmp_path / "nometa.npz", {n: v for n, v in e.items() if n != "meta"}))
    import zipfile

    for entry in (f"{k}.npy", "meta.npy"):  # an entry that is no .npy array: numpy returns its bytes
        raw = tmp_path / "raw.npz"
        raw.write_bytes(SHIPPED.read_bytes())
        with zipfile.ZipFile(SHIPPED) as zin, zipfile.ZipFile(raw, "w") as zout:
            for n in zin.namelist():
                zout.writestr(n, b"garbage" * 9 if n == entry else zin.read(n))
        with pytest.raises(ValueError, match="not arrays|not one string"):
            load_policy_npz(raw)
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04junk")
    with pytest.raises(ValueError, match="not a policy.npz"):
        load_policy_npz(tmp_path / "junk.npz")
