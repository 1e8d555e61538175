"""`cnfctl ui` on a small store, read through MLflow's REST API as the browser reads it: the
runs table opens on model training, the sweep parent carries its children's aggregate, the
runs are named by what distinguishes them, every group choice is a param, the finished runs
have their figures; SIGTERM stops the server and every process it started. Also: the
progress bar and the sweep's progress lines of the tiny sweep behind it."""

from __future__ import annotations

import json
import re
import signal
import socket
import sqlite3
import subprocess
import time
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import pytest
from conftest import CNFCTL, UI_TINY, cli_env, run_command

from cnfctl import tracking
from cnfctl.experiments.inspection.ui import VIEW_KEY, VIEW_TAG, alive, descendants, view_state

pytestmark = [
    pytest.mark.filterwarnings("ignore::DeprecationWarning"),
    # the sweep is shared with tests/test_ui_browser.py: one worker runs it once
    pytest.mark.xdist_group("ui"),
]

#: The sweep's budget (tests/conftest.py).
TINY = UI_TINY


def _env(tmp: Path) -> dict[str, str]:
    return cli_env(tmp, COLUMNS="200")


@pytest.fixture
def sweep(ui_sweep: dict) -> dict:
    """The session's sweep of two tiny runs (exploration=gains, seeds 0 and 1, progress bar on;
    tests/conftest.py)."""
    return ui_sweep


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rest(base: str, path: str, body: dict | None = None) -> dict:
    """GET (or POST ``body`` as JSON to) MLflow's REST API."""
    data = None if body is None else json.dumps(body).encode()
    # a GET with a JSON content type has its query ignored by MLflow 3.8 (it reads the empty body)
    headers = {} if body is None else {"Content-Type": "application/json"}
    req = urllib.request.Request(base + path, data=data, headers=headers)
    with urllib.request.urlopen(req, timeout=30) as r:  # noqa: S310 - localhost
        return json.loads(r.read())


def wait_for_line(proc: subprocess.Popen, prefix: str, timeout: float) -> list[str]:
    """The lines ``proc`` printed up to the first one starting with ``prefix``."""
    lines, t0 = [], time.monotonic()
    while time.monotonic() - t0 < timeout:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            break
        lines.append(line.rstrip("\n"))
        if line.startswith(prefix):
            return lines
    raise AssertionError(f"no line '{prefix}…' within {timeout} s: {lines}")


def test_ui_serves_the_runs_and_stops_every_process(sweep: dict) -> None:
    tmp, port = sweep["tmp"], free_port()
    proc = subprocess.Popen(
        [CNFCTL, "ui", f"tracking.uri=sqlite:///{tmp}/mlflow.db", f"port={port}"],
        cwd=tmp,
        env=_env(tmp),
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        lines = wait_for_line(proc, "MLflow UI up after", timeout=180)
        assert lines[0].startswith("starting the MLflow UI")  # a sign of life at once
        train_link = proc.stdout.readline().strip()
        base = f"http://127.0.0.1:{port}"
        exp = rest(base, "/api/2.0/mlflow/experiments/get-by-name?experiment_name=train")
        exp = exp["experiment"]
        tags = {t["key"]: t["value"] for t in exp["tags"]}
        assert tags[tracking.KIND_TAG] == tracking.KIND  # opens on runs, not GenAI traces
        assert view_state() == tags[VIEW_TAG]
        assert train_link == (
            f"train: {base}/#/experiments/{exp['experiment_id']}/runs?workflowType="
            f"machine_learning&viewStateShareKey={VIEW_KEY}"
        )
        found = rest(
            base, "/api/2.0/mlflow/runs/search", {"experiment_ids": [exp["experiment_id"]]}
        )
        check_runs(base, found["runs"], sweep["parent"], tmp / "mlflow.db")
        family = [proc.pid, *descendants(proc.pid)]
        assert len(family) >= 3  # cnfctl, mlflow ui, its server process
    finally:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=60)
    assert code == 128 + signal.SIGTERM
    time.sleep(0.5)
    assert not [p for p in family if alive(p)], "processes left after SIGTERM"
    with pytest.raises(OSError):
        urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2)  # noqa: S310


