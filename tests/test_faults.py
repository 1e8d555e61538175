"""Faults and concurrency through the real entry point (subprocesses): processes started together
on a new store, killed sweeps, unwritable outputs, broken and deleted stores, corrupt files,
diverged simulations, huge sweeps. Each case ends in a one-line error or a correct
result, and leaves nothing half-made behind."""

from __future__ import annotations

import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import CNFCTL, TINY, cli_env, run_command, shared_store
from conftest import wait_for_file as wait_for

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow

#: Run as root without the capabilities that bypass file permissions, so that a read-only file or
#: folder is read-only for the command too (as for any other user).
UNPRIVILEGED = (
    ["setpriv", "--bounding-set=-dac_override,-dac_read_search"]
    if os.geteuid() == 0 and shutil.which("setpriv")
    else []
)


env_of = cli_env


def run(
    tmp: Path, *args: str, timeout: float = 300, prefix=(), **env
) -> subprocess.CompletedProcess:
    return run_command([*prefix, CNFCTL, *args], tmp, env_of(tmp, **env), timeout)


def start(tmp: Path, *args: str, **env) -> subprocess.Popen:
    return subprocess.Popen(
        [CNFCTL, *args],
        cwd=tmp,
        env=env_of(tmp, **env),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def one_line_error(proc: subprocess.CompletedProcess, needle: str, code: int = 2) -> None:
    """Exit ``code``, no traceback, and stderr is the single line ``error: …needle…``."""
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == code, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], proc.stderr


def client(db: Path):
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=f"sqlite:///{db}")


def all_runs(db: Path) -> list:
    c = client(db)
    exps = [e.experiment_id for e in c.search_experiments()]
    return list(c.search_runs(exps, max_results=1000)) if exps else []


def n_runs(db: Path) -> int:
    if not db.exists():
        return 0
    with sqlite3.connect(db) as con:
        return con.execute("select count(*) from runs").fetchone()[0]


def parent_id(proc) -> str:
    out = proc.stdout if isinstance(proc.stdout, str) else ""
    line = [ln for ln in out.splitlines() if ln.startswith("parent run:")][-1]
    return line.split(":", 1)[1].strip()


# ----------------------------------------------------------------------------- 1. concurrency


