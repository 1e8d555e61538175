"""Launchers: run jobs serially, in local worker processes, or on Slurm (submitit).

- :func:`run_jobs` runs training jobs (:class:`Job`: a resolved config and its tracked run)
  through ``launcher.name``: ``serial`` (in this process), ``local`` (``launcher.jobs`` worker
  processes, ``ProcessPoolExecutor`` with spawn/forkserver) or ``slurm`` (submitit;
  ``launcher.cluster=local`` runs the same path through submitit's local executor). Every
  launcher calls :func:`cnfctl.experiments.launch.job.train_one`; a stop (SIGTERM / Ctrl-C)
  reaches the running jobs, which checkpoint and end KILLED, and jobs not started end KILLED; a
  worker that dies ends its run FAILED.
- :func:`map_calls` fans out plain picklable calls the same ways (the cells of
  ``cnfctl eval-offsets``, the trials of ``cnfctl tune``).
- :func:`validate_launcher` checks the ``launcher`` group (its fields and keys:
  :class:`~cnfctl.schema.LauncherSettings`; then what needs the machine: Slurm's commands, a
  submission the cluster accepts).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cnfctl import runs, tracking
from cnfctl.errors import ConfigError, require, require_choice
from cnfctl.experiments.launch.job import train_one
from cnfctl.learners.loop import RunResult
from cnfctl.learners.stop import STOP, graceful_stop, install_stop_handlers
from cnfctl.schema import LauncherSettings, TrainConfig, settings_of
from cnfctl.schema.fields import check_fields
from cnfctl.schema.train import LAUNCHERS

__all__ = [
    "LAUNCHERS",
    "Job",
    "launcher_settings",
    "map_calls",
    "run_jobs",
    "submitit_executor",
    "validate_launcher",
]


@dataclass
class Job:
    """One training job: its typed config, its tracked run and its place in the sweep."""

    cfg: TrainConfig
    run_id: str
    index: int
    overrides: list[str] = field(default_factory=list)


def launcher_settings(launcher: LauncherSettings | Mapping[str, Any]) -> LauncherSettings:
    """``launcher`` typed: settings as they are; a mapping (a DictConfig, or a dict naming only
    some keys) over the defaults of its option, ``conf/launcher/<name>.yaml``."""
    from omegaconf import DictConfig, OmegaConf

    from cnfctl.config import load_defaults

    if isinstance(launcher, LauncherSettings):
        return launcher
    given = OmegaConf.to_container(launcher) if isinstance(launcher, DictConfig) else launcher
    assert isinstance(given, Mapping)
    require_choice("launcher.name", given.get("name"), LAUNCHERS)
    data = {**load_defaults(f"launcher/{given['name']}"), **given}
    return settings_of(LauncherSettings, data, "launcher.")


def validate_launcher(launcher: LauncherSettings | Mapping[str, Any]) -> LauncherSettings:
    """Check ``launcher.*`` (one-line :class:`ConfigError`): its fields and the keys of its
    option (:meth:`LauncherSettings.check <cnfctl.schema.LauncherSettings.check>`), then, for
    Slurm, what needs the machine: sbatch and srun on PATH, a submission the cluster accepts.
    Returns the typed launcher."""
    launcher = launcher_settings(launcher)
    check_fields(launcher, "launcher.")
    launcher.check()
    if launcher.name == "slurm" and launcher.cluster == "slurm":
        require(
            shutil.which("sbatch") is not None and shutil.which("srun") is not None,
            "launcher=slurm needs Slurm's sbatch and srun, which are not on PATH "
            "(launcher.cluster=local runs the same path on this machine)",
        )
        from cnfctl.experiments.launch import slurm

        slurm.check_submission(launcher)  # partition, time, cpus, mem the cluster accepts
    return launcher


# ----------------------------------------------------------------------------- launchers


#: Called in the launching process with every job that ran and its result (e.g. to log the
#: run's figures and update its sweep's aggregate).
OnResult = Callable[[Job, RunResult], None]


def duration(seconds: float) -> str:
    """``1:02:03`` (or ``4:05`` under an hour).

    >>> duration(3723.4), duration(245)
    ('1:02:03', '4:05')
    """
    m, s = divmod(round(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class SweepProgress:
    """A sweep's progress across its runs: "run k of N" for each run's bar, and after each run
    a line on stderr with the runs done and the ETA of the whole sweep (elapsed time per run
    done so far, times the runs left: with parallel workers that is their joint pace)."""

    def __init__(self, jobs: Sequence[Job], on_result: OnResult | None = None) -> None:
        self.total, self.done, self.on_result = len(jobs), 0, on_result
        self.t0 = time.monotonic()

    def eta(self) -> str:
        """The ETA of the runs left ('' before the first run has ended)."""
        if not self.done:
            return ""
        return duration((time.monotonic() - self.t0) / self.done * (self.total - self.done))

    def desc(self, job: Job) -> str | None:
        """The progress bar's prefix of ``job``: ``run k/N`` (with the sweep ETA once known);
        None for a single run."""
        if self.total < 2:
            return None
        eta = self.eta()
        return f"run {job.index + 1}/{self.total}" + (f", sweep ETA {eta}" if eta else "")

    def ended(self, job: Job, result: RunResult, ran: bool = True) -> None:
        """Count ``job``'s end; call ``on_result`` for a job that ran (its errors are reported,
        never raised: a figure must not stop a sweep); print the sweep's progress."""
        self.done += 1
        if ran and self.on_result is not None:
            try:
                self.on_result(job, result)
            except Exception as exc:  # noqa: BLE001 - bookkeeping after the run
                print(
                    f"warning: after run {job.run_id}: {type(exc).__name__}: {exc}", file=sys.stderr
                )
        if self.total > 1 and ran:
            left = self.total - self.done
            eta = f", ETA {self.eta()}" if left and not STOP.requested() else ""
            print(
                f"sweep: run {job.index + 1} of {self.total} {result.status} "
                f"({self.done} done, {left} left{eta})",
                file=sys.stderr,
                flush=True,
            )