def check_runs(base: str, found: list[dict], parent_id: str, store: Path) -> None:
    """The parent's aggregate and the runs' names, params, metrics and artifacts, as the UI
    reads them."""
    runs = {r["info"]["run_id"]: r for r in found}
    parent = runs.pop(parent_id)
    budget = " ".join(o for o in TINY if not o.startswith("algo="))  # the label names it: ppo
    ptags = {t["key"]: t["value"] for t in parent["data"]["tags"]}
    assert ptags["cnfctl.title"] == f"cnf_ti ppo gains seeds 0,1 {budget}"
    assert parent["info"]["run_name"] == ptags["cnfctl.title"][:39] + "…"
    assert (ptags["policy"], ptags["algo"], ptags["exploration"]) == ("cnf_ti", "ppo", "gains")
    metrics = {m["key"]: m["value"] for m in parent["data"]["metrics"]}
    children = sorted(runs.values(), key=lambda r: r["info"]["run_name"])
    finals, heldouts = [], []
    for seed, child in enumerate(children):
        tags = {t["key"]: t["value"] for t in child["data"]["tags"]}  # the view's columns
        assert tags["cnfctl.title"] == f"cnf_ti ppo gains s{seed} {budget}"
        assert child["info"]["run_name"] == tags["cnfctl.title"][:39] + "…"
        params = {p["key"]: p["value"] for p in child["data"]["params"]}
        assert params["group.exploration"] == "gains" and params["group.algo"] == "ppo"
        assert params["group.policy"] == "cnf_ti" and params["seed"] == str(seed)
        assert (tags["policy"], tags["algo"], tags["exploration"]) == ("cnf_ti", "ppo", "gains")
        got = {m["key"]: m["value"] for m in child["data"]["metrics"]}
        # one name for the final eval success, the held-out one beside it
        assert not {"eval_success_rate", "final_success", "heldout_success_rate"} & set(got)
        finals.append(got[tracking.SUCCESS])
        heldouts.append(got[tracking.HELDOUT])
        assert {tracking.RETURN, tracking.TRAIN_RETURN, tracking.TRAIN_SUCCESS} <= set(got)
        assert tags["mlflow.note.content"].startswith(tags["cnfctl.title"])
        assert not re.search(r"\d\.\d{3}", tags["mlflow.note.content"])  # rounded
        arts = rest(base, f"/api/2.0/mlflow/artifacts/list?run_id={child['info']['run_id']}")
        assert {"learning_curve.png", "rollout.gif"} <= {f["path"] for f in arts["files"]}
    mean, std = sum(finals) / 2, abs(finals[0] - finals[1]) / 2
    assert metrics[tracking.SUCCESS] == pytest.approx(mean)
    assert metrics[tracking.STD] == pytest.approx(std)
    assert metrics[tracking.HELDOUT] == pytest.approx(sum(heldouts) / 2)
    assert metrics["seeds_done"] == 2 and metrics["seeds_total"] == 2
    assert ptags["eval_success"].startswith(f"{mean:.2f} ± {std:.2f} (2 of 2 seeds), held-out ")
    assert not re.search(r"\d\.\d{3}", ptags["mlflow.note.content"])  # rounded
    # the parent's history from the store (MLflow 3.8's REST get-history answered without
    # metrics for it, while the run's latest seeds_done above came through)
    with sqlite3.connect(store) as db:
        query = "SELECT step FROM metrics WHERE run_uuid = ? AND key = ?"
        history = [{"step": step} for (step,) in db.execute(query, (parent_id, "seeds_done"))]
        success = [step for (step,) in db.execute(query, (parent_id, tracking.SUCCESS))]
    assert sorted({int(m["step"]) for m in history}) == [1, 2]  # updated as each run finished
    assert set(success) == {80}  # at the env steps of the seeds' final evaluation (2 x 2 x 20)


def test_the_bars_show_the_epoch_just_finished_and_the_sweep_progress(sweep: dict) -> None:
    """Each bar's last line names the run k/N and shows ret=/succ= of its last epoch (not the
    one before) and eval=; after each run a line gives the runs done and the sweep's ETA."""
    from cnfctl.runs import read_metrics_csv

    err = sweep["stderr"].replace("\r", "\n")
    folders = sorted((sweep["tmp"] / "runs/train/train").iterdir(), key=lambda p: p.stat().st_mtime)
    for k, folder in enumerate(folders):
        last = read_metrics_csv(folder / "metrics.csv")[-1]
        bars = [ln for ln in err.splitlines() if ln.startswith(f"run {k + 1}/2") and "2/2" in ln]
        assert bars, err
        assert f"ret={last['return_mean']:.1f}" in bars[-1]
        assert f"succ={last['success_rate']:.2f}" in bars[-1]
        assert f"eval={last['eval_success_rate']:.2f}" in bars[-1]
        assert "epoch/s" in bars[-1] or "s/epoch" in bars[-1]
        assert "ep/s" not in bars[-1].replace("epoch/s", "")
    assert "sweep: run 1 of 2 FINISHED (1 done, 1 left, ETA " in err
    assert "sweep: run 2 of 2 FINISHED (2 done, 0 left)" in err