@pytest.mark.slow
def test_four_trains_started_together_on_a_new_store_all_finish(tmp_path):
    db = tmp_path / "store" / "m.db"
    procs = [
        start(
            tmp_path,
            "train",
            *TINY,
            "train.epochs=1",
            f"seed={s}",
            f"tracking.uri=sqlite:///{db}",
            f"train.out={tmp_path}/t",
        )
        for s in range(4)
    ]
    outs = [p.communicate(timeout=900) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
        assert "Traceback" not in err and "alembic" not in err.lower(), err
    runs = all_runs(db)
    kids = [r for r in runs if r.data.tags.get("cnfctl.role") == "run"]
    assert len(runs) == 8 and len(kids) == 4  # a parent and a child per process
    assert {r.info.status for r in runs} == {"FINISHED"}
    assert sorted(r.data.tags["seed"] for r in kids) == ["0", "1", "2", "3"]
    for r in kids:  # every run complete: its final model and its one epoch of 2 x 20 steps
        final = json.loads((Path(r.data.tags["cnfctl.run_dir"]) / "final.json").read_text())
        assert final["env_steps"] == 40 and final["epochs"] == 1
    with sqlite3.connect(db) as con:  # one schema, migrated once: no alembic leftovers
        tables = [t for (t,) in con.execute("select name from sqlite_master where type='table'")]
        assert not [t for t in tables if t.startswith("_alembic_tmp")]
        assert con.execute("select count(*) from alembic_version").fetchone()[0] == 1
    rep = run(
        tmp_path,
        "report",
        "--experiment",
        "train",
        "--no-mlflow",
        "--out",
        "rep",
        MLFLOW_TRACKING_URI=f"sqlite:///{db}",
    )
    assert rep.returncode == 0, rep.stderr


# ----------------------------------------------------------------------------- 2. killed sweeps


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.slow
def test_sigkilled_local_sweep_leaves_no_worker_and_resumes_to_finished_runs(tmp):
    """SIGKILL of the launcher: its workers stop their runs (checkpoint, KILLED) and exit; the
    stdout/stderr pipes they share with it close; `--resume PARENT` finishes the sweep."""
    sweep = ["seed=0..2", "train.epochs=6", "train.checkpoint_every=1", *TINY, "launcher=local"]
    proc = start(tmp, "train", *sweep, "launcher.jobs=2")
    wait_for("runs/train/train/*/checkpoints/epoch_0001/state.json", tmp, proc)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=120)  # returns once every worker holding the pipes has exited
    runs = all_runs(tmp / "mlflow.db")
    (parent,) = [r for r in runs if r.data.tags.get("cnfctl.role") == "sweep"]
    kids = [r for r in runs if r.data.tags.get("cnfctl.role") == "run"]
    assert parent.info.status == "RUNNING" and len(kids) == 3
    pids = [int(r.data.tags["cnfctl.pid"]) for r in kids if "cnfctl.pid" in r.data.tags]
    assert len(pids) == 2 and not any(pid_alive(p) for p in pids)
    assert {r.info.status for r in kids if "cnfctl.pid" in r.data.tags} == {"KILLED"}
    res = run(tmp, "train", "--resume", parent.info.run_id, "launcher.jobs=2")
    assert res.returncode == 0, res.stderr
    c = client(tmp / "mlflow.db")
    assert c.get_run(parent.info.run_id).info.status == "FINISHED"
    for r in kids:
        assert c.get_run(r.info.run_id).info.status == "FINISHED"
        steps = [m.step for m in c.get_metric_history(r.info.run_id, "epoch")]
        assert steps == [40 * e for e in range(1, 7)]  # every epoch once


def _finished_sweep(tmp: Path) -> tuple[str, str]:
    proc = run(tmp, "train", *TINY, "train.epochs=1")
    assert proc.returncode == 0, proc.stderr
    parent = parent_id(proc)
    (child,) = [r for r in all_runs(tmp / "mlflow.db") if r.data.tags.get("cnfctl.role") == "run"]
    return parent, child.info.run_id


def test_resume_ends_a_parent_left_running_when_every_child_finished(tmp):
    """A launcher SIGKILLed after its last child finished leaves the parent RUNNING: `--resume`
    of the parent or of the child ends it FINISHED (and says so) instead of 'nothing to do'."""
    parent, child = _finished_sweep(tmp)
    c = client(tmp / "mlflow.db")
    for target in (parent, child):
        c.update_run(parent, status="RUNNING")  # what the SIGKILL leaves (its pid is gone)
        res = run(tmp, "train", "--resume", target)
        assert res.returncode == 0, res.stderr
        assert "Traceback" not in res.stderr and "is now FINISHED" in res.stderr
        assert c.get_run(parent).info.status == "FINISHED"
        assert child in res.stdout and "FINISHED" in res.stdout  # the summary table
    res = run(tmp, "train", "--resume", parent)  # ended: nothing left to do
    one_line_error(res, f"every run of sweep '{parent}' is FINISHED; nothing to resume")


def test_resume_refuses_a_run_whose_process_is_alive(tmp):
    proc = start(tmp, "train", *TINY, "train.epochs=100000", "train.checkpoint_every=1")
    try:
        first = wait_for("runs/train/train/*/checkpoints/epoch_0001/state.json", tmp, proc)
        run_id = first.parents[2].name
        res = run(tmp, "train", "--resume", run_id)
        one_line_error(res, f"run '{run_id}' is still RUNNING (pid {proc.pid}); stop it first")
        parent = client(tmp / "mlflow.db").get_run(run_id).data.tags["mlflow.parentRunId"]
        res = run(tmp, "train", "--resume", parent)
        one_line_error(res, f"sweep '{parent}' is still running (pid {proc.pid})")
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM
    assert client(tmp / "mlflow.db").get_run(run_id).info.status == "KILLED"


