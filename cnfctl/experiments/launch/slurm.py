"""``launcher=slurm`` on a real Slurm cluster: how jobs are submitted, stopped, requeued, watched.

What :func:`executor` submits (measured on a one-node Slurm 22.05, ``scripts/slurm-local.sh``):

- **python is the batch script** (``exec python -m submitit.core._submit …``, no ``srun``). Under
  ``srun``, Slurm's SIGTERM at a requeue, a preemption, ``scancel`` or the time limit reaches
  ``srun`` too, which answers it with SIGKILL to its task at once: the run could never checkpoint.
  As the batch script itself, the training process gets the SIGTERM and ``KillWait`` seconds
  (30 by default) to checkpoint.
- ``--signal=B:USR2@<launcher.signal_delay_s>``: USR2 that many seconds before the time limit
  (Slurm sends it up to ~30 s earlier still), to the batch script, i.e. to the training process
  (ignored until the process has its handler, instead of killing it).

What the job, :class:`TrainJob`, does with the signals (submitit's checkpointing protocol: a
callable with a ``checkpoint`` method that returns a :class:`submitit.helpers.DelayedSubmission`):

- **USR2** (time limit ahead), or **SIGTERM at the time limit**: the run stops after its current
  update and checkpoints, its MLflow run goes back to SCHEDULED, then submitit's own handler calls
  :meth:`TrainJob.checkpoint` and requeues the job (``scontrol requeue``); the requeued job calls
  :func:`cnfctl.experiments.launch.job.train_one` again on the same run id, which resumes from that
  checkpoint into the same MLflow run. After ``launcher.max_timeouts`` time limits the run ends
  KILLED (resumable with ``cnfctl train --resume``).
- **SIGTERM of a requeue or preemption** (``scontrol requeue``; Slurm has already put the job back
  in the queue: its restart count went up): checkpoint, SCHEDULED, exit without a result; the
  job runs again and resumes the same way.
- **SIGTERM of ``scancel``** (or anything else): checkpoint and end KILLED, as everywhere.

The sweep's process watches the jobs with ``sacct`` when it works; on a cluster without accounting
(``sacct``: "Slurm accounting storage is disabled") submitit's watcher would warn at every poll and
never see a job that died without writing its result (it would wait forever), so
:class:`SlurmWatcher` reads ``squeue`` instead. :func:`quiet_submitit_logging` prints each submitit
warning once, on stderr only.
"""

from __future__ import annotations

import functools
import logging
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import submitit
from submitit.core import logger as submitit_logger
from submitit.helpers import DelayedSubmission
from submitit.slurm.slurm import SlurmInfoWatcher

from cnfctl import tracking
from cnfctl.errors import ConfigError
from cnfctl.experiments.launch.job import train_one
from cnfctl.learners.loop import RunResult
from cnfctl.learners.stop import STOP, install_stop_handlers
from cnfctl.schema import LauncherSettings, TrainConfig

__all__ = [
    "SlurmWatcher",
    "TrainJob",
    "check_submission",
    "executor",
    "job_error",
    "log_path",
    "queued",
    "quiet_submitit_logging",
    "watch",
]

#: Slurm job states after which a job will not run again (squeue ``%T``).
FINAL_STATES = frozenset(
    {
        "BOOT_FAIL",
        "CANCELLED",
        "COMPLETED",
        "DEADLINE",
        "FAILED",
        "NODE_FAIL",
        "OUT_OF_MEMORY",
        "PREEMPTED_CANCELLED",
        "REVOKED",
        "TIMEOUT",
    }
)
#: Why a job's run stops when Slurm has requeued the job (``scontrol requeue``, preemption).
REQUEUED_BY_SLURM = "requeued by Slurm"
#: The state :class:`SlurmWatcher` gives a job that ``squeue`` no longer knows (ended and purged
#: after ``MinJobAge``).
GONE = "NOT_IN_QUEUE"


# ----------------------------------------------------------------------------- submission


def signal_delay_s(launcher: LauncherSettings) -> int:
    """Seconds before the time limit at which a job is told to checkpoint and requeue itself:
    ``launcher.signal_delay_s``, at most a quarter of ``launcher.time`` (so that a short time
    limit still leaves the job time to start before the signal comes)."""
    return max(1, min(int(launcher.signal_delay_s or 90), int(float(launcher.time or 0) * 15)))


def task_cpus(launcher: LauncherSettings) -> int:
    """The cpus a task asks for: ``launcher.cpus``, at least the jobs' ``train.workers``
    (``launcher.workers``; ``auto`` uses ``launcher.cpus``, cnfctl/envs/workers.py).

    >>> task_cpus(LauncherSettings(cpus=1, workers=4)), task_cpus(LauncherSettings(cpus=2))
    (4, 2)
    """
    workers = launcher.workers or "auto"
    return max(int(launcher.cpus or 1), 1 if workers == "auto" else int(workers))


