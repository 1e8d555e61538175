"""Sweeps of `cnfctl train`: validate everything, create the MLflow runs, fan out, summarize.

:func:`run_sweep` is what ``cnfctl train [OVERRIDES...]`` calls:

1. every sweep point (``seed=0..9``, ``policy=cnf_n,cnf_ti``, their cross product; see
   :func:`cnfctl.config.expand_sweep`) is composed and validated — any mistake is a one-line
   :class:`~cnfctl.config.ConfigError` *before* anything is created;
2. the tracking store is configured (and, for SQLite, initialized once, here, before any worker
   starts: parallel writers then only need :func:`cnfctl.tracking.retry` on ``database is
   locked``; for many parallel jobs an MLflow server, ``tracking.uri=http://...``, is the robust
   choice);
3. one MLflow parent run for the invocation and one child run per sweep point (status SCHEDULED,
   params = the flattened resolved config, tags ``policy``, ``seed``, command line, git commit,
   package versions) and its run folder (``config.yaml``, ``command.txt``) are created;
4. the jobs :func:`cnfctl.train.train_one` run through the launcher ``launcher.name``:
   ``serial`` (in this process), ``local`` (``launcher.jobs`` worker processes,
   ``ProcessPoolExecutor`` with spawn/forkserver) or ``slurm`` (submitit; ``launcher.cluster=local``
   runs the same path through submitit's local executor);
5. a summary table is printed; the parent run ends FINISHED (all children finished), FAILED
   (one failed) or KILLED (stopped by SIGTERM / Ctrl-C: running jobs checkpoint and end KILLED,
   jobs not started end KILLED).

:func:`resume` continues a run (or every unfinished child of a parent run) from its last checkpoint
into the same MLflow run.

Building blocks for other commands that drive training runs (``cnfctl study``, ``cnfctl tune``):
:func:`create_runs`, :func:`finish_parent`, :func:`end_unended`, :func:`update_parent`,
:func:`run_alive`, :func:`absolute_paths`, :func:`command_line`, :func:`provenance_tags`,
:func:`map_calls`.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import shlex
import shutil
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cnfctl import runs
from cnfctl.config import ConfigError, compose, expand_sweep, require, to_flat_dict
from cnfctl.train import STOP, RunResult, graceful_stop, mark_not_started, train_one, validate
from cnfctl.train import _client as mlflow_client

LAUNCHERS = ("serial", "local", "slurm")


@dataclass
class Job:
    """One sweep point: its resolved config, its MLflow run and its place in the sweep."""

    cfg: dict[str, Any]
    run_id: str
    index: int
    overrides: list[str] = field(default_factory=list)


@dataclass
class SweepResult:
    parent_run_id: str
    results: list[RunResult]
    signum: int | None = None

    @property
    def exit_code(self) -> int:
        """0 if every run FINISHED; 128+signal if stopped by a signal; 1 otherwise."""
        if all(r.status == "FINISHED" for r in self.results):
            return 0
        if any(r.status == "KILLED" for r in self.results) and self.signum:
            return 128 + self.signum
        return 1


# ----------------------------------------------------------------------------- validation


def validate_launcher(launcher: dict[str, Any]) -> None:
    """Check ``launcher.*`` (one-line :class:`ConfigError`)."""
    name = launcher.get("name")
    require(
        name in LAUNCHERS,
        f"launcher.name={name!r} is unknown (choose from: {', '.join(LAUNCHERS)})",
    )
    jobs = launcher.get("jobs")
    require(
        isinstance(jobs, int) and not isinstance(jobs, bool) and jobs >= 1,
        f"launcher.jobs={jobs!r} must be a positive integer",
    )
    if name == "local":
        method = launcher.get("start_method")
        require(
            method in ("spawn", "forkserver"),
            f"launcher.start_method={method!r} is not allowed (choose from: spawn, forkserver)",
        )
    if name == "slurm":
        cluster = launcher.get("cluster")
        require(
            cluster in ("slurm", "local"),
            f"launcher.cluster={cluster!r} is unknown (choose from: slurm, local)",
        )
        for key in ("time", "cpus", "mem_gb", "signal_delay_s"):
            v = launcher.get(key, 90)
            require(
                isinstance(v, int | float) and not isinstance(v, bool) and v > 0,
                f"launcher.{key}={v!r} must be a positive number",
            )
        v = launcher.get("max_timeouts", 3)
        require(
            isinstance(v, int) and not isinstance(v, bool) and v >= 0,
            f"launcher.max_timeouts={v!r} must be an integer >= 0",
        )
        if cluster == "slurm":
            require(
                shutil.which("sbatch") is not None and shutil.which("srun") is not None,
                "launcher=slurm needs Slurm's sbatch and srun, which are not on PATH "
                "(launcher.cluster=local runs the same path on this machine)",
            )
            from cnfctl import slurm

            slurm.check_submission(launcher)  # partition, time, cpus, mem the cluster accepts


def with_new_keys(old: dict[str, Any], current: dict[str, Any]) -> dict[str, Any]:
    """``old`` (a run's saved config) plus every key it lacks from ``current`` (today's defaults):
    a key a newer version of the code added keeps the old behaviour at its default, so a run
    started before it can still be resumed. Existing values are never changed.

    >>> with_new_keys({"algo": {"lr": 1}}, {"algo": {"lr": 3, "warmup": 0}, "seed": 0})
    {'algo': {'lr': 1, 'warmup': 0}, 'seed': 0}
    """
    out = dict(old)
    for key, value in current.items():
        if key not in out:
            out[key] = value
        elif isinstance(out[key], dict) and isinstance(value, dict):
            out[key] = with_new_keys(out[key], value)
    return out


def saved_config(folder: Path, current: dict[str, Any]) -> dict[str, Any]:
    """The resolved ``config.yaml`` of run folder ``folder``, to resume it: its own values, plus
    the keys added since it started, at their values in ``current`` (:func:`with_new_keys`)."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(OmegaConf.load(folder / "config.yaml"), resolve=True)
    assert isinstance(cfg, dict)
    return with_new_keys(cfg, current)