# ----------------------------------------------------------------------------- 3. outputs


def tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.mark.parametrize(
    "where,needle",
    [
        ("file", "train.out={tmp}/notes.txt is a file, not a folder"),
        ("inside_file", "train.out={tmp}/notes.txt/out is inside the file {tmp}/notes.txt"),
        ("read_only", "train.out={tmp}/ro/out is not writable (Permission denied in {tmp}/ro)"),
        ("proc", "tracking.artifact_root=/proc/x is not writable"),
    ],
)
def test_unwritable_output_locations_are_refused_before_anything_exists(tmp, where, needle):
    (tmp / "notes.txt").write_text("a file\n")
    (tmp / "ro").mkdir(mode=0o555)
    arg = {
        "file": f"train.out={tmp}/notes.txt",
        "inside_file": f"train.out={tmp}/notes.txt/out",
        "read_only": f"train.out={tmp}/ro/out",
        "proc": "tracking.artifact_root=/proc/x",
    }[where]
    before = tree(tmp)
    proc = run(tmp, "train", *TINY, arg, prefix=UNPRIVILEGED if where == "read_only" else ())
    one_line_error(proc, needle.format(tmp=tmp))
    assert n_runs(tmp / "mlflow.db") == 0
    assert tree(tmp) == before  # no run folder, no runs/ folder, no probe left


# ----------------------------------------------------------------------------- 4. the store


def test_read_only_store_is_one_line_and_leaves_nothing(tmp):
    (tmp / "mlflow.db").chmod(0o444)
    before = tree(tmp)
    proc = run(tmp, "train", *TINY, prefix=UNPRIVILEGED)
    one_line_error(proc, f"tracking store {tmp}/mlflow.db is read-only")
    assert tree(tmp) == before and n_runs(tmp / "mlflow.db") == 0


def test_store_deleted_mid_run_is_one_line_and_the_run_folder_is_kept(tmp):
    proc = start(tmp, "train", *TINY, "seed=0..1", "train.epochs=500", "train.checkpoint_every=1")
    ckpt = wait_for("runs/train/train/*/checkpoints/epoch_0002/state.json", tmp, proc)
    (tmp / "mlflow.db").unlink()
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2 and "Traceback" not in err, err
    errors = [ln for ln in err.splitlines() if ln.startswith("error: ")]
    assert errors == [
        f"error: the tracking store {tmp}/mlflow.db was deleted (or replaced) while cnfctl was "
        "using it; run folders and checkpoints are kept: restore the store and --resume"
    ]
    # the sweep's size, its launcher line, the setting it trains, the error
    assert len([ln for ln in err.splitlines() if ln.strip()]) <= 4, err
    folder = ckpt.parents[2]
    from cnfctl.runs import last_checkpoint, load_checkpoint

    state, _, rows = load_checkpoint(last_checkpoint(folder / "checkpoints"))
    assert state["epoch"] >= 2 and len(rows) == state["epoch"]  # every checkpoint whole
    assert "TrackingError" in (folder / "error.txt").read_text()
    assert (folder / "config.yaml").is_file() and (folder / "metrics.csv").is_file()


# ----------------------------------------------------------------------------- 5. corrupt files


@pytest.fixture(scope="session")
def finished_tree(tmp_path_factory, template_db) -> Path:
    """``<root>/runs/train/train/<run id>/``: one finished tiny run (tests copy ``root``)."""
    root = shared_store(tmp_path_factory, template_db, "finished")
    proc = run(root, "train", *TINY, "train.epochs=1")
    assert proc.returncode == 0, proc.stderr
    return root


def damage(path: Path, how: str) -> None:
    if how == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    else:
        path.write_text('{"policy": "cnf_ti", "seed": 0, "eval_succ')


