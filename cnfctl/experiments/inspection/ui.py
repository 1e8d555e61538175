"""`cnfctl ui`: the MLflow UI on the project's store, opening on the runs table.

:func:`serve` refuses a port already in use, readies the store
(:func:`cnfctl.tracking.prepare_ui`: every experiment marked as model training, with the
runs-table view ``cnfctl`` and the chart view ``cnfctl-charts`` of :func:`views`), starts
``mlflow ui`` bound to ``127.0.0.1`` in its own process group, says so every few seconds until
the server answers (about 5 s), then prints the URL of each experiment's runs table (``train``
first, then its chart view): only links that open a runs view. SIGTERM and SIGINT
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
#: The key of the chart view: the same columns and charts, the runs grouped by policy.
CHART_KEY = "cnfctl-charts"
#: The experiment tags that hold the views.
VIEW_TAG = f"mlflow.sharedViewState.{VIEW_KEY}"
CHART_TAG = f"mlflow.sharedViewState.{CHART_KEY}"
#: Query of the links :func:`serve` prints: the model-training side of the UI and a view.
LINK_QUERY = f"workflowType=machine_learning&viewStateShareKey={VIEW_KEY}"
CHART_QUERY = f"workflowType=machine_learning&viewStateShareKey={CHART_KEY}&compareRunsMode=CHART"
#: The columns of the views: what compares training runs and aggregates at a glance: the
#: final eval success (on an aggregate its mean and std over seeds) beside the held-out one,
#: the eval return beside the training return (MLflow orders metric columns by name:
#: :data:`cnfctl.tracking.SUCCESS`), and the seeds an aggregate has. Every header fits
#: MLflow's fixed column width (100 px, 13 characters) and every column a 1400 px window beside
#: the fixed ones (run name, created, duration); the run names say policy, learner, groups and
#: seed first, so no tag columns (the tags ``policy``, ``algo``, ``exploration``, ``seed``
#: filter and group), and the training success is in the charts.
VIEW_COLUMNS = (
    f"metrics.`{tracking.SUCCESS}`",
    f"metrics.`{tracking.HELDOUT}`",
    f"metrics.`{tracking.STD}`",
    f"metrics.`{tracking.RETURN}`",
    f"metrics.`{tracking.TRAIN_RETURN}`",
    "metrics.`seeds_done`",
)
#: The charts the chart view leads with, in a section of their own: success, then return
#: (MLflow lays out the other metrics' charts after them).
LEADING_CHARTS = (
    tracking.SUCCESS,
    tracking.HELDOUT,
    tracking.TRAIN_SUCCESS,
    tracking.RETURN,
    tracking.TRAIN_RETURN,
)
#: The chart view's grouping: MLflow's "Group by" on the tag ``policy`` (mean, min-max band).
GROUP_BY = {
    "aggregateFunction": "average",
    "groupByKeys": [{"mode": "tag", "groupByData": "policy"}],
}
#: MLflow's names of the sections its chart view puts other metrics in (by name).
MODEL_SECTION, SYSTEM_SECTION = "Model metrics", "System metrics"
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


def links(base: str, experiments: dict[str, str]) -> list[tuple[str, str]]:
    """``[(what, URL)]``: the runs table of each experiment in the view ``cnfctl`` (``train``
    first, ``Default`` left out), and after ``train``'s its chart view.

    >>> links("http://127.0.0.1:5000", {"train": "1", "Default": "0"})[0]
    ('train', 'http://127.0.0.1:5000/#/experiments/1/runs?workflowType=machine_learning&viewStateShareKey=cnfctl')
    >>> [what for what, _ in links("http://127.0.0.1:5000", {"demo": "2", "train": "1"})]
    ['train', 'train, charts', 'demo']
    """
    names = sorted((n for n in experiments if n != "Default"), key=lambda n: (n != "train", n))
    out = []
    for name in names:
        url = f"{base}/#/experiments/{experiments[name]}/runs?"
        out.append((name, url + LINK_QUERY))
        if name == "train":
            out.append(("train, charts", url + CHART_QUERY))
    return out


def line_chart(key: str, section: str) -> dict[str, Any]:
    """A line chart of MLflow 3.8's chart view (its ``RunsChartsLineCardConfig``, every key) of
    metric ``key`` against the step (env steps), in the section ``section``."""
    return {
        "uuid": f"cnfctl-{key}",
        "type": "LINE",
        "runsCountToCompare": 10,
        "metricSectionId": section,
        "deleted": False,
        "isGenerated": False,
        "metricKey": key,
        "selectedMetricKeys": [key],
        "lineSmoothness": 0,
        "xAxisScaleType": "linear",
        "scaleType": "linear",
        "range": {},
        "xAxisKey": "step",
        "selectedXAxisMetricKey": "",
        "yAxisKey": "metric",
        "yAxisExpressions": [],
        "ignoreOutliers": False,
        "useGlobalXaxisKey": True,
        "useGlobalLineSmoothing": True,
    }


def chart_layout() -> dict[str, Any]:
    """The views' chart layout: a first section with :data:`LEADING_CHARTS`, then MLflow's own
    two sections, which it fills with the other metrics' charts (matched by name)."""
    sections = [
        ("cnfctl-lead", "Success and return"),
        ("cnfctl-model", MODEL_SECTION),
        ("cnfctl-system", SYSTEM_SECTION),
    ]
    return {
        "compareRunCharts": [line_chart(k, "cnfctl-lead") for k in LEADING_CHARTS],
        "compareRunSections": [
            {
                "uuid": uuid,
                "name": name,
                "display": True,
                "isReordered": uuid == "cnfctl-lead",
                "deleted": False,
                "isGenerated": False,
            }
            for uuid, name in sections
        ],  # fmt: skip
        "isAccordionReordered": True,  # the sections stay in this order
        "chartsSearchFilter": "",
    }


def view_state(columns: tuple[str, ...] = VIEW_COLUMNS, grouped: bool = False) -> str:
    """The JSON of a runs view (MLflow 3.8's shared view state, every key of it: a missing one
    breaks the page): ``columns`` shown, sorted by the final eval success
    (:data:`cnfctl.tracking.SUCCESS`, best first: a run's own, an aggregate's mean over seeds),
    every run visible in the charts, the charts of :func:`chart_layout`; ``grouped``: the runs
    grouped by policy (:data:`GROUP_BY`)."""
    return json.dumps(
        {
            "searchFilter": "",
            "orderByKey": f"metrics.`{tracking.SUCCESS}`",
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
            "useGroupedValuesInCharts": True,
            "hideEmptyCharts": True,
            "groupBy": GROUP_BY if grouped else None,
            "groupsExpanded": {},
            "autoRefreshEnabled": True,
            "globalLineChartConfig": {
                "xAxisKey": "step",
                "lineSmoothness": 0,
                "selectedXAxisMetricKey": "",
            },
            **chart_layout(),
        }
    )


def views() -> dict[str, str]:
    """The experiment tags :func:`serve` sets: the runs-table view and the chart view."""
    return {VIEW_TAG: view_state(), CHART_TAG: view_state(grouped=True)}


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
    experiments = tracking.prepare_ui(views())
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
        say(f"starting the MLflow UI on {uri} (pid {proc.pid}; about 5 s) …")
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
    # runs views only: MLflow's home and experiments list lead to its GenAI welcome page (with
    # its telemetry notice) or to runs tables without the view
    say(f"MLflow UI up after {time.monotonic() - t0:.0f} s; its runs views:")
    for name, url in links(base, experiments):
        say(f"  {name}: {url}")
    say("Ctrl-C stops it.")
    return proc.wait()