def executor(launcher: LauncherSettings) -> Any:
    """The submitit executor of ``launcher.*``: Slurm (partition, time, cpus, mem, array
    parallelism = ``launcher.jobs``, python as the batch script, USR2 before the time limit) or,
    with ``launcher.cluster=local``, submitit's local executor (same job, subprocesses here)."""
    quiet_submitit_logging()
    folder = Path(str(launcher.folder)) / "%j"
    cluster = str(launcher.cluster)  # "slurm", or "local" (submitit's LocalExecutor)
    kwargs: dict[str, Any] = {}
    if cluster == "slurm":
        kwargs = {
            # the array executor submitit makes for map_array reuses this command line
            "slurm_python": "exec " + shlex.quote(sys.executable),
            "slurm_max_num_timeout": int(launcher.max_timeouts or 0),
        }
    ex = submitit.AutoExecutor(folder=folder, cluster=cluster, **kwargs)
    params: dict[str, Any] = {
        "name": "cnfctl-train",
        "timeout_min": int(launcher.time or 0),
        "cpus_per_task": task_cpus(launcher),
        "mem_gb": float(launcher.mem_gb or 0),
    }
    if cluster == "slurm":
        params["slurm_array_parallelism"] = launcher.jobs
        params["slurm_use_srun"] = False
        # a USR2 that comes before python has its handler is ignored, not fatal (the SIGTERM at
        # the time limit then does the same: checkpoint, requeue)
        params["slurm_setup"] = ["trap '' USR2"]
        params["slurm_additional_parameters"] = {"signal": f"B:USR2@{signal_delay_s(launcher)}"}
        if launcher.partition:
            params["slurm_partition"] = str(launcher.partition)
    ex.update_parameters(**params)
    return ex


def check_submission(launcher: LauncherSettings) -> None:
    """Would Slurm accept jobs with ``launcher.partition``, ``time``, ``cpus`` and ``mem_gb``?
    ``sbatch --test-only`` (nothing is submitted); a one-line ConfigError if not."""
    _check_submission(
        launcher.partition or None,
        int(launcher.time or 0),
        task_cpus(launcher),
        int(float(launcher.mem_gb or 0) * 1024),
    )


@functools.lru_cache(maxsize=16)
def _check_submission(partition: str | None, minutes: int, cpus: int, mem_mb: int) -> None:
    args = [f"--time={minutes}", f"--cpus-per-task={cpus}", f"--mem={mem_mb}M"]
    if partition:
        args.append(f"--partition={partition}")
    try:
        proc = subprocess.run(
            ["sbatch", "--test-only", *args, "--wrap=true"],
            capture_output=True,
            text=True,
            timeout=120,
        )
    except (OSError, subprocess.SubprocessError) as exc:
        raise ConfigError(f"launcher=slurm: sbatch --test-only failed ({exc})") from None
    if proc.returncode != 0:
        why = "; ".join(ln.strip() for ln in proc.stderr.splitlines() if ln.strip())
        settings = (
            f"launcher.partition={partition or 'null'} launcher.time={minutes} "
            f"launcher.cpus={cpus} launcher.mem_gb={mem_mb / 1024:g}"
        )
        raise ConfigError(f"Slurm refuses jobs with {settings}: {why or proc.returncode}")


def watch(jobs: list[Any]) -> list[Any]:
    """Let :class:`SlurmWatcher` follow these submitit Slurm jobs (local jobs are left alone)."""
    for job in jobs:
        if type(job).__name__ == "SlurmJob":
            job.watcher = _watcher()
    return jobs


def job_error(exc: BaseException) -> str:
    """The telling line of a submitit job error: the exception of its traceback, or the state
    of a job that ended without a result ("... has not produced any output (state: FAILED)")."""
    lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
    for ln in lines:
        if "has not produced any output" in ln:
            return "the job ended without a result " + ln.split("output", 1)[1].strip()
    tb = [ln for ln in lines if not ln.startswith(("-", "You can check", "or at paths", "- /"))]
    return (tb or [""])[-1]


def log_path(job: Any) -> str:
    """The log file of a submitit job (its stderr: tracebacks, warnings; stdout is beside it)."""
    try:
        return str(job.paths.stderr)
    except Exception:  # noqa: BLE001 - only for messages
        return "?"


# ----------------------------------------------------------------------------- the job