@pytest.mark.xdist_group("finished_tree")  # one worker: the run is trained once
@pytest.mark.parametrize(
    "command,file",
    [
        ("play", "model.zip"),
        ("eval-offsets", "model.zip"),
        ("play", "final.json"),
        ("eval-offsets", "final.json"),
        ("report", "final.json"),
        ("report", "metrics.csv"),
    ],
)
def test_corrupt_run_files_are_one_line_errors(tmp_path, finished_tree, command, file):
    shutil.copytree(finished_tree, tmp_path, dirs_exist_ok=True)
    (folder,) = (tmp_path / "runs" / "train" / "train").iterdir()
    if file == "metrics.csv":
        (folder / file).write_text("epoch,env_steps,return_mean\n1,40,abc\n")
    else:
        damage(folder / file, "truncated" if file == "model.zip" else "garbled")
    args = {
        "play": ["play", str(folder), "env.horizon=20"],
        "eval-offsets": ["eval-offsets", "trials=1", "offsets=[0.05]", "env.horizon=20"],
        "report": ["report", "runs/train", "--no-mlflow", "--out", "rep"],
    }[command]
    before = n_runs(tmp_path / "mlflow.db")
    proc = run(tmp_path, *args, timeout=120)
    one_line_error(proc, f"{folder.name}/{file} is damaged")
    assert n_runs(tmp_path / "mlflow.db") == before  # no run of the failed command
    assert not (tmp_path / "rep").exists() and not (tmp_path / "runs" / "play").exists()


def test_resume_falls_back_from_a_damaged_last_checkpoint(tmp):
    budget = ["train.epochs=8", "train.checkpoint_every=1", *TINY]
    budget[budget.index("env.horizon=20")] = "env.horizon=40"  # slower epochs: time to kill
    proc = start(tmp, "train", *budget)
    first = wait_for("runs/train/train/*/checkpoints/epoch_0002/state.json", tmp, proc)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    folder, run_id = first.parents[2], first.parents[2].name
    assert not (folder / "final.json").exists(), "the run finished before it was killed"
    from cnfctl.runs import last_checkpoint

    last = last_checkpoint(folder / "checkpoints")
    damage(last / "model.zip", "truncated")
    epoch = int(last.name.split("_")[1])
    res = run(tmp, "train", "--resume", run_id)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    assert f"{last / 'model.zip'} is damaged" in res.stderr
    assert f"resuming from epoch_{epoch - 1:04d} instead of the damaged {last.name}" in res.stderr
    c = client(tmp / "mlflow.db")
    assert c.get_run(run_id).info.status == "FINISHED"
    assert [m.step for m in c.get_metric_history(run_id, "epoch")] == [80 * e for e in range(1, 9)]
    assert json.loads((folder / "final.json").read_text())["env_steps"] == 640
    from cnfctl.runs import read_metrics_csv

    assert [r["epoch"] for r in read_metrics_csv(folder / "metrics.csv")] == list(range(1, 9))


# ----------------------------------------------------------------------------- 6. divergence


def test_diverged_point_mass_simulation_fails_naming_dt(tmp):
    proc = run(tmp, "demo", "pointmass", "--dt", "0.5", "--steps", "200", "--out", "demo")
    one_line_error(proc, "the simulation diverged")
    assert "dt=0.5 is too large a step" in proc.stderr and "--dt" in proc.stderr
    assert n_runs(tmp / "mlflow.db") == 0  # no run at all, so none FINISHED
    assert not (tmp / "demo").exists() and not (tmp / "runs").exists()


ARS_TINY = [
    "algo=ars",
    "algo.n_delta=2",
    "algo.n_top=1",
    "train.episodes_per_epoch=4",
    "env.horizon=20",
    "train.eval_episodes=2",
    "train.progress=false",
]