def _run_serial(jobs: list[Job], progress: SweepProgress) -> list[RunResult]:
    results = []
    with graceful_stop():
        for job in jobs:
            result = train_one(job.cfg, job.run_id, position=None, desc=progress.desc(job))
            results.append(result)
            progress.ended(job, result, ran=result.message != "stopped before it started")
    return results


_WORKER_SLOT: int | None = None
#: Set in a local worker while it runs a job, and once its launcher process is gone.
_BUSY, _ORPHANED = threading.Event(), threading.Event()
#: How often a local worker checks that its launcher process is alive [s].
PARENT_POLL_S = 0.5


def _worker_init(counter: Any, stop: Any, launcher_pid: int) -> None:
    """Local worker processes: stop handlers for life (and the parent's stop event); a fixed
    progress-bar row per worker; death with the launcher (:func:`_watch_launcher`)."""
    global _WORKER_SLOT
    install_stop_handlers(stop)
    with counter.get_lock():
        _WORKER_SLOT = counter.value
        counter.value += 1
    _watch_launcher(launcher_pid)


def _watch_launcher(launcher_pid: int) -> None:
    """A worker dies with its launcher process (a SIGKILLed `cnfctl train`): a daemon thread
    notices that the worker's parent changed (it is re-parented; with forkserver, the fork server
    exits with the launcher) or the launcher is gone; a run in progress then stops as on SIGTERM
    (checkpoint, KILLED) and the worker exits after it; an idle worker exits at once."""
    parent = os.getppid()

    def gone() -> bool:
        if os.getppid() != parent:
            return True
        try:
            os.kill(launcher_pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            pass
        return False

    def watch() -> None:
        while not gone():
            time.sleep(PARENT_POLL_S)
        _ORPHANED.set()
        STOP.request(signal.SIGTERM)
        if not _BUSY.is_set():
            os._exit(1)

    threading.Thread(target=watch, name="cnfctl-watch-launcher", daemon=True).start()


def _local_job(cfg: TrainConfig, run_id: str, desc: str | None = None) -> RunResult:
    return _busy_call(train_one, cfg, run_id, position=_WORKER_SLOT, desc=desc)


def _busy_call(fn: Any, *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` in a local worker, which exits after it if its launcher died."""
    _BUSY.set()
    try:
        return fn(*args, **kwargs)
    finally:
        _BUSY.clear()
        if _ORPHANED.is_set():  # nobody waits for the result (a run has ended), so go
            os._exit(1)


@contextlib.contextmanager
def _signals_ignored() -> Any:
    """Ignore SIGINT/SIGTERM while worker processes are spawned: a spawned interpreter inherits
    "ignored" and keeps it until its initializer installs the stop handlers, so a Ctrl-C that hits
    a worker while it is still importing cannot kill it."""
    sigs = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.getsignal(s) for s in sigs}
    for s in sigs:
        signal.signal(s, signal.SIG_IGN)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _run_local(
    jobs: list[Job], launcher: LauncherSettings, progress: SweepProgress
) -> list[RunResult]:
    """``launcher.jobs`` spawned worker processes; a stop sets a shared event the workers poll
    (at every env step), so no signal is sent to a worker that may still be starting."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context(launcher.start_method)
    n_workers = min(launcher.jobs, len(jobs))
    counter, stop = ctx.Value("i", 0), ctx.Event()
    results: dict[int, RunResult] = {}
    with (
        graceful_stop(),
        ProcessPoolExecutor(
            max_workers=n_workers,
            mp_context=ctx,
            initializer=_worker_init,
            initargs=(counter, stop, os.getpid()),
        ) as pool,
    ):
        with _signals_ignored():  # workers are spawned by submit()
            futures = {
                pool.submit(_local_job, job.cfg, job.run_id, progress.desc(job)): job
                for job in jobs
            }
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.3, return_when=FIRST_COMPLETED)
            for fut in done:
                job = futures[fut]
                results[job.index] = _future_result(fut, job, stop.is_set())
                progress.ended(job, results[job.index])
            if STOP.requested() and not stop.is_set():
                stop.set()
                for fut in list(pending):
                    if fut.cancel():
                        pending.discard(fut)
                        job = futures[fut]
                        tracking.mark_not_started(job.run_id)
                        results[job.index] = _not_started(job)
    return [results[j.index] for j in jobs]


def _not_started(job: Job) -> RunResult:
    return RunResult(
        run_id=job.run_id,
        policy=job.cfg.policy.name,
        seed=job.cfg.seed,
        status="KILLED",
        message="stopped before it started",
        run_dir=str(runs.run_dir(job.cfg, job.run_id)),
    )


def _future_result(fut: Any, job: Job, stopping: bool = False) -> RunResult:
    """The RunResult of a finished future, or FAILED (KILLED while stopping) if the worker died."""
    try:
        return fut.result()
    except Exception as exc:  # noqa: BLE001 - a crashed worker: the run must not stay RUNNING
        return _crashed(job, f"{type(exc).__name__}: {exc}", "KILLED" if stopping else "FAILED")


def _crashed(job: Job, message: str, status: str = "FAILED") -> RunResult:
    """End the run of a job whose process died (if it is not ended already)."""
    status = tracking.end_run(job.run_id, status, {"cnfctl.error": message})
    return RunResult(
        run_id=job.run_id,
        policy=job.cfg.policy.name,
        seed=job.cfg.seed,
        status=status,
        message=message,
        run_dir=str(runs.run_dir(job.cfg, job.run_id)),
    )


def submitit_executor(launcher: LauncherSettings) -> Any:
    """The submitit executor of ``launcher.*``
    (:func:`~cnfctl.experiments.launch.slurm.executor`)."""
    from cnfctl.experiments.launch import slurm

    return slurm.executor(launcher)


def _run_slurm(
    jobs: list[Job], launcher: LauncherSettings, progress: SweepProgress
) -> list[RunResult]:
    """One job array (a :class:`~cnfctl.experiments.launch.slurm.TrainJob` per job), watched until
    every job has a result; a stop cancels the jobs (they checkpoint and end KILLED)."""
    from cnfctl.experiments.launch import slurm

    executor = submitit_executor(launcher)
    results: dict[int, RunResult] = {}
    with graceful_stop():
        try:
            sjobs = executor.map_array(
                slurm.TrainJob(), [j.cfg for j in jobs], [j.run_id for j in jobs]
            )
        except Exception as exc:  # noqa: BLE001 - sbatch refused: one line, the runs end KILLED
            raise ConfigError(f"submitting the jobs failed: {slurm.job_error(exc)}") from None
        slurm.watch(sjobs)
        print(
            f"submitted {len(sjobs)} job(s) via submitit ({launcher.cluster}); logs in "
            f"{launcher.folder}",
            file=sys.stderr,
        )
        waiting = dict(zip(range(len(jobs)), sjobs, strict=True))
        cancelled = False
        while waiting:
            for i, sj in list(waiting.items()):
                if sj.done():
                    del waiting[i]
                    results[i] = _slurm_result(sj, jobs[i], cancelled)
                    progress.ended(jobs[i], results[i])
            if STOP.requested() and not cancelled:
                cancelled = True
                for sj in waiting.values():
                    _cancel_submitit(sj)
            time.sleep(0.5)
    return [results[j.index] for j in jobs]


def _slurm_result(sj: Any, job: Job, cancelled: bool) -> RunResult:
    """The RunResult of a finished submitit job; a job that failed or died without a result
    ends FAILED (KILLED if cancelled), and the message names its log file."""
    from cnfctl.experiments.launch import slurm

    log = f"log: {slurm.log_path(sj)}"
    try:
        result = sj.result()
    except Exception as exc:  # noqa: BLE001 - the job died (killed, timeout, ...)
        status = "KILLED" if cancelled else "FAILED"
        return _crashed(job, f"{type(exc).__name__}: {slurm.job_error(exc)}; {log}", status)
    if result.status == "FAILED":
        result.message = f"{result.message}; {log}"
    return result


def _cancel_submitit(job: Any) -> None:
    """Ask a submitit job to stop cleanly: SIGTERM (checkpoint, KILLED)."""
    process = getattr(job, "_process", None)
    if process is not None:  # local executor: its controller forwards SIGTERM to the task
        with contextlib.suppress(OSError):
            process.send_signal(signal.SIGTERM)
    else:  # Slurm: scancel sends SIGTERM to the job's steps
        job.cancel(check=False)


def run_jobs(
    jobs: list[Job], launcher: LauncherSettings, on_result: OnResult | None = None
) -> list[RunResult]:
    """Run the jobs with the configured launcher; every launcher calls :func:`train_one`.

    ``on_result(job, result)`` is called in this process as each job that ran ends (in the
    order they end); the sweep's progress (:class:`SweepProgress`) is printed meanwhile."""
    progress = SweepProgress(jobs, on_result)
    if launcher.name == "local":
        return _run_local(jobs, launcher, progress)
    if launcher.name == "slurm":
        return _run_slurm(jobs, launcher, progress)
    return _run_serial(jobs, progress)


def map_calls(
    fn: Any, arg_list: Sequence[tuple], launcher: LauncherSettings | Mapping[str, Any]
) -> list[Any]:
    """``[fn(*args) for args in arg_list]`` through a launcher, results in the order of the calls.

    For any fan-out of plain picklable calls (e.g. the cells of ``cnfctl eval-offsets``):
    ``serial`` calls ``fn`` in this process; ``local`` uses ``launcher.jobs`` worker processes
    (``ProcessPoolExecutor``, ``launcher.start_method``); ``slurm`` submits a submitit job array
    (``launcher.cluster=local``: submitit's local executor). ``fn`` must be a module-level function.
    An exception in a call is raised here. (Training uses :func:`run_jobs`, with its own stop and
    crash handling.)
    """
    launcher = validate_launcher(launcher)
    calls = [tuple(a) for a in arg_list]
    if not calls:
        return []
    if launcher.name == "serial":
        return [fn(*a) for a in calls]
    if launcher.name == "local":
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context(launcher.start_method)
        n = min(launcher.jobs, len(calls))
        with ProcessPoolExecutor(
            max_workers=n, mp_context=ctx, initializer=_watch_launcher, initargs=(os.getpid(),)
        ) as pool:
            futures = [pool.submit(_busy_call, fn, *a) for a in calls]
            return [f.result() for f in futures]
    import dataclasses

    from cnfctl.experiments.launch import slurm

    folder = str(Path(str(launcher.folder or "runs/submitit")).resolve())
    launcher = dataclasses.replace(launcher, folder=folder)

    executor = submitit_executor(launcher)
    sjobs = slurm.watch(executor.map_array(fn, *[list(col) for col in zip(*calls, strict=True)]))
    return [sj.result() for sj in sjobs]
