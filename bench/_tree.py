"""This checkout's root, first on ``sys.path``: import it before ``trms_rt`` in every bench.

A bench measures the code it sits beside. Without this, ``python bench/X.py`` imports whichever
``trms_rt`` the interpreter finds, and an editable install made from another checkout (an older
tree, a CI copy) is found first: the figures would be that tree's.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if sys.path[:1] != [str(ROOT)]:
    sys.path.insert(0, str(ROOT))