def absolute_paths(cfg: dict[str, Any]) -> dict[str, Any]:
    """Make the paths of a config absolute (workers may run elsewhere: spawned, Slurm nodes)."""
    uri = cfg["tracking"]["uri"]
    if uri.startswith("sqlite:///") and not uri.startswith("sqlite:////"):
        cfg["tracking"]["uri"] = "sqlite:///" + str(Path(uri[len("sqlite:///") :]).resolve())
    elif uri.startswith("file:") and not uri.startswith("file:/"):
        cfg["tracking"]["uri"] = Path(uri[len("file:") :]).resolve().as_uri()
    elif "://" not in uri and not uri.startswith("file:"):
        cfg["tracking"]["uri"] = str(Path(uri).resolve())
    if cfg["tracking"].get("artifact_root"):
        cfg["tracking"]["artifact_root"] = str(Path(cfg["tracking"]["artifact_root"]).resolve())
    cfg["train"]["out"] = str(Path(cfg["train"]["out"]).resolve())
    if cfg["launcher"].get("folder"):
        cfg["launcher"]["folder"] = str(Path(cfg["launcher"]["folder"]).resolve())
    return cfg


def prepare(
    overrides: Sequence[str], env_check: bool = True
) -> list[tuple[list[str], dict[str, Any]]]:
    """Compose and validate every sweep point: ``[(point overrides, resolved config dict), ...]``.

    Creates nothing. Launcher, tracking and experiment must be the same for all points. With
    ``env_check``, each distinct ``env`` config is built and reset once (:func:`check_env`).
    """
    import json

    from omegaconf import OmegaConf

    from cnfctl.train import check_env

    points = []
    for ov in expand_sweep(list(overrides)):
        cfg = OmegaConf.to_container(compose("train", ov), resolve=True)
        assert isinstance(cfg, dict)
        validate(cfg)
        validate_launcher(cfg["launcher"])
        points.append((ov, absolute_paths(cfg)))
    first = points[0][1]
    if env_check:
        seen = set()
        for _, cfg in points:
            key = json.dumps([cfg["env"], cfg["algo"].get("horizon_is_terminal")], sort_keys=True)
            if key not in seen:
                seen.add(key)
                check_env(cfg)
    for key in ("launcher", "tracking", "experiment"):
        if any(cfg[key] != first[key] for _, cfg in points):
            raise ConfigError(
                f"'{key}' cannot vary within one sweep (run one `cnfctl train` per {key})"
            )
    return points


