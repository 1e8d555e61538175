"""`cnfctl ui`: the MLflow UI on the project's store, opening on the runs table.

:func:`serve` readies the store (:func:`cnfctl.tracking.prepare_ui`: every experiment marked as
model training, with the runs-table view ``cnfctl``), starts ``mlflow ui`` bound to
``127.0.0.1`` in its own process group, says so every few seconds until the server answers
(it takes ~20 s), then prints the URL of each experiment's runs table. SIGTERM and SIGINT
(Ctrl-C) stop the server and every process it started (the whole process group, then whatever
of its descendants is left), and so does the server ending on its own.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cnfctl import tracking

#: Query of the links :func:`serve` prints: the model-training side of MLflow 3's UI and the
#: view of :func:`cnfctl.tracking.prepare_ui`.
LINK_QUERY = f"workflowType=machine_learning&viewStateShareKey={tracking.VIEW_KEY}"
#: Seconds between two "still starting" lines.
TICK = 5.0


def links(base: str, experiments: dict[str, str]) -> dict[str, str]:
    """``{experiment: URL of its runs table}`` (the ``Default`` experiment left out).

    >>> links("http://127.0.0.1:5000", {"train": "1", "Default": "0"})
    {'train': 'http://127.0.0.1:5000/#/experiments/1/runs?workflowType=machine_learning&viewStateShareKey=cnfctl'}
    """
    return {
        name: f"{base}/#/experiments/{eid}/runs?{LINK_QUERY}"
        for name, eid in sorted(experiments.items())
        if name != "Default"
    }


def answers(url: str) -> bool:
    """Does the server at ``url`` answer its health check?"""
    try:
        with urllib.request.urlopen(url + "/health", timeout=2) as r:  # noqa: S310 - localhost
            return r.status == 200
    except OSError:
        return False


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (children, their children, …), from /proc."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, ValueError, IndexError):
            fields = stat.read_text().rsplit(")", 1)[1].split()
            children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def alive(pid: int) -> bool:
    """Is ``pid`` a live process (not a zombie)?"""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def stop(proc: subprocess.Popen, grace: float = 10.0) -> None:
    """Stop the server ``proc`` and all it started: SIGTERM to its process group and to every
    descendant, SIGKILL to what is left after ``grace`` seconds."""
    pids = [proc.pid, *descendants(proc.pid)]
    for sig in (signal.SIGTERM, signal.SIGKILL):
        with contextlib.suppress(OSError):
            os.killpg(proc.pid, sig)
        for pid in pids:
            with contextlib.suppress(OSError):
                os.kill(pid, sig)
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=0.2)
            if not any(alive(p) for p in pids):
                return


class _Stopped(Exception):
    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _raise_stopped(signum: int, frame: Any) -> None:  # noqa: ARG001
    raise _Stopped(signum)


def serve(uri: str, port: int, say: Callable[[str], None] = print) -> int:
    """Run the MLflow UI on ``uri`` at ``127.0.0.1:port`` until it ends or a signal stops it;
    return the exit code (128 + signal when stopped by one)."""
    tracking.configure(uri)
    experiments = tracking.prepare_ui()
    cmd = tracking.ui_command(uri, port)
    base = f"http://127.0.0.1:{port}"
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false", "PYTHONWARNINGS": "ignore"}
    previous = {s: signal.signal(s, _raise_stopped) for s in (signal.SIGTERM, signal.SIGINT)}
    proc = None
    try:
        proc = subprocess.Popen(cmd, env=env, start_new_session=True)  # noqa: S603
        say(f"starting the MLflow UI on {uri} (pid {proc.pid}; about 20 s) …")
        return _wait(proc, base, experiments, say)
    except _Stopped as exc:
        say(f"{signal.Signals(exc.signum).name}: stopping the MLflow UI")
        return 128 + exc.signum
    finally:
        for s in previous:  # a second Ctrl-C must not interrupt the stopping
            signal.signal(s, signal.SIG_IGN)
        if proc is not None:
            stop(proc)
        for s, h in previous.items():
            signal.signal(s, h)


def _wait(
    proc: subprocess.Popen, base: str, experiments: dict[str, str], say: Callable[[str], None]
) -> int:
    """Say how long the server has been starting until it answers, print its links, then wait
    for it to end."""
    t0, last = time.monotonic(), time.monotonic()
    while not answers(base):
        if proc.poll() is not None:
            say(f"error: the MLflow UI ended with code {proc.returncode} before it answered")
            return proc.returncode or 1
        if time.monotonic() - last >= TICK:
            last = time.monotonic()
            say(f"  … still starting ({last - t0:.0f} s)")
        time.sleep(0.5)
    say(f"MLflow UI: {base} (up after {time.monotonic() - t0:.0f} s; Ctrl-C stops it)")
    for name, url in links(base, experiments).items():
        say(f"  {name}: {url}")
    return proc.wait()