class TrainJob:
    """:func:`cnfctl.experiments.launch.job.train_one` as a submitit job that survives time limits,
    requeues and preemption in the same MLflow run (see the module doc). Picklable, stateless."""

    def __call__(self, cfg: TrainConfig, run_id: str) -> RunResult:
        requeue = signal.getsignal(signal.SIGUSR2)  # submitit's checkpoint_and_try_requeue
        if this_job():  # for `--resume`: this run is not to be resumed while its job is queued
            _tag(cfg, run_id, {"cnfctl.slurm_job": str(this_job())})
        install_stop_handlers()
        signal.signal(signal.SIGTERM, _on_sigterm)
        signal.signal(signal.SIGUSR2, _on_sigusr2)
        signal.signal(signal.SIGCONT, signal.SIG_DFL)  # Slurm sends it with every signal
        result = train_one(cfg, run_id)
        if result.status != "REQUEUED":
            return result
        if STOP.requeue == REQUEUED_BY_SLURM:  # the job is back in the queue: end, no result
            print(f"run {run_id}: checkpointed; Slurm requeued the job", file=sys.stderr)
            sys.stderr.flush()
            raise SystemExit(0)
        # our time limit: submitit calls self.checkpoint(), requeues the job and exits
        try:
            if not callable(requeue):
                raise RuntimeError("not running as a submitit job")
            requeue(STOP.signum or signal.SIGUSR2, None)
        except Exception as exc:  # noqa: BLE001 - e.g. timed out too many times
            text = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
            if "too many times" in text:
                text = f"launcher.max_timeouts={cfg.launcher.max_timeouts} reached"
            result.status = "KILLED"
            result.message = (
                f"stopped at the time limit at epoch {result.epochs}, not requeued ({text}); "
                f"continue it with: cnfctl train --resume {run_id}"
            )
            tracking.end_run(run_id, "KILLED", {"cnfctl.note": result.message}, force=True)
        return result

    def checkpoint(self, cfg: TrainConfig, run_id: str) -> Any:
        """The job to requeue: the same call; ``train_one`` resumes from the run's checkpoint."""
        return DelayedSubmission(self, cfg, run_id)


def _tag(cfg: TrainConfig, run_id: str, tags: dict[str, str]) -> None:
    tracking.configure(cfg.tracking.uri, cfg.tracking.artifact_root, cfg.tracking.timeout)
    tracking.set_tags(run_id, tags)


def this_job() -> str | None:
    """This process's Slurm job (``ARRAY_TASK`` for an array task), None outside a Slurm job."""
    if os.environ.get("SUBMITIT_EXECUTOR") != "slurm" or "SLURM_JOB_ID" not in os.environ:
        return None
    array, task = os.environ.get("SLURM_ARRAY_JOB_ID"), os.environ.get("SLURM_ARRAY_TASK_ID")
    return f"{array}_{task}" if array and task else os.environ["SLURM_JOB_ID"]