# ----------------------------------------------------------------------------- MLflow runs


def command_line(command: str | None) -> str:
    """The command to record with a run: ``command``, or this process's ``cnfctl …`` argv."""
    return command or shlex.join(["cnfctl", *sys.argv[1:]])


def provenance_tags(command: str) -> dict[str, str]:
    """MLflow tags that make a run self-describing: command, cwd, versions, git commit, user."""
    import getpass

    try:
        user = getpass.getuser()
    except (KeyError, OSError):  # no passwd entry (some containers)
        user = "unknown"
    commit = runs.git_commit()
    return {
        "cnfctl.command": command,
        "cnfctl.cwd": os.getcwd(),
        "cnfctl.versions": runs.versions(),
        "cnfctl.git_commit": commit,
        "mlflow.source.git.commit": commit.removesuffix("-dirty"),
        "mlflow.source.name": "cnfctl train",
        "mlflow.source.type": "LOCAL",
        "mlflow.user": user,
    }


def create_runs(
    points: list[tuple[list[str], dict[str, Any]]], overrides: Sequence[str], command: str
) -> tuple[str, list[Job]]:
    """One MLflow parent run and a child run per ``(overrides, resolved config)`` point, created
    up front (before any fan-out, so parallel workers only write to existing runs); returns the
    parent's id and one :class:`Job` per child."""
    from mlflow.entities import Param

    from cnfctl import tracking

    first = points[0][1]
    client = mlflow_client()
    exp = tracking.experiment_id(str(first["experiment"]))
    prov = provenance_tags(command)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    parent = tracking.retry(
        lambda: client.create_run(
            exp,
            run_name=f"sweep-{stamp}",
            tags={
                **prov,
                "cnfctl.sweep": " ".join(overrides),
                "cnfctl.n_runs": str(len(points)),
                "cnfctl.role": "sweep",
            },
        )
    )
    parent_id = parent.info.run_id
    jobs: list[Job] = []
    try:
        tracking.retry(
            lambda: client.log_batch(
                parent_id,
                params=[
                    Param("sweep", " ".join(overrides) or "(none)"),
                    Param("n_runs", str(len(points))),
                    *[Param(f"launcher.{k}", str(v)) for k, v in first["launcher"].items()],
                ],
            )
        )
        for index, (ov, cfg) in enumerate(points):
            name = f"{cfg['policy']['name']}-s{cfg['seed']}"
            tags = {
                **prov,
                "mlflow.parentRunId": parent_id,
                "policy": str(cfg["policy"]["name"]),
                "seed": str(cfg["seed"]),
                "cnfctl.overrides": " ".join(ov),
                "cnfctl.role": "run",
            }
            run = tracking.retry(
                lambda n=name, tg=tags: client.create_run(exp, run_name=n, tags=tg)
            )
            run_id = run.info.run_id
            jobs.append(Job(cfg=cfg, run_id=run_id, index=index, overrides=ov))
            params = [Param(k, str(v)[:6000]) for k, v in to_flat_dict(cfg).items()]
            for i in range(0, len(params), 100):
                tracking.retry(
                    lambda b=params[i : i + 100], r=run_id: client.log_batch(r, params=b)
                )
            folder = runs.run_dir(cfg, run_id)
            folder.mkdir(parents=True, exist_ok=True)
            from omegaconf import OmegaConf

            (folder / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(cfg)))
            (folder / "command.txt").write_text(command + "\n")
            tracking.retry(lambda r=run_id, f=folder: client.set_tag(r, "cnfctl.run_dir", str(f)))
            tracking.retry(lambda r=run_id: client.update_run(r, status="SCHEDULED"))
    except BaseException:
        for job in jobs:
            _safe_terminate(job.run_id, "KILLED")
        _safe_terminate(parent_id, "KILLED")
        raise
    return parent_id, jobs


