"""This checkout's root, first on ``sys.path``: import it before ``trms_rt`` in every bench.

A bench measures the code it sits beside. Without this, ``python bench/X.py`` imports whichever
``trms_rt`` the interpreter finds, and an editable install made from another checkout (an older
tree, a CI copy) is found first: the figures would be that tree's. A bad config or setting
(a ``TrmsError``) then ends the bench in its one-line message.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if sys.path[:1] != [str(ROOT)]:
    sys.path.insert(0, str(ROOT))


def _one_line(exc_type, exc, tb) -> None:
    """A :class:`trms_rt.errors.TrmsError` (a bad config, file or setting) ends a bench in its message.

    The message names the key, the value and the fix; a traceback would bury it. Anything else
    is a bug and keeps its traceback.
    """
    from trms_rt.errors import TrmsError

    if isinstance(exc, TrmsError):
        print(f"{Path(sys.argv[0]).name}: {exc}", file=sys.stderr)
    else:
        sys.__excepthook__(exc_type, exc, tb)


sys.excepthook = _one_line
