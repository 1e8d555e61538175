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
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from cnfctl.errors import ConfigError


def default_out(base: Path, name: str = "") -> Path:
    """A folder that does not exist yet: ``base/<name><YYYYmmdd-HHMMSS>``, with ``-2``, ``-3``…
    appended if that one is taken (the default ``out`` of the commands that write a folder)."""
    stamp = f"{name}{time.strftime('%Y%m%d-%H%M%S')}"
    out, k = Path(base) / stamp, 1
    while out.exists():
        k += 1
        out = Path(base) / f"{stamp}-{k}"
    return out


def check_free(out: Path) -> None:
    """Refuse an output folder that exists and is not empty (or is a file)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ConfigError(f"output folder {out} exists and is not empty; choose another out=...")


def check_replaceable(out: Path, replaces: tuple[str, ...] = ()) -> None:
    """Refuse a non-empty ``out`` unless it holds nothing but files named in ``replaces`` (an
    earlier output of the same command, which :func:`atomic_folder` may replace)."""
    ours = bool(replaces) and out.is_dir() and all(p.name in replaces for p in out.iterdir())
    if not ours:
        check_free(out)


@contextmanager
def atomic_folder(out: Path, replaces: tuple[str, ...] = ()) -> Iterator[Path]:
    """Yield a temporary folder beside ``out``; rename it to ``out`` when the block succeeds.

    On any exception (Ctrl-C included) the temporary folder is removed and ``out`` is untouched.
    A non-empty ``out`` is refused up front (:func:`check_free`) unless it holds nothing but files
    named in ``replaces`` (an earlier run of the same command): then the finished folder is swapped
    in for it, and the old one removed only after the swap.
    """
    check_replaceable(out, replaces)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=out.parent))
    try:
        yield tmp
        tmp.chmod(0o755)
        old = None
        if out.exists():
            old = out.with_name(f"{tmp.name}-old")
            out.rename(old)
        tmp.rename(out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
