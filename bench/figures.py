"""The figures of `make bench`, recorded into one machine-readable file.

Every bench script of `make bench` (bench/controllers.py, bench/env.py, bench/train.py) calls
:func:`record` with its figures (bench/train.py after each of its parts); the file
(``results/bench/figures.json`` by default, ``--figures PATH`` of each script) is merged by key,
so the three scripts fill one file and a script run again replaces its own figures.
scripts/bench_table.py writes the README's bench table from it.

A figure: ``key`` (stable name), ``label`` (the table's benchmark column), ``measured`` (the
text people read, e.g. ``"2.65× (107.7 µs vs 40.7 µs)"``), ``value`` (the number the target is
checked on) and its ``unit``, ``target`` (text, e.g. ``"≤ 3×"``; None if the figure has none) and
``met`` (true / false; None without a target), and where it comes from: ``script``, ``args``
(its command-line options but ``--figures``), ``commit`` (``git rev-parse --short HEAD``,
``+dirty`` if the checkout has changes besides the bench's own outputs), ``date`` (UTC) and
``load_average`` (the one-minute load average when the script recorded). The file records the
machine once (CPU model, cores, memory, OS; no paths, no host name) and the torch version:
figures of another machine or torch version are dropped when a script records.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: The file `make bench` fills (relative to the checkout).
FIGURES = Path("results/bench/figures.json")
#: The printed output of `make bench` (the Makefile tees it here).
OUTPUT = Path("results/bench/output.txt")


@dataclass
class Figure:
    """One figure of a bench run (see the module's docstring)."""

    key: str
    label: str
    measured: str
    value: float
    unit: str = "x"
    target: str | None = None
    met: bool | None = None


def figure(
    key: str,
    label: str,
    measured: str,
    value: float,
    unit: str = "x",
    at_most: float | None = None,
    at_least: float | None = None,
) -> Figure:
    """A figure whose target is ``value`` ``at_most`` or ``at_least`` a bound (in ``unit``:
    ``x`` for a ratio, ``%`` for a fraction shown in percent), or none."""
    bound = at_most if at_most is not None else at_least
    if bound is None:
        return Figure(key, label, measured, float(value), unit)
    shown = f"{bound:.0%}".replace("%", " %") if unit == "%" else f"{bound:g}×"
    if at_most is not None:
        return Figure(
            key, label, measured, float(value), unit, f"≤ {shown}", bool(value <= at_most)
        )
    return Figure(key, label, measured, float(value), unit, f"≥ {shown}", bool(value >= bound))


def commit(repo: Path = REPO) -> str:
    """``git rev-parse --short HEAD``, with ``+dirty`` if the checkout has changes besides the
    bench's own outputs (this file and the printed output); ``unknown`` outside a checkout."""
    try:
        head = _git(repo, "rev-parse", "--short", "HEAD").strip()
        ignore = [f":(exclude){p}" for p in (FIGURES, OUTPUT)]
        changes = _git(repo, "status", "--porcelain", "--", ".", *ignore).strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if changes else "")


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(repo), *args], capture_output=True, text=True, check=True
    ).stdout


def machine() -> dict[str, object]:
    """CPU model, cores, memory and OS of this machine (no paths, no host name)."""
    cpu = platform.processor() or platform.machine()
    memory = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                memory = f"{int(line.split()[1]) / 2**20:.0f} GiB"
                break
    except OSError:
        pass
    try:
        system = platform.freedesktop_os_release().get("PRETTY_NAME", platform.system())
    except OSError:
        system = platform.system()
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory": memory,
        "os": f"{system}, kernel {platform.release()}",
        "python": platform.python_version(),
    }


def record(
    script: str, figures: list[Figure], path: Path | None = None, args: list[str] | None = None
) -> Path:
    """Merge ``figures`` of ``script`` (e.g. ``bench/env.py``) into the figures file by key
    (a figure of the same key is replaced where it stood, a new one is appended); returns the
    file's path. ``args``: the script's command-line options (``sys.argv[1:]`` by default)."""
    import torch

    path = REPO / FIGURES if path is None else Path(path)
    here, version = machine(), torch.__version__
    data = json.loads(path.read_text()) if path.exists() else {}
    if data.get("machine") != here or data.get("torch") != version:
        data = {}  # figures of another machine or torch version are not merged with these
    stamp = {
        "script": script,
        "args": " ".join(options(sys.argv[1:] if args is None else args)),
        "commit": commit(),
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "load_average": round(os.getloadavg()[0], 2),
    }
    rows = {f["key"]: f for f in data.get("figures", [])}
    for f in figures:
        rows[f.key] = {**asdict(f), **stamp}
    data = {"machine": here, "torch": version, "figures": list(rows.values())}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, ensure_ascii=False) + "\n")
    print(f"figures: {len(figures)} recorded in {_shown(path)}")
    return path


def options(argv: list[str]) -> list[str]:
    """A script's command-line options without ``--figures PATH`` (the file names no machine's
    folders)."""
    out, skip = [], False
    for a in argv:
        if not skip and a != "--figures" and not a.startswith("--figures="):
            out.append(a)
        skip = a == "--figures"
    return out


def _shown(path: Path) -> str:
    """``path`` relative to the working directory if under it (printed output names no
    machine's folders)."""
    try:
        return str(path.resolve().relative_to(Path.cwd()))
    except ValueError:
        return path.name
