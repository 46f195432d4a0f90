"""Atomic writes keep the old file on failure and give normal permissions."""

import os
import stat

import pytest

from tether_env.atomic import atomic_write, savez_atomic, write_csv_atomic, write_text_atomic


def test_write_and_permissions(tmp_path):
    p = write_text_atomic(tmp_path / "sub" / "a.txt", "hello")
    assert p.read_text() == "hello"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~umask


def test_failure_leaves_old_file_and_no_temp(tmp_path):
    p = tmp_path / "model.zip"
    p.write_text("old")

    def boom(tmp):
        with open(tmp, "w") as f:
            f.write("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(p, boom)
    assert p.read_text() == "old"
    assert os.listdir(tmp_path) == ["model.zip"]


def test_npz_and_csv_round_trip_and_leave_no_temp(tmp_path):
    import csv

    import numpy as np

    savez_atomic(tmp_path / "state.npz", x=np.arange(3.0), n=np.array(2))
    d = np.load(tmp_path / "state.npz")
    assert d["x"].tolist() == [0.0, 1.0, 2.0] and int(d["n"]) == 2
    rows = [{"generation": -1, "score": 1.5}, {"generation": 0, "score": 1.25}]
    write_csv_atomic(tmp_path / "log.csv", rows)
    back = list(csv.DictReader((tmp_path / "log.csv").open()))
    assert [(int(r["generation"]), float(r["score"])) for r in back] == [(-1, 1.5), (0, 1.25)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv", "state.npz"]