@pytest.mark.parametrize("algo", ["ppo", "ars"])
def test_training_episodes_whose_physics_blows_up_are_counted_and_never_reach_the_update(tmp, algo):
    """``env.blowup_limit`` below the arms' coordinates: every episode's physics "blows up" at
    its first step and ends at its last finite state; the run counts them and stays finite."""
    budget = [*(TINY if algo == "ppo" else ARS_TINY), "train.epochs=2", "env.blowup_limit=0.45"]
    proc = run(tmp, "train", *budget)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    (r,) = [r for r in all_runs(tmp / "mlflow.db") if r.data.tags.get("cnfctl.role") == "run"]
    folder = Path(r.data.tags["cnfctl.run_dir"])
    from cnfctl.runs import read_metrics_csv

    rows = read_metrics_csv(folder / "metrics.csv")
    assert all(row["blowups"] == row["episodes"] > 0 for row in rows)  # every episode, counted
    total = int(sum(row["blowups"] for row in rows))
    assert json.loads((folder / "final.json").read_text())["blowups"] == total
    assert r.data.tags["cnfctl.blowups"] == str(total) and r.info.status == "FINISHED"
    assert f"the physics blew up in {total} training episode(s)" in proc.stderr
    import math

    keys = ["return_mean", "final_distance"] + (
        ["value_loss", "policy_loss"] if algo == "ppo" else []
    )
    assert all(math.isfinite(row[k]) for row in rows for k in keys)  # present, and finite
    import torch

    from cnfctl.learners.registry import load_policy

    model = load_policy(folder / "model.zip", algo)
    assert all(torch.isfinite(p).all() for p in model.policy.parameters())


# ----------------------------------------------------------------------------- 7. huge sweeps


def test_a_huge_sweep_is_refused_at_once_from_its_size(tmp):
    t0 = time.time()
    proc = run(tmp, "train", *TINY, "seed=0..1000000", "policy=cnf_n,nn", timeout=60)
    one_line_error(
        proc,
        "the sweep has 2000002 runs, more than launcher.max_runs=1000: split it, or raise "
        "launcher.max_runs=2000002 to run it",
    )
    assert time.time() - t0 < 30  # from the axes: no config of the 2 million is built
    assert n_runs(tmp / "mlflow.db") == 0 and not (tmp / "runs").exists()
    proc = run(tmp, "train", *TINY, "seed=0..2", "launcher.max_runs=2")
    one_line_error(proc, "the sweep has 3 runs, more than launcher.max_runs=2")


def test_a_sweep_prints_its_size_before_it_builds_the_configs(tmp):
    proc = run(tmp, "train", *TINY, "seed=0..2", "policy=cnf_n,nn", "train.epochs=0")
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert lines == [
        "sweep: 6 runs; checking their configs",
        "error: train.epochs=0 must be a positive integer",
    ]


# ----------------------------------------------------------------------------- 8. smaller ones


def test_empty_experiment_is_a_one_line_error(tmp):
    proc = run(tmp, "train", *TINY, "experiment=")
    one_line_error(proc, "experiment='' must be a name")
    assert n_runs(tmp / "mlflow.db") == 0 and not (tmp / "runs").exists()


@pytest.mark.parametrize(
    "args,needle",
    [
        (["train", "--resume", "0123456789abcdef"], "no run '0123456789abcdef': the tracking"),
        (["report", "--experiment", "nope"], "no finished training runs in sqlite:///"),
    ],
)
def test_looking_up_a_run_in_a_missing_store_does_not_create_it(tmp_path, args, needle):
    proc = run(tmp_path, *args)
    one_line_error(proc, needle)
    assert "does not exist" in proc.stderr
    assert sorted(tree(tmp_path)) == []  # no store file, no lock, no folder


def test_artifacts_follow_the_store_given_by_tracking_uri(tmp):
    store = tmp / "elsewhere" / "m.db"
    proc = run(tmp, "train", *TINY, "train.epochs=1", f"tracking.uri=sqlite:///{store}")
    assert proc.returncode == 0, proc.stderr
    exp = client(store).get_experiment_by_name("train")
    assert exp.artifact_location == (store.parent / "mlartifacts" / "train").as_uri()
    assert list((store.parent / "mlartifacts" / "train").rglob("model.zip"))
    assert not (tmp / "runs" / "mlartifacts").exists()