def _safe_terminate(run_id: str, status: str) -> None:
    with contextlib.suppress(Exception):  # noqa: BLE001 - best effort while failing
        mark_not_started(run_id, status, "stopped while the sweep was being created")


def finish_parent(parent_id: str, results: list[RunResult]) -> None:
    """Log the summary table to the parent run and end it: FINISHED if every child is, else
    FAILED if any failed, else KILLED."""
    from cnfctl import tracking

    client = mlflow_client()
    statuses = {r.status for r in results}
    status = (
        "FINISHED" if statuses <= {"FINISHED"} else "FAILED" if "FAILED" in statuses else "KILLED"
    )
    table = summary_table(results)
    tracking.retry(lambda: client.log_text(parent_id, table, "summary.txt"))
    tracking.retry(lambda: client.set_terminated(parent_id, status=status))


# ----------------------------------------------------------------------------- launchers


def _run_serial(jobs: list[Job]) -> list[RunResult]:
    results = []
    with graceful_stop():
        for job in jobs:
            results.append(train_one(job.cfg, job.run_id, position=None))
    return results


_WORKER_SLOT: int | None = None


def _worker_init(counter: Any, stop: Any) -> None:
    """Local worker processes: stop handlers for life (and the parent's stop event); a fixed
    progress-bar row per worker."""
    global _WORKER_SLOT
    from cnfctl.train import install_stop_handlers

    install_stop_handlers(stop)
    with counter.get_lock():
        _WORKER_SLOT = counter.value
        counter.value += 1


def _local_job(cfg: dict[str, Any], run_id: str) -> RunResult:
    return train_one(cfg, run_id, position=_WORKER_SLOT)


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


def _run_local(jobs: list[Job], launcher: dict[str, Any]) -> list[RunResult]:
    """``launcher.jobs`` spawned worker processes; a stop sets a shared event the workers poll
    (at every env step), so no signal is sent to a worker that may still be starting."""
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context(launcher["start_method"])
    n_workers = min(int(launcher["jobs"]), len(jobs))
    counter, stop = ctx.Value("i", 0), ctx.Event()
    results: dict[int, RunResult] = {}
    with (
        graceful_stop(),
        ProcessPoolExecutor(
            max_workers=n_workers,
            mp_context=ctx,
            initializer=_worker_init,
            initargs=(counter, stop),
        ) as pool,
    ):
        with _signals_ignored():  # workers are spawned by submit()
            futures = {pool.submit(_local_job, job.cfg, job.run_id): job for job in jobs}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, timeout=0.3, return_when=FIRST_COMPLETED)
            for fut in done:
                job = futures[fut]
                results[job.index] = _future_result(fut, job, stop.is_set())
            if STOP.requested() and not stop.is_set():
                stop.set()
                for fut in list(pending):
                    if fut.cancel():
                        pending.discard(fut)
                        job = futures[fut]
                        mark_not_started(job.run_id)
                        results[job.index] = _not_started(job)
    return [results[j.index] for j in jobs]


