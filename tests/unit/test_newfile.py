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
