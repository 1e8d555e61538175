"""What the fault cases of bench/faults.py and bench/faults_last.py share: the command line they
run (subprocesses of the venv's `cnfctl`, each in its own folder and SQLite store), the
:class:`Outcome` of a case, the one registry of cases (:data:`CASES`, filled by :func:`case`),
and the helpers that read what a command left behind."""

from __future__ import annotations

import os
import shutil
import sqlite3
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

CNFCTL = str(Path(sys.executable).with_name("cnfctl"))
TINY = [
    "algo=ppo",
    "train.episodes_per_epoch=2",
    "env.horizon=20",
    "train.n_envs=1",
    "train.eval_episodes=2",
    "train.progress=false",
]


def tiny(horizon: int) -> list[str]:
    """:data:`TINY` with episodes of ``horizon`` steps."""
    return [*(a for a in TINY if not a.startswith("env.horizon=")), f"env.horizon={horizon}"]


#: As root, drop the capabilities that bypass file permissions (a read-only file stays so).
UNPRIVILEGED = (
    ["setpriv", "--bounding-set=-dac_override,-dac_read_search"]
    if os.geteuid() == 0 and shutil.which("setpriv")
    else []
)


@dataclass
class Outcome:
    """What one case did: the command's exit code and output, what it left, and the verdict."""

    code: int | str = "-"
    lines: int = 0
    traceback: bool = False
    left: str = ""
    problems: list[str] = field(default_factory=list)

    def expect(self, condition: bool, problem: str) -> None:
        if not condition:
            self.problems.append(problem)

    def saw(self, proc: subprocess.CompletedProcess | tuple[int, str, str]) -> None:
        code, out, err = (
            proc if isinstance(proc, tuple) else (proc.returncode, proc.stdout, proc.stderr)
        )
        self.code = code
        self.lines = len([ln for ln in (out + err).splitlines() if ln.strip()])
        self.traceback = self.traceback or "Traceback" in out + err


CASES: dict[str, Callable[[Path], Outcome]] = {}


def case(fn: Callable[[Path], Outcome]) -> Callable[[Path], Outcome]:
    CASES[fn.__name__] = fn
    return fn


# ----------------------------------------------------------------------------- helpers


def env_of(tmp: Path) -> dict[str, str]:
    return {
        **os.environ,
        "MLFLOW_TRACKING_URI": f"sqlite:///{tmp}/m.db",
        "PYTHONWARNINGS": "ignore",
    }


def cli(tmp: Path, *args: str, prefix: Sequence[str] = (), timeout: float = 600):
    return subprocess.run(
        [*prefix, CNFCTL, *args],
        cwd=tmp,
        env=env_of(tmp),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def start(tmp: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [CNFCTL, *args],
        cwd=tmp,
        env=env_of(tmp),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for(tmp: Path, pattern: str, proc: subprocess.Popen, timeout: float = 300) -> Path:
    t0 = time.time()
    while time.time() - t0 < timeout:
        hits = sorted(tmp.glob(pattern))
        if hits:
            return hits[0]
        if proc.poll() is not None:
            raise RuntimeError(f"the command ended before {pattern} appeared")
        time.sleep(0.05)
    raise RuntimeError(f"{pattern} did not appear")


def runs_in(db: Path) -> list[tuple[str, str, str]]:
    """``(run id, status, role)`` of every run of a store (none if there is no store)."""
    if not db.is_file():
        return []
    with sqlite3.connect(db) as con:
        rows = con.execute(
            "select r.run_uuid, r.status, coalesce(t.value, '') from runs r left join tags t "
            "on t.run_uuid = r.run_uuid and t.key = 'cnfctl.role'"
        ).fetchall()
    return [(a, b, c) for a, b, c in rows]


def files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def describe(tmp: Path, before: set[str] = frozenset(), db: Path | None = None) -> str:
    """Runs by status (``RUNNING`` ones named), and the files and folders created."""
    db = db or tmp / "m.db"
    status = Counter(s for _, s, _ in runs_in(db))
    parts = [", ".join(f"{n} {s}" for s, n in sorted(status.items())) or "no run"]
    new = sorted(files(tmp) - set(before) - {"m.db", "m.db.lock"})
    tops = sorted(
        {p.split("/")[0] + ("/" if (tmp / p.split("/")[0]).is_dir() else "") for p in new}
    )
    parts.append("new: " + (", ".join(tops) if tops else "nothing"))
    return "; ".join(parts)


def one_line_error(out: Outcome, proc, needle: str, code: int = 2) -> None:
    out.saw(proc)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    out.expect(proc.returncode == code, f"exit {proc.returncode}, not {code}")
    out.expect(not out.traceback, "a traceback")
    out.expect(len(lines) == 1 and lines[0].startswith("error: "), f"{len(lines)} lines")
    out.expect(needle in proc.stderr, f"no '{needle}' in the message")


def refused(tmp: Path, args: Sequence[str], needle: str, prefix: Sequence[str] = ()) -> Outcome:
    """A bad input: one line, exit 2, no run, nothing created."""
    out, before = Outcome(), files(tmp)
    proc = cli(tmp, *args, prefix=prefix)
    one_line_error(out, proc, needle)
    out.left = describe(tmp, before)
    out.expect(not runs_in(tmp / "m.db"), "runs were created")
    out.expect(files(tmp) - before <= {"m.db.lock"}, "files were created")
    return out


def new_store(tmp: Path) -> None:
    """An empty, migrated store ``tmp/m.db`` (as a test copies one)."""
    import logging

    from mlflow.tracking import MlflowClient

    for name in ("mlflow", "alembic"):
        logging.getLogger(name).setLevel(logging.WARNING)
    MlflowClient(tracking_uri=f"sqlite:///{tmp}/m.db").search_experiments()


def finished_run(tmp: Path) -> Path:
    proc = cli(tmp, "train", *TINY, "train.epochs=1")
    if proc.returncode:
        raise RuntimeError(proc.stderr)
    (folder,) = (tmp / "runs" / "train" / "train").iterdir()
    return folder


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except (OSError, IndexError):
        return False


def descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            kids = (task / "children").read_text().split() if (task / "children").exists() else []
            out += [int(k) for k in kids]
            todo += [int(k) for k in kids]
    return out
