"""A finished file is put in place under a new name, never over one that exists."""

from __future__ import annotations

import errno
import os

import pytest

from trms_rt import newfile
from trms_rt.newfile import publish_new


def test_publish_new_links_the_whole_file_and_refuses_an_existing_one(tmp_path):
    tmp, dst = tmp_path / ".x.tmp", tmp_path / "x.mcap"
    tmp.write_bytes(b"whole")
    publish_new(tmp, dst)
    assert dst.read_bytes() == b"whole"
    tmp.unlink()  # a hard link shares the inode: the next temp file is a new one
    tmp.write_bytes(b"second")
    with pytest.raises(FileExistsError):
        publish_new(tmp, dst)
    assert dst.read_bytes() == b"whole"
    os.symlink(tmp_path / "nowhere", tmp_path / "dangling")
    with pytest.raises(FileExistsError):  # a dangling symlink is not followed to make its target
        publish_new(tmp, tmp_path / "dangling")
    assert not (tmp_path / "nowhere").exists()


@pytest.mark.parametrize("code", [errno.EPERM, errno.EXDEV])
def test_without_hard_links_the_file_is_copied_exclusively(tmp_path, monkeypatch, code):
    def no_link(a, b):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(newfile.os, "link", no_link)
    tmp, dst = tmp_path / ".x.tmp", tmp_path / "x.mcap"
    tmp.write_bytes(b"z" * (3 << 20))  # more than one copy block
    publish_new(tmp, dst)
    assert dst.read_bytes() == tmp.read_bytes()
    with pytest.raises(FileExistsError):
        publish_new(tmp, dst)
    assert dst.stat().st_size == 3 << 20


def test_a_failed_copy_leaves_no_partial_file(tmp_path, monkeypatch):
    monkeypatch.setattr(newfile.os, "link", lambda a, b: (_ for _ in ()).throw(OSError(errno.EPERM, "no")))

    def full(src, out, size):
        out.write(b"half")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(newfile.shutil, "copyfileobj", full)
    tmp, dst = tmp_path / ".x.tmp", tmp_path / "x.mcap"
    tmp.write_bytes(b"whole")
    with pytest.raises(OSError, match="No space"):
        publish_new(tmp, dst)
    assert not dst.exists()


def test_other_link_errors_are_raised(tmp_path):
    with pytest.raises(FileNotFoundError):
        publish_new(tmp_path / "missing.tmp", tmp_path / "x")


def test_an_array_is_saved_at_exactly_its_name_and_never_over_a_file(tmp_path):
    import numpy as np

    rows = np.arange(12, dtype=np.int64).reshape(4, 3)
    newfile.save_new_array(tmp_path / "timing", rows)  # numpy.save(str) would have made timing.npy
    assert sorted(p.name for p in tmp_path.iterdir()) == ["timing"]
    assert np.array_equal(np.load(tmp_path / "timing"), rows)
    (tmp_path / "t.npy").write_bytes(b"keep")
    with pytest.raises(FileExistsError):
        newfile.save_new_array(tmp_path / "t.npy", rows)
    assert (tmp_path / "t.npy").read_bytes() == b"keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.npy", "timing"]  # no temporary file left


def test_rows_whose_file_cannot_be_made_at_the_end_are_kept_in_the_temporary_directory(tmp_path, monkeypatch):
    import io
    import tempfile

    import numpy as np

    spare = tmp_path / "spare"
    spare.mkdir()
    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(spare))
    rows = np.ones((3, 4), dtype=np.int64)
    taken = tmp_path / "t.npy"
    taken.write_bytes(b"made meanwhile")
    err = io.StringIO()
    assert newfile.save_timing("trms-rt hub", taken, rows, err) == 1
    assert taken.read_bytes() == b"made meanwhile"
    (kept,) = spare.iterdir()
    assert np.array_equal(np.load(kept), rows)
    assert "exists" in err.getvalue() and str(kept) in err.getvalue()
    err = io.StringIO()
    assert newfile.save_timing("trms-rt emulate", tmp_path / "gone" / "t.npy", rows, err) == 1
    assert "cannot be written" in err.getvalue() and len(list(spare.iterdir())) == 2
    err = io.StringIO()
    assert newfile.save_timing("trms-rt hub", tmp_path / "ok.npy", rows, err) == 0 and err.getvalue() == ""
    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(tmp_path / "no-tmp"))
    err = io.StringIO()
    assert newfile.save_timing("trms-rt hub", tmp_path / "gone" / "t.npy", rows, err) == 1
    assert "the timing rows are lost" in err.getvalue()
