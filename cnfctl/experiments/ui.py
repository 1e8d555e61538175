"""`cnfctl ui`: the MLflow UI on the project's store, opening on the runs table.

:func:`serve` refuses a port already in use, readies the store
(:func:`cnfctl.tracking.prepare_ui`: every experiment marked as model training, with the
runs-table view ``cnfctl`` of :func:`view_state`), starts ``mlflow ui`` bound to
``127.0.0.1`` in its own process group, says so every few seconds until the server answers
(it takes ~20 s), then prints the URL of each experiment's runs table. SIGTERM and SIGINT
(Ctrl-C) stop the server and every process it started (the whole process group, then whatever
of its descendants is left), and so does the server ending on its own. The server's own output
reaches the terminal (stderr) without the lines of :data:`QUIET`.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cnfctl import tracking
from cnfctl.errors import ConfigError

#: The key of the runs-table view :func:`serve` stores on every experiment (MLflow's shared
#: view state: ``#/experiments/<id>/runs?viewStateShareKey=<key>`` opens it).
VIEW_KEY = "cnfctl"
#: The experiment tag that holds that view.
VIEW_TAG = f"mlflow.sharedViewState.{VIEW_KEY}"
#: Query of the links :func:`serve` prints: the model-training side of the UI and the view.
LINK_QUERY = f"workflowType=machine_learning&viewStateShareKey={VIEW_KEY}"
#: The columns of that view: what compares training runs and sweeps at a glance. Every header
#: fits MLflow's fixed column width (about 14 characters): a run's final eval success is shown as
#: :data:`cnfctl.tracking.FINAL_SUCCESS` (``eval_success_rate`` would be cut).
VIEW_COLUMNS = (
    f"metrics.`{tracking.MEAN}`",
    f"metrics.`{tracking.STD}`",
    "metrics.`seeds_done`",
    f"metrics.`{tracking.FINAL_SUCCESS}`",
    "metrics.`success_rate`",
    "metrics.`return_mean`",
    "tags.`policy`",
    "tags.`algo`",
    "tags.`exploration`",
    "tags.`seed`",
    "attributes.`Duration`",
)
#: Seconds between two "still starting" lines.
TICK = 5.0
#: Lines of the server's start that tell a user of `cnfctl ui` nothing: the INFO log of its
#: database migrations (alembic), and notes on options `cnfctl ui` sets (the registry store, the
#: localhost-only binding). Everything else it prints (warnings, errors) is passed on.
QUIET = re.compile(
    r" INFO alembic\.|^Registry store URI not provided|^\[MLflow\] Security middleware enabled"
)


def forward(stream: Any, out: Any = None) -> None:
    """Copy the lines of ``stream`` to ``out`` (default stderr) until it ends, but :data:`QUIET`.

    >>> import io
    >>> sink = io.StringIO()
    >>> forward(io.StringIO("x INFO alembic.runtime.migration: Context\\nWARNING a\\n"), sink)
    >>> sink.getvalue()
    'WARNING a\\n'
    """
    out = sys.stderr if out is None else out
    for line in stream:
        if not QUIET.search(line):
            out.write(line)
            out.flush()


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


def view_state(columns: tuple[str, ...] = VIEW_COLUMNS) -> str:
    """The JSON of the runs-table view (MLflow 3.8's shared view state, every key of it: a
    missing one breaks the page): ``columns`` shown, sorted by the sweeps' mean final eval
    success (:data:`cnfctl.tracking.MEAN`, best first; parents only carry it, so they come
    first and the runs after them), every run visible in the charts."""
    return json.dumps(
        {
            "searchFilter": "",
            "orderByKey": f"metrics.`{tracking.MEAN}`",
            "orderByAsc": False,
            "startTime": "ALL",
            "lifecycleFilter": "Active",
            "modelVersionFilter": "All Runs",
            "datasetsFilter": [],
            "selectedColumns": list(columns),
            "runsExpanded": {},
            "runsPinned": [],
            "runsHidden": [],
            "runsVisibilityMap": {},
            "runsHiddenMode": "SHOW_ALL",
            "viewMaximized": False,
            "runListHidden": False,
            "isAccordionReordered": False,
            "useGroupedValuesInCharts": True,
            "hideEmptyCharts": True,
            "groupBy": None,
            "groupsExpanded": {},
            "autoRefreshEnabled": True,
            "globalLineChartConfig": {
                "xAxisKey": "step",
                "lineSmoothness": 0,
                "selectedXAxisMetricKey": "",
            },
        }
    )


def check_port_free(port: int) -> None:
    """Raise :class:`~cnfctl.errors.ConfigError` if something listens on ``127.0.0.1:port``
    (another `cnfctl ui`, maybe on another store: its health check would answer for ours)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server: TIME_WAIT is free
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            raise ConfigError(
                f"port={port} is in use on 127.0.0.1 ({exc.strerror}; another `cnfctl ui`?): "
                "stop it or choose another port=N"
            ) from None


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
    cmd = tracking.ui_command(uri, port)
    check_port_free(port)
    tracking.configure(uri)
    experiments = tracking.prepare_ui({VIEW_TAG: view_state()})
    base = f"http://127.0.0.1:{port}"
    env = {
        **os.environ,
        "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false",
        "PYTHONWARNINGS": "ignore",
        "MLFLOW_DISABLE_TELEMETRY": "true",  # no usage data sent from the server or the UI
        "DO_NOT_TRACK": "true",
    }
    previous = {s: signal.signal(s, _raise_stopped) for s in (signal.SIGTERM, signal.SIGINT)}
    proc = None
    try:
        proc = subprocess.Popen(  # noqa: S603
            cmd, env=env, start_new_session=True, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, bufsize=1, errors="replace",
        )  # fmt: skip
        threading.Thread(target=forward, args=(proc.stdout,), daemon=True).start()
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
    home = f"{base}/#/experiments?workflowType=machine_learning"  # not the GenAI welcome page
    say(f"MLflow UI: {home} (up after {time.monotonic() - t0:.0f} s; Ctrl-C stops it)")
    for name, url in links(base, experiments).items():
        say(f"  {name}: {url}")
    return proc.wait()
