"""`cnfctl train … launcher=slurm` against a real Slurm cluster (docs/experiments.md, "Slurm").

Needs a cluster that answers `sbatch`/`sinfo`: `scripts/slurm-local.sh up` starts a one-node one
on this machine (`make test-slurm` does it when no cluster answers). Skipped without one.
Slow (about 8 minutes on 2 cores): a sweep as a job array; a job at its time limit and a job
requeued with `scontrol requeue` both checkpoint and resume in the same MLflow run, exactly as an
uninterrupted run; a job that dies is reported with its log; Ctrl-C cancels the jobs cleanly; no
warning is printed twice.

Slurm holds a requeued job back for about two minutes before it may start again; to keep the tests
short a helper thread lets such jobs of this test start once their previous run has left the node
(no job and no node COMPLETING, 5 s after the requeue at the earliest: `scontrol update
JobId=… StartTime=now`; sooner, slurmd refuses the job's revoked credential and the job FAILS).
"""

from __future__ import annotations

import contextlib
import re
import shutil
import signal
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
from conftest import CNFCTL, TINY, cli_env, run_cli

from cnfctl import tracking

pytestmark = [
    pytest.mark.slow,
    pytest.mark.filterwarnings("ignore::DeprecationWarning"),
]


def _cluster_problem() -> str | None:
    if shutil.which("sbatch") is None:
        return "Slurm's sbatch is not on PATH (scripts/slurm-local.sh up starts a local cluster)"
    try:
        proc = subprocess.run(
            ["sinfo", "-h", "-o", "%T"], capture_output=True, text=True, timeout=30
        )
    except (OSError, subprocess.SubprocessError) as exc:
        return f"sinfo failed ({exc})"
    if proc.returncode != 0:
        return f"no Slurm cluster answers (sinfo: {proc.stderr.strip()[:200]})"
    if not any(s.startswith(("idle", "mix", "alloc")) for s in proc.stdout.split()):
        return f"no Slurm node is up (sinfo: {proc.stdout.split()})"
    return None


_PROBLEM = _cluster_problem()
if _PROBLEM:
    pytestmark.append(pytest.mark.skip(reason=_PROBLEM))

#: ~80 s of training on 2 cores (more under load): longer than launcher.time=1 in any case
EPOCHS = 600
LONG = [*TINY, "policy=cnf_ti", "seed=0", f"train.epochs={EPOCHS}"]
TIMING = {"env_steps_per_s", "wall_clock_s", "rollout_s", "update_s", "wall_clock_total_s"}
NAME = "cnfctl-train"  # the Slurm job name of cnfctl's jobs


