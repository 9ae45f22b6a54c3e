"""Put a finished temporary file in place under a new name, never over a file that exists.

``os.replace`` would silently destroy a file that another run made at the same path after the
caller's own check; a hard link fails instead. Where the file system has no hard links, the
content is copied into a file created exclusively.
"""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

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