def test_restored_rows_keep_their_integers(tmp):
    """A resumed run writes the rows it restored from its checkpoint as they were (``2``, not
    ``2.0``): its metrics.csv is the same text as an uninterrupted run's, timings aside."""
    proc = start(tmp, "train", *TINY, "train.epochs=400", "train.checkpoint_every=1")
    first = wait_for("runs/train/train/*/checkpoints/epoch_0002/state.json", tmp, proc)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=120)
    folder = first.parents[2]
    import csv

    with (folder / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert rows and all(r["episodes"] == "2" and r["blowups"] == "0" for r in rows)
    from cnfctl.runs import last_checkpoint, read_metrics_csv, write_metrics_csv

    restored = read_metrics_csv(last_checkpoint(folder / "checkpoints") / "metrics.csv")
    write_metrics_csv(tmp / "again.csv", restored)
    assert (tmp / "again.csv").read_text() == (folder / "metrics.csv").read_text()


def test_no_pybullet_banner_before_an_environment_error(tmp):
    proc = run(tmp, "demo", "dualarm", "--offset", "5", "--out", "d")
    one_line_error(proc, "offset=5 m is unreachable")
    code = "import gymnasium, cnfctl.envs; gymnasium.make(cnfctl.envs.ENV_ID, offset=5).reset()"
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp, env=env_of(tmp)
    )
    assert proc.returncode == 1 and "offset=5 m is unreachable" in proc.stderr
    assert "pybullet build time" not in proc.stderr and "pybullet" not in proc.stdout


# ----------------------------------------------------------------------------- failure isolation


def test_a_run_that_crashes_mid_training_fails_alone_and_the_sweep_goes_on(tmp):
    """learning_rate=1e30 makes the first update's policy NaN: the run's second epoch raises in
    the environment (NaN forces); it ends FAILED with error.txt and its first checkpoint, and
    the next run of the sweep trains to the end."""
    sweep = [*TINY, "train.epochs=3", "train.checkpoint_every=1", "algo.learning_rate=1e30,3e-4"]
    proc = run(tmp, "train", *sweep)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    runs = all_runs(tmp / "mlflow.db")
    (parent,) = [r for r in runs if r.data.tags.get("cnfctl.role") == "sweep"]
    kids = {
        r.data.params["algo.learning_rate"]: r for r in runs if r.data.tags["cnfctl.role"] == "run"
    }
    crashed, fine = kids["1e+30"], kids["0.0003"]
    assert parent.info.status == "FAILED"
    assert crashed.info.status == "FAILED" and fine.info.status == "FINISHED"
    assert "action contains NaN" in crashed.data.tags["cnfctl.error"]
    assert f"{crashed.info.run_id}: FAILED — ValueError: action contains NaN" in proc.stdout
    folder = Path(crashed.data.tags["cnfctl.run_dir"])
    error = (folder / "error.txt").read_text()
    assert error.startswith("Traceback") and "ValueError: action contains NaN" in error
    assert (folder / "checkpoints" / "epoch_0001" / "state.json").is_file()
    assert not (folder / "final.json").exists()
    c = client(tmp / "mlflow.db")
    assert [m.step for m in c.get_metric_history(crashed.info.run_id, "epoch")] == [40]
    assert [m.step for m in c.get_metric_history(fine.info.run_id, "epoch")] == [40, 80, 120]
    assert {a.path for a in c.list_artifacts(crashed.info.run_id)} >= {"error.txt", "metrics.csv"}