def test_aggregate_groups_configurations_and_counts_only_finished_runs() -> None:
    def run(label: str, status: str, value: float | None) -> SimpleNamespace:
        metrics = {} if value is None else {tracking.SUCCESS: value}
        return SimpleNamespace(
            info=SimpleNamespace(status=status),
            data=SimpleNamespace(tags={"cnfctl.label": label}, metrics=metrics),
        )

    stats = tracking.aggregate(
        [run("a", "FINISHED", 1.0), run("a", "FINISHED", 0.5), run("a", "RUNNING", 0.0)]
        + [run("b", "KILLED", 0.2), run("b", "SCHEDULED", None)]
    )
    a = {k: v for k, v in stats["a"].items() if k not in ("heldout", "return")}  # none logged
    assert a == {"mean": 0.75, "std": 0.25, "seeds_done": 2.0, "seeds": 3.0}
    assert stats["b"]["seeds_done"] == 0 and stats["b"]["seeds"] == 2
    assert tracking.aggregate_text(stats) == "a: 0.75 ± 0.25 (2 of 3 seeds)\nb: - (0 of 2 seeds)"


def test_ui_refuses_a_port_in_use_and_a_bad_port_in_one_line(tmp_path: Path) -> None:
    """A second `cnfctl ui` on a port in use says so at once (before any server starts, whose
    health check the other server would answer); a port out of range is named as typed."""
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        busy = run_command([CNFCTL, "ui", f"port={port}"], tmp_path, _env(tmp_path), 120)
    assert busy.returncode == 2, busy.stderr
    assert busy.stderr.startswith(f"error: port={port} is in use on 127.0.0.1")
    assert len(busy.stderr.splitlines()) == 1 and "MLflow UI" not in busy.stdout
    assert not (tmp_path / "mlflow.db").exists()  # refused before the store was touched
    bad = run_command([CNFCTL, "ui", "port=99999"], tmp_path, _env(tmp_path), 120)
    assert bad.returncode == 2
    assert bad.stderr == "error: port=99999 must be a port number in 1..65535\n"


def test_each_configuration_has_its_aggregate_run_ended_with_its_seeds(tmp: Path) -> None:
    """A sweep of two policies (no training: its runs written as a launcher would): an
    aggregate run per policy over that policy's FINISHED seeds only, ended with their roll-up;
    the parent pools nothing; resuming an aggregate run is a one-line error naming the parent."""
    from cnfctl.errors import ConfigError
    from cnfctl.experiments.launch.sweep import create_runs, prepare, resume

    uri = f"sqlite:///{tmp}/mlflow.db"
    overrides = ["policy=cnf_ti,nn", "seed=0,1", *TINY, f"tracking.uri={uri}", f"train.out={tmp}"]
    tracking.configure(uri)
    parent_id, jobs = create_runs(prepare(overrides, env_check=False), overrides, "cnfctl train")
    ends = {(0, "cnf_ti"): 1.0, (1, "cnf_ti"): 0.5, (0, "nn"): 0.25, (1, "nn"): None}
    for job in jobs:
        value = ends[(job.cfg["seed"], job.cfg["policy"]["name"])]
        if value is not None:
            tracking.log_metrics(job.run_id, {tracking.SUCCESS: value}, step=80)
        tracking.terminate(job.run_id, "FINISHED" if value is not None else "KILLED")
    tracking.update_parent(parent_id)
    parent = tracking.get_run(parent_id)
    holders = {h.data.tags["policy"]: h for h in tracking.child_runs(parent, aggregates=True)}
    assert len(tracking.child_runs(parent)) == 4 and sorted(holders) == ["cnf_ti", "nn"]
    assert holders["cnf_ti"].info.status == "FINISHED" and holders["nn"].info.status == "KILLED"
    cnf_ti, nn = holders["cnf_ti"].data.metrics, holders["nn"].data.metrics
    assert (cnf_ti[tracking.SUCCESS], cnf_ti[tracking.STD], cnf_ti["seeds_done"]) == (0.75, 0.25, 2)
    assert (nn[tracking.SUCCESS], nn["seeds_done"], nn["seeds_total"]) == (0.25, 1, 2)
    title = holders["nn"].data.tags["cnfctl.title"]
    assert title == f"nn · seeds 0,1 · ppo {' '.join(TINY[1:])}"
    assert holders["nn"].info.run_name == title[:39].rstrip() + "…"
    assert parent.info.status == "KILLED" and tracking.SUCCESS not in parent.data.metrics
    assert parent.data.tags["cnfctl.varies"] == "policy: cnf_ti, nn"
    assert parent.data.tags["eval_success"].startswith("cnf_ti: 0.75 ± 0.25 (2 of 2 seeds); nn: ")
    with pytest.raises(ConfigError, match=f"resume its sweep, --resume {parent_id}"):
        resume(holders["nn"].info.run_id, [f"tracking.uri={uri}"])
