"""Output folders that are either complete or absent (never half-written).

>>> import tempfile, pathlib
>>> out = pathlib.Path(tempfile.mkdtemp()) / "demo"
>>> check_free(out)
>>> with atomic_folder(out) as tmp:
...     _ = (tmp / "a.txt").write_text("done")
>>> sorted(p.name for p in out.iterdir())
['a.txt']
>>> shutil.rmtree(out.parent)
"""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from cnfctl.errors import ConfigError

#: The files of an evaluation's output folder (``cnfctl eval-offsets``, ``cnfctl eval-heldout``;
#: ``cnfctl play`` writes its episodes as ``EPISODES`` too). Every one of these names is written
#: here only (tests/test_structure.py checks it): code elsewhere uses these constants.
TABLE_CSV = "table.csv"
TABLE_MD = "table.md"
#: One row per episode.
EPISODES = "episodes.csv"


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


def check_writable(folder: Path, what: str, shown: Path | None = None) -> None:
    """Refuse a folder that cannot be created or written into, creating nothing that stays: the
    nearest part of ``folder`` that exists must be a folder in which a probe folder can be made
    (and is removed at once). ``what`` names the setting in the one-line error (``train.out``),
    with the value ``shown`` (default ``folder``).
    """
    folder = Path(folder)
    value = folder if shown is None else shown
    probe = folder.absolute()
    while not (probe.exists() or probe.is_symlink()) and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        where = "is a file" if probe == folder.absolute() else f"is inside the file {probe}"
        raise ConfigError(f"{what}={value} {where}, not a folder; choose another {what}=...")
    try:
        if not os.access(probe, os.W_OK | os.X_OK):
            raise PermissionError(13, "Permission denied")
        os.rmdir(tempfile.mkdtemp(prefix=".cnfctl-probe-", dir=probe))
    except OSError as exc:
        raise ConfigError(
            f"{what}={value} is not writable ({exc.strerror} in {probe}); choose another {what}=..."
        ) from None


def check_replaceable(out: Path, replaces: tuple[str, ...] = ()) -> None:
    """Refuse a non-empty ``out`` unless it holds nothing but files named in ``replaces`` (an
    earlier output of the same command, which :func:`atomic_folder` may replace)."""
    ours = bool(replaces) and out.is_dir() and all(p.name in replaces for p in out.iterdir())
    if not ours:
        check_free(out)


def check_output(out: Path, what: str, replaces: tuple[str, ...] = ()) -> None:
    """Refuse, before any work, an output folder :func:`atomic_folder` could not write: taken
    (:func:`check_replaceable`), or beside it nothing can be created (:func:`check_writable` of
    its parent; ``what`` names the setting, e.g. ``--out`` or ``out``)."""
    out = Path(out)
    check_replaceable(out, replaces)
    check_writable(out.absolute().parent, what, shown=out)


def write_gif(path: Path, frames: Sequence[Any], fps: float) -> Path:
    """Write ``frames`` (H x W x 3 uint8 arrays) as a looping GIF at ``fps``: encoded in memory,
    then written in one go, so a full disk is one OSError of the write (which
    :func:`atomic_folder` reports in one line) and no half-closed encoder fails again later."""
    import imageio.v3 as iio
    import numpy as np

    data = iio.imwrite("<bytes>", np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)
    Path(path).write_bytes(data)
    return Path(path)


def current_umask() -> int:
    """The process's umask (read by setting it and setting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def atomic_folder(out: Path, replaces: tuple[str, ...] = ()) -> Iterator[Path]:
    """Yield a temporary folder beside ``out``; rename it to ``out`` when the block succeeds.

    On any exception (Ctrl-C included) the temporary folder is removed and ``out`` is untouched.
    A non-empty ``out`` is refused up front (:func:`check_free`) unless it holds nothing but files
    named in ``replaces`` (an earlier run of the same command): then the finished folder is swapped
    in for it, and the old one removed only after the swap.
    """
    check_replaceable(out, replaces)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=out.parent))
    except OSError as exc:
        raise ConfigError(f"cannot write the output folder {out} ({exc.strerror})") from None
    try:
        yield tmp
        tmp.chmod(0o777 & ~current_umask())  # mkdtemp's 0o700, as a plain mkdir would have
        old = None
        if out.exists():
            old = out.with_name(f"{tmp.name}-old")
            out.rename(old)
        tmp.rename(out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if exc.errno in _FULL_OR_LOCKED and _inside(exc.filename, tmp, out):
            raise ConfigError(f"cannot write the output folder {out} ({exc.strerror})") from None
        raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


#: Errors of writing a file that mean the folder is full or not ours to write (one line).
_FULL_OR_LOCKED = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM)


def _inside(filename: object, *folders: Path) -> bool:
    """Is the file an OSError names inside one of ``folders`` (no name: assume so)?"""
    if not filename:
        return True
    path = Path(str(filename)).absolute()
    return any(path.is_relative_to(f.absolute()) for f in folders)
