"""The one atomic writer: a failure mid-write leaves the target as it was and no temporary file."""

from __future__ import annotations

import os

import numpy as np
import pytest

from evidence.files import atomic_write, atomic_write_text


def test_binary_callbacks_write_the_target_and_leave_nothing_else(tmp_path):
    arrays = {"a": np.arange(3.0), "b": np.eye(2)}
    p = atomic_write(tmp_path / "x.npz", lambda f: np.savez(f, **arrays))
    assert p == tmp_path / "x.npz" and os.listdir(tmp_path) == ["x.npz"]
    with np.load(p) as d:
        np.testing.assert_array_equal(d["b"], arrays["b"])
    atomic_write(tmp_path / "no_suffix", lambda f: np.savez(f, **arrays))
    assert sorted(os.listdir(tmp_path)) == ["no_suffix", "x.npz"]  # nothing appended


@pytest.mark.parametrize("exc", [OSError("disk full"), KeyboardInterrupt()])
def test_a_failure_mid_write_keeps_the_old_file_and_removes_the_temporary(tmp_path, exc):
    target = tmp_path / "model.json"
    target.write_bytes(b"old")

    def broken(f):
        f.write(b"half of the new")
        raise exc

    with pytest.raises(type(exc)):
        atomic_write(target, broken, fsync=True)
    assert target.read_bytes() == b"old" and os.listdir(tmp_path) == ["model.json"]
    with pytest.raises(type(exc)):
        atomic_write(tmp_path / "new.bin", broken)
    assert os.listdir(tmp_path) == ["model.json"]  # no partial new file either


def test_text_is_utf8_with_newlines_as_given_and_parents_on_request(tmp_path):
    p = atomic_write_text(tmp_path / "a" / "b" / "t.tsv", "α\tβ\r\nγ\n", parents=True)
    assert p.read_bytes() == "α\tβ\r\nγ\n".encode()
    with pytest.raises(FileNotFoundError):
        atomic_write_text(tmp_path / "missing" / "t.txt", "x")
    assert not (tmp_path / "missing").exists()


def test_an_encoding_error_writes_nothing(tmp_path):
    target = tmp_path / "t.txt"
    target.write_text("old")
    with pytest.raises(UnicodeEncodeError):
        atomic_write_text(target, "ü", encoding="ascii")
    assert target.read_text() == "old" and os.listdir(tmp_path) == ["t.txt"]


def test_fsync_is_called_on_the_file_before_the_rename(tmp_path, monkeypatch):
    seen = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (seen.append(fd), real(fd)))
    atomic_write(tmp_path / "s.npz", lambda f: f.write(b"x"), fsync=True)
    atomic_write(tmp_path / "t.npz", lambda f: f.write(b"x"))
    assert len(seen) == 1


def test_files_get_the_permissions_open_would_give_not_the_temporary_files(tmp_path):
    import stat

    mask = os.umask(0o022)
    os.umask(mask)
    new = atomic_write_text(tmp_path / "new.json", "{}")
    assert stat.S_IMODE(new.stat().st_mode) == 0o666 & ~mask  # not mkstemp's 0o600
    old = tmp_path / "old.json"
    old.write_text("x")
    old.chmod(0o640)
    atomic_write_text(old, "y")
    assert stat.S_IMODE(old.stat().st_mode) == 0o640 and old.read_text() == "y"