def train(tmp: Path, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return run_cli(tmp, "train", *args, timeout=timeout)


def start(tmp: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [CNFCTL, "train", *args],
        cwd=tmp,
        env=cli_env(tmp),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def client(tmp: Path):
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=f"sqlite:///{tmp}/mlflow.db")


def runs_of(tmp: Path) -> list:
    """The child runs (one per configuration) of the store's sweeps."""
    c = client(tmp)
    exp = c.get_experiment_by_name("train")
    return [
        r for r in c.search_runs([exp.experiment_id]) if r.data.tags.get("cnfctl.role") == "run"
    ]


def deterministic_rows(run: object) -> list[dict]:
    from cnfctl.runs import read_metrics_csv

    folder = Path(run.data.tags["cnfctl.run_dir"])  # type: ignore[attr-defined]
    return [
        {k: v for k, v in r.items() if k not in TIMING}
        for r in read_metrics_csv(folder / "metrics.csv")
    ]


def assert_each_epoch_once(tmp: Path, run: object, epochs: int) -> None:
    history = client(tmp).get_metric_history(run.info.run_id, "epoch")  # type: ignore[attr-defined]
    assert sorted(int(m.value) for m in history) == list(range(1, epochs + 1))


def assert_no_repeated_warnings(text: str) -> None:
    """(d) no warning twice, and nothing about sacct (this cluster has no accounting)."""
    assert "sacct" not in text, text
    warnings = [ln.strip() for ln in text.splitlines() if re.search(r"warn", ln, re.I)]
    twice = [ln for ln, n in Counter(warnings).items() if n > 1]
    assert not twice, text


def job_logs(tmp: Path) -> str:
    """Every job log of the test (for assertion messages)."""
    logs = sorted((tmp / "runs" / "submitit").rglob("*_log.*"))
    return "".join(f"\n== {p}\n{p.read_text()}" for p in logs)


def job_starts(tmp: Path) -> int:
    """How many times submitit started a job (all its logs; requeued jobs append to theirs)."""
    logs = (tmp / "runs" / "submitit").rglob("*_log.out")
    return sum(p.read_text().count("Starting with JobEnvironment") for p in logs)


def squeue_ids(*states: str) -> list[str]:
    out = subprocess.run(
        ["squeue", "-h", "-n", NAME, "-t", ",".join(states), "-o", "%i"],
        capture_output=True,
        text=True,
    ).stdout
    return out.split()


def wait_for(predicate, timeout: float = 240, what: str = "") -> None:
    end = time.time() + timeout
    while time.time() < end:
        if predicate():
            return
        time.sleep(0.3)
    raise AssertionError(f"timed out waiting for {what}")


def checkpoints(tmp: Path) -> list[Path]:
    return sorted((tmp / "runs" / "train").rglob("checkpoints/epoch_*"))


@contextlib.contextmanager
def requeued_jobs_start_soon():
    """Let this test's requeued jobs start 5 s after they were requeued (see the module doc)."""
    stop = threading.Event()

    def completing() -> bool:
        nodes = subprocess.run(["sinfo", "-h", "-N", "-o", "%T"], capture_output=True, text=True)
        return bool(squeue_ids("CG")) or "completing" in nodes.stdout

    def loop() -> None:
        first_seen: dict[str, float] = {}
        while not stop.is_set():
            out = subprocess.run(
                ["squeue", "-h", "-n", NAME, "-t", "PD", "-o", "%i %r"],
                capture_output=True,
                text=True,
            ).stdout
            for line in out.splitlines():
                job, reason = (line.split() + [""])[:2]
                if reason != "BeginTime":
                    continue
                first_seen.setdefault(job, time.time())
                if time.time() - first_seen[job] > 5 and not completing():
                    subprocess.run(
                        ["scontrol", "update", f"JobId={job}", "StartTime=now"],
                        capture_output=True,
                    )
                    first_seen.pop(job)
            stop.wait(1)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


@pytest.fixture(autouse=True)
def no_jobs_left_behind():
    """Whatever a test leaves in the queue is cancelled (and it must leave nothing)."""
    yield
    end = time.time() + 60  # a job whose result is in may still be exiting (COMPLETING)
    while (left := squeue_ids("PD", "R", "CG", "S")) and time.time() < end:
        time.sleep(1)
    if left:
        subprocess.run(["scancel", "-n", NAME], capture_output=True)
    assert not left, f"jobs left in the queue: {left}"


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> list[dict]:
    """The metrics of an uninterrupted serial run of the LONG configuration."""
    tmp = tmp_path_factory.mktemp("reference")
    proc = train(tmp, *LONG)
    assert proc.returncode == 0, proc.stderr
    (run,) = runs_of(tmp)
    return deterministic_rows(run)


# ----------------------------------------------------------------------------- the sweep


def test_a_sweep_runs_as_a_job_array_and_every_run_finishes(tmp_path):
    proc = train(
        tmp_path, "policy=cnf_ti,nn", "seed=0..1", "train.epochs=1", *TINY, "launcher=slurm"
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    kids = runs_of(tmp_path)
    assert sorted((r.data.tags["policy"], r.data.tags["seed"]) for r in kids) == [
        ("cnf_ti", "0"),
        ("cnf_ti", "1"),
        ("nn", "0"),
        ("nn", "1"),
    ]
    for r in kids:
        assert r.info.status == "FINISHED"
        assert {tracking.SUCCESS, tracking.RETURN, tracking.TRAIN_RETURN} <= set(r.data.metrics)
    (script,) = (tmp_path / "runs" / "submitit").rglob("*_submission.sh")
    text = script.read_text()
    assert "#SBATCH --array=0-3%4" in text  # one array task per run
    assert "#SBATCH --signal=B:USR2@90" in text and "\nexec " in text and "srun" not in text
    assert job_starts(tmp_path) == 4
    assert_no_repeated_warnings(proc.stdout + proc.stderr)


# ----------------------------------------------------------------------------- faults


def test_a_job_at_its_time_limit_checkpoints_requeues_and_resumes_the_same_run(tmp_path, reference):
    """launcher.time=1: USR2 before the limit (signal_delay_s is cut to 15 s), the run stops after
    its update, checkpoints, submitit requeues the job, which resumes the same MLflow run."""
    with requeued_jobs_start_soon():
        proc = train(
            tmp_path, *LONG, "launcher=slurm", "launcher.time=1", "launcher.max_timeouts=10"
        )
    assert proc.returncode == 0, proc.stdout + proc.stderr + job_logs(tmp_path)
    (run,) = runs_of(tmp_path)
    assert run.info.status == "FINISHED"
    assert int(run.data.tags["cnfctl.requeues"]) >= 1, job_logs(tmp_path)
    assert "time limit at epoch" in run.data.tags["cnfctl.note"]
    assert job_starts(tmp_path) == int(run.data.tags["cnfctl.requeues"]) + 1
    stopped_at = int(re.search(r"epoch (\d+)", run.data.tags["cnfctl.note"]).group(1))
    assert any(p.name == f"epoch_{stopped_at:04d}" for p in checkpoints(tmp_path))
    assert_each_epoch_once(tmp_path, run, EPOCHS)
    assert deterministic_rows(run) == reference  # as if it had never been interrupted
    assert_no_repeated_warnings(proc.stdout + proc.stderr)


def test_a_requeued_job_checkpoints_and_resumes_the_same_run(tmp_path, reference):
    """`scontrol requeue JOBID` (what preemption with requeue does): SIGTERM while Slurm puts the
    job back in the queue; the run checkpoints at once and the job's next start resumes it."""
    with requeued_jobs_start_soon():
        proc = start(tmp_path, *LONG, "launcher=slurm", "launcher.time=10")
        try:
            wait_for(lambda: len(checkpoints(tmp_path)) >= 2, what="two checkpoints")
            (job,) = squeue_ids("R")
            subprocess.run(["scontrol", "requeue", job], check=True)
            out, err = proc.communicate(timeout=400)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, out + err + job_logs(tmp_path)
    (run,) = runs_of(tmp_path)
    assert run.info.status == "FINISHED"
    assert run.data.tags.get("cnfctl.requeues") == "1", job_logs(tmp_path)
    assert "requeued by Slurm at epoch" in run.data.tags["cnfctl.note"]
    assert job_starts(tmp_path) == 2
    assert_each_epoch_once(tmp_path, run, EPOCHS)
    assert deterministic_rows(run) == reference
    assert_no_repeated_warnings(out + err)


def test_a_job_that_dies_is_reported_with_its_log_and_the_sweep_goes_on(tmp_path):
    """SIGKILL of one array task's process (as the OOM killer would): no result, no checkpoint
    of its last epochs; the sweep reports it FAILED with its log file, the other run finishes."""
    proc = start(
        tmp_path, *TINY, "policy=cnf_ti", "seed=0..1", "train.epochs=150", "launcher=slurm"
    )
    try:
        wait_for(
            lambda: len({p.parent.parent for p in checkpoints(tmp_path)}) == 2,
            what="a checkpoint of each run",
        )
        array = squeue_ids("R")[0].split("_")[0]
        subprocess.run(["scancel", "--signal=KILL", "--batch", f"{array}_0"], check=True)
        out, err = proc.communicate(timeout=400)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, out + err
    by_seed = {r.data.tags["seed"]: r for r in runs_of(tmp_path)}
    assert by_seed["0"].info.status == "FAILED"
    assert by_seed["1"].info.status == "FINISHED"
    note = next(ln for ln in out.splitlines() if ln.startswith(by_seed["0"].info.run_id + ":"))
    assert "FAILED" in note and "ended without a result" in note, note
    log = Path(note.split("log: ", 1)[1].strip())
    assert log.is_file() and log.parent.name == f"{array}_0", note
    assert by_seed["0"].data.tags["cnfctl.error"] in note
    assert_no_repeated_warnings(out + err)


def test_ctrl_c_cancels_the_jobs_which_checkpoint_and_end_killed(tmp_path):
    proc = start(tmp_path, *LONG, "launcher=slurm")
    try:
        wait_for(lambda: len(checkpoints(tmp_path)) >= 1, what="a checkpoint")
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out + err
    (run,) = runs_of(tmp_path)
    assert run.info.status == "KILLED"
    assert "stopped by SIGTERM at epoch" in out, out
    wait_for(lambda: not squeue_ids("PD", "R", "CG"), timeout=60, what="an empty queue")
    assert_no_repeated_warnings(out + err)


def test_settings_the_cluster_refuses_are_one_line_and_create_nothing(tmp_path):
    proc = train(tmp_path, *TINY, "train.epochs=1", "launcher=slurm", "launcher.partition=nope")
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith("error: Slurm refuses jobs with launcher.partition=nope"), line
    assert "invalid partition" in line.lower()
    assert not (tmp_path / "mlflow.db").exists() and not (tmp_path / "runs").exists()


def test_jobs_outlive_a_killed_sweep_and_are_not_resumed_twice(tmp_path):
    """The sweep's process dies (terminal closed): the job goes on and finishes its run; while it
    is queued or running, `--resume` refuses to start a second job on the same run."""
    proc = start(tmp_path, *TINY, "policy=cnf_ti", "seed=0", "train.epochs=150", "launcher=slurm")
    try:
        wait_for(lambda: len(checkpoints(tmp_path)) >= 1, what="a checkpoint")
        proc.kill()
        proc.communicate()
        (run,) = runs_of(tmp_path)
        again = train(tmp_path, "--resume", run.info.run_id, timeout=120)
        assert again.returncode == 2, again.stdout + again.stderr
        (line,) = again.stderr.strip().splitlines()
        assert f"run '{run.info.run_id}' is still RUNNING (Slurm job " in line, line
        wait_for(
            lambda: client(tmp_path).get_run(run.info.run_id).info.status == "FINISHED",
            what="the job to finish its run",
        )
    finally:
        if proc.poll() is None:
            proc.kill()
    assert_each_epoch_once(tmp_path, runs_of(tmp_path)[0], 150)