def _not_started(job: Job) -> RunResult:
    return RunResult(
        run_id=job.run_id,
        policy=str(job.cfg["policy"]["name"]),
        seed=int(job.cfg["seed"]),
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
    from cnfctl import tracking

    client = mlflow_client()
    try:
        current = client.get_run(job.run_id).info.status
        if current not in ("FINISHED", "FAILED", "KILLED"):
            tracking.retry(lambda: client.set_tag(job.run_id, "cnfctl.error", message[:4000]))
            tracking.retry(lambda: client.set_terminated(job.run_id, status=status))
        else:
            status = current
    except Exception:  # noqa: BLE001
        pass
    return RunResult(
        run_id=job.run_id,
        policy=str(job.cfg["policy"]["name"]),
        seed=int(job.cfg["seed"]),
        status=status,
        message=message,
        run_dir=str(runs.run_dir(job.cfg, job.run_id)),
    )


def submitit_executor(launcher: dict[str, Any]) -> Any:
    """The submitit executor of ``launcher.*`` (:func:`cnfctl.slurm.executor`)."""
    from cnfctl import slurm

    return slurm.executor(launcher)


def _run_slurm(jobs: list[Job], launcher: dict[str, Any]) -> list[RunResult]:
    from cnfctl import slurm

    executor = submitit_executor(launcher)
    results: dict[int, RunResult] = {}
    with graceful_stop():
        try:
            sjobs = executor.map_array(
                slurm.TrainJob(), [j.cfg for j in jobs], [j.run_id for j in jobs]
            )
        except Exception as exc:  # noqa: BLE001 - sbatch refused: one line, the runs end KILLED
            raise ConfigError(f"submitting the jobs failed: {_job_error(exc)}") from None
        slurm.watch(sjobs)
        print(
            f"submitted {len(sjobs)} job(s) via submitit ({launcher['cluster']}); logs in "
            f"{launcher['folder']}",
            file=sys.stderr,
        )
        waiting = dict(zip(range(len(jobs)), sjobs, strict=True))
        cancelled = False
        while waiting:
            for i, sj in list(waiting.items()):
                if sj.done():
                    del waiting[i]
                    log = f"log: {slurm.log_path(sj)}"
                    try:
                        results[i] = sj.result()
                        if results[i].status == "FAILED":
                            results[i].message = f"{results[i].message}; {log}"
                    except Exception as exc:  # noqa: BLE001 - the job died (killed, timeout, ...)
                        last = _job_error(exc)
                        status = "KILLED" if cancelled else "FAILED"
                        results[i] = _crashed(
                            jobs[i], f"{type(exc).__name__}: {last}; {log}", status
                        )
            if STOP.requested() and not cancelled:
                cancelled = True
                for sj in waiting.values():
                    _cancel_submitit(sj)
            time.sleep(0.5)
    return [results[j.index] for j in jobs]


def _job_error(exc: BaseException) -> str:
    """The telling line of a submitit job error: the exception of its traceback, or the state
    of a job that ended without a result ("... has not produced any output (state: FAILED)")."""
    lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
    for ln in lines:
        if "has not produced any output" in ln:
            return "the job ended without a result " + ln.split("output", 1)[1].strip()
    tb = [ln for ln in lines if not ln.startswith(("-", "You can check", "or at paths", "- /"))]
    return (tb or [""])[-1]


def _cancel_submitit(job: Any) -> None:
    """Ask a submitit job to stop cleanly: SIGTERM (checkpoint, KILLED)."""
    process = getattr(job, "_process", None)
    if process is not None:  # local executor: its controller forwards SIGTERM to the task
        with contextlib.suppress(OSError):
            process.send_signal(signal.SIGTERM)
    else:  # Slurm: scancel sends SIGTERM to the job's steps
        job.cancel(check=False)


def run_jobs(jobs: list[Job], launcher: dict[str, Any]) -> list[RunResult]:
    """Run the jobs with the configured launcher; every launcher calls :func:`train_one`."""
    if launcher["name"] == "local":
        return _run_local(jobs, launcher)
    if launcher["name"] == "slurm":
        return _run_slurm(jobs, launcher)
    return _run_serial(jobs)


def map_calls(fn: Any, arg_list: Sequence[tuple], launcher: dict[str, Any]) -> list[Any]:
    """``[fn(*args) for args in arg_list]`` through a launcher, results in the order of the calls.

    For any fan-out of plain picklable calls (e.g. the cells of ``cnfctl eval-offsets``):
    ``serial`` calls ``fn`` in this process; ``local`` uses ``launcher.jobs`` worker processes
    (``ProcessPoolExecutor``, ``launcher.start_method``); ``slurm`` submits a submitit job array
    (``launcher.cluster=local``: submitit's local executor). ``fn`` must be a module-level function.
    An exception in a call is raised here. (Training uses :func:`run_jobs`, with its own stop and
    crash handling.)
    """
    validate_launcher(launcher)
    calls = [tuple(a) for a in arg_list]
    if not calls:
        return []
    name = launcher["name"]
    if name == "serial":
        return [fn(*a) for a in calls]
    if name == "local":
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context(launcher["start_method"])
        n = min(int(launcher["jobs"]), len(calls))
        with ProcessPoolExecutor(max_workers=n, mp_context=ctx) as pool:
            futures = [pool.submit(fn, *a) for a in calls]
            return [f.result() for f in futures]
    launcher = dict(launcher)
    launcher["folder"] = str(Path(str(launcher.get("folder") or "runs/submitit")).resolve())
    from cnfctl import slurm

    executor = submitit_executor(launcher)
    sjobs = slurm.watch(executor.map_array(fn, *[list(col) for col in zip(*calls, strict=True)]))
    return [sj.result() for sj in sjobs]


# ----------------------------------------------------------------------------- entry points


def run_sweep(overrides: Sequence[str], command: str | None = None) -> SweepResult:
    """``cnfctl train OVERRIDES...``: validate, create runs, fan out, summarize (see module doc)."""
    from cnfctl import tracking

    points = prepare(overrides)
    first = points[0][1]
    tracking.configure(first["tracking"]["uri"], first["tracking"].get("artifact_root"))
    command = command_line(command)
    parent_id, jobs = create_runs(points, overrides, command)
    print(
        f"sweep: {len(jobs)} run(s), launcher {first['launcher']['name']}, parent run "
        f"{parent_id}, tracking {first['tracking']['uri']}",
        file=sys.stderr,
    )
    results: list[RunResult] = []
    try:
        results = run_jobs(jobs, first["launcher"])
    finally:
        if not results:  # aborted (second Ctrl-C): end whatever is not ended
            end_unended(parent_id, jobs)
        else:
            finish_parent(parent_id, results)
    return SweepResult(parent_id, results, STOP.signum)


def end_unended(parent_id: str, jobs: list[Job]) -> None:
    """After an interrupted sweep: mark every child not yet ended, and the parent, KILLED."""
    client = mlflow_client()
    for job in jobs:
        try:
            if client.get_run(job.run_id).info.status not in ("FINISHED", "FAILED", "KILLED"):
                client.set_terminated(job.run_id, status="KILLED")
        except Exception:  # noqa: BLE001
            pass
    with contextlib.suppress(Exception):  # noqa: BLE001
        client.set_terminated(parent_id, status="KILLED")


def run_alive(run: Any) -> bool:
    """Is this RUNNING MLflow run's process still alive on this host (tags ``cnfctl.host``,
    ``cnfctl.pid``), or its Slurm job (tag ``cnfctl.slurm_job``) still in the queue? Then it must
    not be resumed a second time."""
    import socket

    tags = run.data.tags
    if run.info.status in ("RUNNING", "SCHEDULED") and tags.get("cnfctl.slurm_job"):
        from cnfctl import slurm

        if slurm.job_in_queue(tags["cnfctl.slurm_job"]):  # queued, requeued or running
            return True
    if run.info.status != "RUNNING" or tags.get("cnfctl.host") != socket.gethostname():
        return False
    try:
        pid = int(tags.get("cnfctl.pid", "0"))
    except ValueError:
        return False
    if pid <= 0 or pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a live pid may have been reused: believe it only if it still runs Python
    try:
        return "python" in Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="ignore")
    except OSError:
        return True


