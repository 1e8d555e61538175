"""A tracking server killed in the middle of a training run: the run stops within the bounded
wait (``tracking.timeout``) with a one-line error that says how to continue, keeps every epoch
it trained (its last checkpoint is its last epoch), and `--resume` finishes it on the restarted
server with each epoch's metrics logged once, and without MLflow's own "View run" lines."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import time

import pytest
from conftest import CNFCTL, QUICK_END, TINY, wait_for_file
from test_mlflow_server import free_port, start_server, stop_server

from cnfctl.tracking.aggregates import TRAIN_SUCCESS  # the training success's MLflow name

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

TIMEOUT = 8  # tracking.timeout of the run [s]: long enough for a local server, short to wait out
EPOCHS = 12


def test_a_run_whose_server_dies_stops_within_the_wait_keeps_its_epochs_and_resumes(tmp):
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    env = {**os.environ, "MLFLOW_TRACKING_URI": url, "PYTHONWARNINGS": "ignore"}
    args = [*TINY, *QUICK_END, f"train.epochs={EPOCHS}", "train.checkpoint_every=1"]
    args += [f"tracking.uri={url}", f"tracking.timeout={TIMEOUT}"]
    server = start_server(tmp, port)
    try:
        proc = subprocess.Popen(
            [CNFCTL, "train", *args], cwd=tmp, env=env, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        ckpt = wait_for_file("runs/train/train/*/checkpoints/epoch_0002/state.json", tmp, proc)
    finally:
        stop_server(server, signal.SIGKILL)
    killed = time.monotonic()
    _, err = proc.communicate(timeout=600)
    waited = time.monotonic() - killed
    folder = ckpt.parents[2]
    run_id = folder.name
    errors = [ln for ln in err.splitlines() if ln.startswith("error: ")]
    assert proc.returncode != 0 and "Traceback" not in err, err
    assert len(errors) == 1 and f"cnfctl train --resume {run_id}" in errors[0], err
    assert err.strip().endswith(errors[0]) and len(errors[0]) < 400, err
    assert waited < 4 * TIMEOUT + 30, f"stopped {waited:.0f} s after the server died"
    with open(folder / "metrics.csv") as f:
        trained = len(list(csv.DictReader(f)))
    last = max(int(p.name.split("_")[1]) for p in (folder / "checkpoints").glob("epoch_*"))
    assert 2 <= trained == last < EPOCHS  # every epoch trained is checkpointed
    server = start_server(tmp, port)
    try:
        res = subprocess.run(
            [CNFCTL, "train", "--resume", run_id, f"tracking.uri={url}"], cwd=tmp, env=env,
            capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert res.returncode == 0, res.stderr
        assert "View run" not in res.stdout + res.stderr  # cnfctl prints its own links
        import mlflow

        client = mlflow.MlflowClient(url)
        steps = [m.step for m in client.get_metric_history(run_id, TRAIN_SUCCESS)]
        assert client.get_run(run_id).info.status == "FINISHED"
    finally:
        stop_server(server)
    assert len(steps) == len(set(steps)) == EPOCHS, steps
    assert (folder / "final.json").is_file()
