"""The README's store for many parallel jobs: a real ``mlflow server`` on a local port, eight tiny
trains against it through the local launcher (two workers). Every run ends FINISHED with every
epoch's metrics, its params and its artifacts on the server; nothing is lost."""

from __future__ import annotations

import csv
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from conftest import CNFCTL, QUICK_END, run_command

from cnfctl import tracking

# slow: ~5 min measured on 2 loaded cores (the server's start, two spawned workers, eight runs),
# too long beside the rest of `make test`; `make test-slow` runs it
pytestmark = [pytest.mark.filterwarnings("ignore::DeprecationWarning"), pytest.mark.slow]

EPOCHS = 2
TINY = [
    f"train.epochs={EPOCHS}",
    "train.episodes_per_epoch=2",
    "env.horizon=20",
    "train.n_envs=1",
    "train.eval_episodes=1",
    "train.eval_every=1",
    "train.progress=false",
    *QUICK_END,
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(tmp: Path, port: int) -> subprocess.Popen:
    """``mlflow server`` on 127.0.0.1:``port`` (SQLite ``tmp/server.db`` behind it, artifacts
    served by it), once it answers /health."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--host", "127.0.0.1", "--port", str(port)]
        + ["--backend-store-uri", f"sqlite:///{tmp}/server.db", "--workers", "1"]
        + ["--artifacts-destination", str(tmp / "server-artifacts")],
        cwd=tmp,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + 120
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2):  # noqa: S310
                return proc
        except OSError:
            assert proc.poll() is None and time.monotonic() < deadline, "server did not start"
            time.sleep(0.5)


def stop_server(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    os.killpg(proc.pid, sig)
    proc.wait(timeout=30)


@pytest.fixture()
def server(tmp_path: Path):
    """A started :func:`start_server`; its URL."""
    port = free_port()
    proc = start_server(tmp_path, port)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        stop_server(proc)


def test_eight_parallel_trains_against_an_mlflow_server(server: str, tmp_path: Path) -> None:
    work = tmp_path / "work"
    work.mkdir()
    env = {**os.environ, "MLFLOW_TRACKING_URI": server, "PYTHONWARNINGS": "ignore"}
    args = ["train", "seed=0..7", *TINY, "launcher=local", "launcher.jobs=2"]
    proc = run_command([CNFCTL, *args, f"tracking.uri={server}"], work, env, 600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    parent_id = proc.stdout.strip().splitlines()[-1].split(":", 1)[1].strip()

    tracking.configure(server)
    parent = tracking.get_run(parent_id)
    assert parent is not None and parent.info.status == "FINISHED"
    children = tracking.child_runs(parent)
    assert sorted(int(c.data.tags["seed"]) for c in children) == list(range(8))
    assert parent.data.metrics["seeds_done"] == 8 and parent.data.metrics["seeds_total"] == 8
    client_keys = {"epoch", tracking.TRAIN_RETURN, tracking.TRAIN_SUCCESS, tracking.SUCCESS}
    for child in children:
        assert child.info.status == "FINISHED", child.data.tags
        folder = Path(child.data.tags["cnfctl.run_dir"])
        with open(folder / "metrics.csv") as f:
            rows = list(csv.DictReader(f))
        assert len(rows) == EPOCHS
        assert tracking.logged_steps(child.info.run_id) == {int(r["env_steps"]) for r in rows}
        assert client_keys <= set(child.data.metrics)
        # every metric of the run folder's last row reached the server with its value
        for key, value in tracking.mlflow_names(rows[-1]).items():  # under MLflow's names
            if key != "env_steps" and value not in ("", "nan"):
                assert child.data.metrics[key] == pytest.approx(float(value)), key
        assert child.data.params["seed"] == child.data.tags["seed"]
        assert child.data.params["train.epochs"] == str(EPOCHS)
    arts = urllib.request.urlopen(  # noqa: S310 - localhost
        f"{server}/api/2.0/mlflow/artifacts/list?run_id={children[0].info.run_id}", timeout=10
    ).read()
    assert b"learning_curve.png" in arts and b"metrics.csv" in arts