def resume(run_id: str, overrides: Sequence[str] = (), command: str | None = None) -> SweepResult:
    """``cnfctl train --resume RUN_ID``: continue a run from its last checkpoint (same MLflow run).

    ``RUN_ID`` may be a sweep's parent run: then every child that is not FINISHED is resumed.
    Only ``tracking.*`` (to find the store) and ``launcher.*`` overrides are accepted; the run's own
    config is fixed (it is read from its run folder).
    """
    from mlflow.exceptions import MlflowException
    from omegaconf import OmegaConf

    from cnfctl import tracking

    bad = [o for o in overrides if not o.lstrip("+~").startswith(("tracking", "launcher"))]
    if bad:
        raise ConfigError(
            f"with --resume only tracking.* and launcher.* overrides are allowed, "
            f"got '{bad[0]}' (the run's config is fixed)"
        )
    base = OmegaConf.to_container(compose("train", list(overrides)), resolve=True)
    assert isinstance(base, dict)
    validate_launcher(base["launcher"])
    base = absolute_paths(base)
    uri = tracking.configure(base["tracking"]["uri"], base["tracking"].get("artifact_root"))
    client = mlflow_client()
    try:
        run = client.get_run(run_id)
    except MlflowException:
        raise ConfigError(f"no run '{run_id}' in the tracking store {uri}") from None
    children = client.search_runs(
        [run.info.experiment_id],
        filter_string=f"tags.mlflow.parentRunId = '{run_id}'",
        max_results=10000,
    )
    parent_id = run_id if children else run.data.tags.get("mlflow.parentRunId")
    targets = [c for c in children if c.info.status != "FINISHED"] if children else [run]
    if not targets:
        raise ConfigError(f"every run of sweep '{run_id}' is FINISHED; nothing to resume")
    if not children and run.info.status == "FINISHED":
        raise ConfigError(f"run '{run_id}' is FINISHED; nothing to resume")
    command = command_line(command)
    jobs = []
    for index, r in enumerate(sorted(targets, key=lambda r: r.info.start_time or 0)):
        if run_alive(r):
            raise ConfigError(
                f"run '{r.info.run_id}' is still {r.info.status} ("
                + (
                    f"Slurm job {r.data.tags['cnfctl.slurm_job']}"
                    if r.data.tags.get("cnfctl.slurm_job")
                    else f"pid {r.data.tags.get('cnfctl.pid')}"
                )
                + "); stop it first"
            )
        folder = Path(r.data.tags.get("cnfctl.run_dir", ""))
        if not (folder / "config.yaml").is_file():
            raise ConfigError(
                f"run '{r.info.run_id}' has no run folder with config.yaml "
                f"(tag cnfctl.run_dir={str(folder)!r}); cannot resume it"
            )
        cfg = saved_config(folder, base)
        cfg["tracking"]["uri"] = uri
        with (folder / "command.txt").open("a") as f:
            f.write(f"# resumed: {command}\n")
        n = int(r.data.tags.get("cnfctl.resumes", "0")) + 1
        tracking.retry(lambda r=r, n=n: client.set_tag(r.info.run_id, "cnfctl.resumes", str(n)))
        jobs.append(Job(cfg=cfg, run_id=r.info.run_id, index=index))
    launcher = (
        base["launcher"]
        if any(o.lstrip("+~").startswith("launcher") for o in overrides)
        else jobs[0].cfg["launcher"]
    )
    if launcher != base["launcher"]:
        validate_launcher(launcher)
    print(f"resuming {len(jobs)} run(s) with launcher {launcher['name']}", file=sys.stderr)
    results = run_jobs(jobs, launcher)
    if parent_id:
        update_parent(parent_id, run.info.experiment_id)
    return SweepResult(parent_id or run_id, results, STOP.signum)


