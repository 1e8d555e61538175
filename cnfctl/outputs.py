"""Output folders that are either complete or absent (never half-written).

>>> import tempfile, pathlib
>>> out = pathlib.Path(tempfile.mkdtemp()) / "demo"
>>> check_free(out)
>>> with atomic_folder(out) as tmp:
...     _ = (tmp / "a.txt").write_text("done")
>>> sorted(p.name for p in out.iterdir())
['a.txt']
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from cnfctl.config import ConfigError


def check_free(out: Path) -> None:
    """Refuse an output folder that exists and is not empty (or is a file)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ConfigError(f"output folder {out} exists and is not empty; choose another out=...")


@contextmanager
def atomic_folder(out: Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``out``; rename it to ``out`` when the block succeeds.

    On any exception (Ctrl-C included) the temporary folder is removed and ``out`` is untouched.
    """
    check_free(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=out.parent))
    try:
        yield tmp
        tmp.chmod(0o755)
        if out.exists():
            out.rmdir()
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