def queued(run: Any) -> bool:
    """Is the Slurm job of this not-ended run (tag ``cnfctl.slurm_job``) still pending, running
    or requeued? Then the run must not be resumed a second time (False if Slurm cannot say)."""
    job = run.data.tags.get("cnfctl.slurm_job")
    if run.info.status not in ("RUNNING", "SCHEDULED") or not job or not shutil.which("squeue"):
        return False
    try:
        proc = subprocess.run(
            ["squeue", "--noheader", "--array", f"--jobs={job}", "--format=%i|%j|%T"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    except (OSError, subprocess.SubprocessError):
        return False
    for line in proc.stdout.splitlines():
        jid, name, state = (line.strip().split("|") + ["", ""])[:3]
        if jid == job and name == "cnfctl-train" and state not in FINAL_STATES:
            return True
    return False


def _on_sigusr2(signum: int, frame: Any) -> None:
    if STOP.signum is None:
        STOP.requeue = "time limit"
    STOP.handler(signum, frame)


def _on_sigterm(signum: int, frame: Any) -> None:
    why = slurm_stop_reason()
    if STOP.signum is None or STOP.requeue:
        STOP.requeue = why  # a scancel after USR2 wins: no requeue then
    STOP.handler(signum, frame)


def slurm_stop_reason() -> str | None:
    """Why Slurm sends this job SIGTERM: :data:`REQUEUED_BY_SLURM` (``scontrol requeue``,
    preemption: its restart count went up), ``"time limit"``, or None (``scancel``, anything
    else; and outside a Slurm job)."""
    if this_job() is None:
        return None
    info = job_info(os.environ["SLURM_JOB_ID"])
    try:
        restarts = int(info.get("Restarts", "0"))
    except ValueError:
        restarts = 0
    if restarts > int(os.environ.get("SLURM_RESTART_COUNT", "0") or 0):
        return REQUEUED_BY_SLURM
    if info.get("Reason") == "TimeLimit" or info.get("JobState") == "TIMEOUT":
        return "time limit"
    return None


def job_info(job_id: str) -> dict[str, str]:
    """``scontrol show job -o JOB_ID`` as a dict ({} if it fails)."""
    try:
        out = subprocess.run(
            ["scontrol", "show", "job", "-o", str(job_id)],
            capture_output=True,
            text=True,
            timeout=20,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return {}
    return dict(re.findall(r"(\w+)=(\S*)", out))


# ----------------------------------------------------------------------------- watching


@functools.lru_cache(maxsize=1)
def sacct_works() -> bool:
    """Does ``sacct`` answer on this cluster (accounting enabled)?"""
    try:
        proc = subprocess.run(
            ["sacct", "--noheader", "-X", "-j", "1", "-o", "JobID"],
            capture_output=True,
            timeout=60,
        )
    except (OSError, subprocess.SubprocessError):
        return False
    return proc.returncode == 0


class SlurmWatcher(SlurmInfoWatcher):
    """submitit's job-state watcher, with ``squeue`` where ``sacct`` does not work.

    A job ``squeue`` no longer lists is ended (state :data:`GONE`); a job is done once its
    state is final (:data:`FINAL_STATES`), so a job that died without writing its result
    (SIGKILL, node failure) ends the wait instead of hanging it.
    """

    def __init__(self, delay_s: int = 30) -> None:
        super().__init__(delay_s=delay_s)
        self.squeue: bool | None = None  # decided at the first update

    def _make_command(self) -> list[str] | None:
        command = super()._make_command()  # sacct ... -j ID -j ID ...
        if command is None or not self.squeue:
            return command
        ids = [command[i + 1] for i, arg in enumerate(command) if arg == "-j"]
        return [
            "squeue",
            "--noheader",
            "--array",
            "--states=all",
            "--format=%i|%T|%N",
            "--jobs=" + ",".join(sorted(ids)),
        ]

    def update(self) -> None:
        if self.squeue is None:
            self.squeue = not sacct_works()
        if not self.squeue:
            super().update()  # sacct; its warnings are printed once (quiet_submitit_logging)
            return
        command = self._make_command()
        if command is None:
            return
        self._num_calls += 1
        try:
            proc = subprocess.run(command, capture_output=True, text=True, timeout=60)
        except (OSError, subprocess.SubprocessError) as exc:
            submitit_logger.get_logger().warning(f"squeue failed ({exc}); job states unknown")
            return
        if proc.returncode != 0 and "Invalid job id" not in proc.stderr:
            submitit_logger.get_logger().warning(
                f"squeue failed: {proc.stderr.strip() or proc.returncode}; job states unknown"
            )
            return
        info = self.read_squeue(proc.stdout)
        for job_id in self._registered - self._finished:
            self._info_dict[job_id] = info.get(job_id, {"JobID": job_id, "State": GONE})
        self._last_status_check = time.time()
        for job_id in self._registered - self._finished:
            if self.is_done(job_id, mode="cache"):
                self._finished.add(job_id)

    @staticmethod
    def read_squeue(text: str) -> dict[str, dict[str, str]]:
        out: dict[str, dict[str, str]] = {}
        for line in text.splitlines():
            parts = line.strip().split("|")
            if len(parts) >= 2 and parts[0]:
                out[parts[0]] = {"JobID": parts[0], "State": parts[1], "NodeList": parts[-1]}
        return out

    def is_done(self, job_id: str, mode: str = "standard") -> bool:
        if not self.squeue:
            return super().is_done(job_id, mode=mode)
        state = self.get_state(job_id, mode=mode).split()[0].upper()
        return state in FINAL_STATES or state == GONE


@functools.lru_cache(maxsize=1)
def _watcher() -> SlurmWatcher:
    return SlurmWatcher()


# ----------------------------------------------------------------------------- logging


class _Once(logging.Filter):
    """Let each distinct message through once (``Call #N - `` prefixes ignored)."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return True
        key = re.sub(r"^Call #\d+ - ", "", record.getMessage())
        if key in self.seen:
            return False
        self.seen.add(key)
        return True


def _below_warning(record: logging.LogRecord) -> bool:
    return record.levelno < logging.WARNING


def quiet_submitit_logging() -> None:
    """In the process that submits and watches: every submitit warning once, on stderr only
    (submitit prints warnings to stdout and stderr both)."""
    log = logging.getLogger("submitit")
    if any(isinstance(f, _Once) for f in log.filters):
        return
    log.addFilter(_Once())
    for handler in log.handlers:
        if handler.get_name() == "submitit_out":  # submitit's stdout handler (every level)
            handler.addFilter(_below_warning)