def update_parent(parent_id: str, experiment_id: str) -> None:
    """After a resume: the parent's status follows its children (FINISHED once all are)."""
    from cnfctl import tracking

    client = mlflow_client()
    children = client.search_runs(
        [experiment_id], f"tags.mlflow.parentRunId = '{parent_id}'", max_results=10000
    )
    statuses = {c.info.status for c in children}
    status = (
        "FINISHED" if statuses <= {"FINISHED"} else "FAILED" if "FAILED" in statuses else "KILLED"
    )
    tracking.retry(lambda: client.set_terminated(parent_id, status=status))


# ----------------------------------------------------------------------------- summary


def summary_table(results: Sequence[RunResult]) -> str:
    """Plain-text table: policy, seed, run id, status, final eval success/return, wall clock."""
    head = (
        "policy",
        "seed",
        "run id",
        "status",
        "eval success",
        "eval return",
        "epochs",
        "wall clock",
    )
    rows = [head]
    for r in results:
        rows.append(
            (
                r.policy,
                str(r.seed),
                r.run_id,
                r.status,
                "-" if r.eval_success_rate is None else f"{r.eval_success_rate:.2f}",
                "-" if r.eval_return is None else f"{r.eval_return:.1f}",
                str(r.epochs),
                f"{r.wall_clock_s:.0f} s",
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    lines = [
        "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() for row in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    notes = [
        f"{r.run_id}: {r.status} — {r.message}"
        for r in results
        if r.status != "FINISHED" and r.message
    ]
    return "\n".join(lines + ([""] + notes if notes else [])) + "\n"