@pytest.mark.slow
def test_a_local_worker_that_dies_fails_its_run(tmp):
    proc = start(tmp, "train", *TINY, "train.epochs=100000", "launcher=local", "launcher.jobs=1")
    wait_for("runs/train/train/*/checkpoints", tmp, proc)
    c, pid = client(tmp / "mlflow.db"), None
    while pid is None:
        (r,) = [r for r in all_runs(tmp / "mlflow.db") if r.data.tags.get("cnfctl.role") == "run"]
        pid = r.data.tags.get("cnfctl.pid")
        time.sleep(0.2)
    assert int(pid) != proc.pid  # the job runs in a worker process
    os.kill(int(pid), signal.SIGKILL)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1 and "Traceback" not in err, err
    run_ = c.get_run(r.info.run_id)
    assert run_.info.status == "FAILED" and "BrokenProcessPool" in run_.data.tags["cnfctl.error"]
    assert c.get_run(run_.data.tags["mlflow.parentRunId"]).info.status == "FAILED"
    assert f"{r.info.run_id}: FAILED — BrokenProcessPool" in out


def test_tune_stops_when_every_trial_of_a_round_failed(tmp):
    """A search space whose every setting makes training fail (learning rates that turn the
    policy into NaN): the first round fails, the study stops there (exit 1) instead of running
    every trial, and the parent run ends KILLED."""
    space = tmp / "space.yaml"
    space.write_text("params:\n  algo.learning_rate: {low: 1.0e+29, high: 1.0e+30, log: true}\n")
    proc = run(
        tmp,
        "tune",
        f"tune.space={space}",
        "tune.trials=5",
        "tune.budget=80",  # two epochs: the second one's rollout meets the NaN policy
        f"tune.out={tmp}/tune",
        f"tune.write_to={tmp}/tuned.yaml",
        f"train.out={tmp}/train",
        *[a for a in TINY if not a.startswith("train.progress")],
    )
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "trial 0: FAIL" in proc.stderr and "trial 1:" not in proc.stderr
    assert "every trial of the last round failed" in proc.stderr
    runs = all_runs(tmp / "mlflow.db")
    trials = [r for r in runs if r.data.tags.get("cnfctl.role") == "trial"]
    (parent,) = [r for r in runs if r.data.tags.get("cnfctl.role") == "tune"]
    assert len(trials) == 1 and trials[0].data.tags["tune.state"] == "FAIL"
    assert trials[0].info.status == "FAILED" and parent.info.status == "KILLED"
    assert not (tmp / "tuned.yaml").exists()  # no best trial, no tuned config


def test_tracking_retries_a_locked_store(tmp):
    """Another process holds the store's write lock for longer than SQLite waits (5 s): the
    command's first store call fails with "database is locked", is retried, and the run ends
    FINISHED."""
    import threading

    con = sqlite3.connect(tmp / "mlflow.db", isolation_level=None, check_same_thread=False)
    con.execute("BEGIN EXCLUSIVE")
    release = threading.Timer(12.0, con.rollback)
    release.start()
    t0 = time.time()
    try:
        proc = run(tmp, "train", *TINY, "train.epochs=1")
    finally:
        release.join()
        con.close()
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert time.time() - t0 > 12.0  # it did wait for the lock
    (r,) = [r for r in all_runs(tmp / "mlflow.db") if r.data.tags.get("cnfctl.role") == "run"]
    assert r.info.status == "FINISHED"


def test_retry_gives_up_on_errors_that_are_not_transient():
    from cnfctl.tracking import retry

    calls = []

    def flaky(fails: int, message: str):
        def fn():
            calls.append(message)
            if len(calls) <= fails:
                raise RuntimeError(message)
            return len(calls)

        return fn

    assert retry(flaky(2, "(sqlite3.OperationalError) database is locked"), first_wait=0) == 3
    calls.clear()
    with pytest.raises(RuntimeError, match="no such column"):
        retry(flaky(1, "no such column: x"), first_wait=0)
    assert len(calls) == 1  # not retried
    calls.clear()
    with pytest.raises(RuntimeError, match="locked"):
        retry(flaky(99, "database is locked"), attempts=4, first_wait=0)
    assert len(calls) == 4
