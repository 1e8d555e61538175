"""PyBullet imported without the "pybullet build time: …" banner its C module prints on stderr
(which would otherwise precede every message of ours, one-line errors included).

>>> import_pybullet_quietly().__name__
'pybullet'
"""

from __future__ import annotations

import os
import sys
from types import ModuleType

__all__ = ["import_pybullet_quietly"]


def import_pybullet_quietly() -> ModuleType:
    """``import pybullet`` with file descriptor 2 (stderr) pointed at /dev/null meanwhile."""
    if "pybullet" not in sys.modules:
        saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
        try:
            sys.stderr.flush()
            os.dup2(null, 2)
            import pybullet  # noqa: F401
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            os.close(null)
    return sys.modules["pybullet"]
