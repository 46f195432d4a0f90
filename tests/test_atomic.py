"""Atomic writes keep the old file on failure and give normal permissions."""

import os
import stat

import pytest

from tether_env.atomic import atomic_write, write_text_atomic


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
