"""Put a finished temporary file in place under a new name, never over a file that exists.

``os.replace`` would silently destroy a file that another run made at the same path after the
caller's own check; a hard link fails instead. Where the file system has no hard links, the
content is copied into a file created exclusively.
"""

from __future__ import annotations

import errno
import os
import shutil
import sys
from pathlib import Path
from typing import TextIO

NO_HARD_LINKS = (errno.EPERM, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK)


def temp_beside(dst: Path) -> Path:
    """The hidden temporary file in ``dst``'s directory that a whole file is written to first."""
    return dst.with_name(f".{dst.name}.{os.getpid()}.tmp")


def publish_new(tmp: Path, dst: Path) -> None:
    """Make the whole, fsynced file ``tmp`` appear at ``dst``; ``tmp`` is left for the caller to remove.

    Raises
    ------
    FileExistsError
        ``dst`` exists (or a dangling symlink is there): nothing was written.
    OSError
        ``dst`` cannot be made; with the copy fallback a partial ``dst`` is removed again.
    """
    try:
        os.link(tmp, dst)
        return
    except OSError as exc:
        if exc.errno not in NO_HARD_LINKS:
            raise
    made = False
    try:
        with open(tmp, "rb") as src, open(dst, "xb") as out:
            made = True
            shutil.copyfileobj(src, out, 1 << 20)
            out.flush()
            os.fsync(out.fileno())
    except BaseException:
        if made:
            dst.unlink(missing_ok=True)
        raise


def write_new(path: Path, data: bytes) -> None:
    """``data`` at exactly ``path``, whole, never over a file that exists by then.

    A temporary file beside it is written and fsynced, then put in place by :func:`publish_new`.

    Raises
    ------
    FileExistsError
        ``path`` exists (or appeared meanwhile): nothing was written.
    OSError
        ``path`` cannot be made.
    """
    tmp = temp_beside(path)
    try:
        with open(tmp, "xb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        publish_new(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _npy_bytes(array) -> bytes:
    """``array`` in the ``.npy`` format (``numpy.save`` given a name would add ``.npy`` to it)."""
    import io

    import numpy as np

    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


def save_new_array(path: Path, array) -> None:
    """``numpy.save`` to exactly ``path`` (no ``.npy`` appended) with :func:`write_new`."""
    write_new(path, _npy_bytes(array))


def save_array_kept(path: Path, array) -> tuple[Path, str]:
    """Save ``array`` at ``path``, or, when that fails at the end of a run, in the temporary directory.

    Data gathered over a whole run is not dropped because its file could not be made at the end
    (the name was taken meanwhile, the directory went away, the disk filled).

    Returns
    -------
    (written, why)
        The path written, and "" or why ``path`` itself was not.

    Raises
    ------
    OSError
        Neither ``path`` nor the fallback could be written.
    """
    data = _npy_bytes(array)
    try:
        write_new(path, data)
        return path, ""
    except FileExistsError:
        why = "exists (made while this ran?); nothing is overwritten"
    except OSError as exc:
        why = f"cannot be written ({exc.strerror or exc})"
    import tempfile

    fd, name = tempfile.mkstemp(prefix=f"{path.stem or 'rows'}.", suffix=".npy", dir=tempfile.gettempdir())
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    return Path(name), why


def save_timing(who: str, path: Path, rows, err: TextIO | None = None) -> int:
    """Write a run's ``--timing`` rows with :func:`save_array_kept` and say on ``err`` where they went.

    Returns
    -------
    int
        Exit status: 0 when written at ``path``; 1 when written elsewhere, or lost (both said).
    """
    err = sys.stderr if err is None else err
    try:
        written, why = save_array_kept(path, rows)
    except OSError as exc:
        err.write(f"{who}: --timing {path}: cannot be written ({exc.strerror or exc}); the timing rows are lost\n")
        return 1
    if why:
        err.write(f"{who}: --timing {path}: {why}; the timing rows are in {written}\n")
        return 1
    return 0
