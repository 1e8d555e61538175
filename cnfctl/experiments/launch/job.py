"""One training run as a job: :func:`train_one` is what every launcher runs (docs/experiments.md).

``train_one(cfg, run_id)`` takes a training config (a :class:`~cnfctl.schema.TrainConfig`, or
a composed or saved config, parsed here once: :func:`cnfctl.schema.parse`) and the id of a
tracked run that already exists
(:mod:`cnfctl.experiments.launch.sweep` creates it), trains (:func:`cnfctl.learners.loop.train`),
and returns a :class:`~cnfctl.learners.loop.RunResult`. It is a plain function of its arguments, so
the serial, local and Slurm launchers run the same code, and a test can call it directly.

The loop writes the run folder and emits events; :class:`TrackingSink` tells the tracking store
about them: the config and command when a fresh run starts, the rows restored from a checkpoint
that the store does not have, each checkpoint (artifact) with its rows (metrics under their MLflow
names, :func:`cnfctl.tracking.mlflow_names`; step = env steps: never ahead of the checkpoint, and
never a row twice, also after a damaged checkpoint was redone), and at the end the files of the
run, the held-out success, a description with the final numbers rounded (and the tag
``cnfctl.blowups``). A finished run's ``rollout.gif`` (``train.gif``) is drawn here, in the job,
from the final model the loop hands over in memory
(:func:`cnfctl.experiments.launch.artifacts.rollout_gif`).

**Status.** FINISHED; FAILED (exception; traceback in ``error.txt`` and the tag
``cnfctl.error``); KILLED (SIGTERM or Ctrl-C, :mod:`cnfctl.learners.stop`). In a Slurm job at its
time limit or requeued (:mod:`cnfctl.experiments.launch.slurm`) the run checkpoints the same way and
goes back to SCHEDULED (RunResult status REQUEUED): the requeued job resumes it.
"""

from __future__ import annotations

import contextlib
import re
import traceback
from typing import Any

from cnfctl import runs, tracking
from cnfctl.errors import first_line
from cnfctl.learners.base import Row
from cnfctl.learners.events import Checkpointed, Event, Finished, Started
from cnfctl.learners.loop import OnEpoch, RunResult, set_up_process, train
from cnfctl.learners.stop import STOP, graceful_stop
from cnfctl.runs import RunFolder
from cnfctl.schema import TrainConfig, parse

__all__ = ["TrackingSink", "train_one"]


class TrackingSink:
    """Tells the tracking store what the training loop of run ``run_id`` did (module doc)."""

    def __init__(self, run_id: str, folder: RunFolder, remote: bool = False) -> None:
        self.run_id, self.folder, self.remote = run_id, folder, remote
        self.logged = tracking.logged_steps(run_id)  # env steps of the rows the store has
        self.lost: str | None = None  # why a tracking server stopped answering
        self.model: Any = None  # a finished run's final model, in memory

    def __call__(self, event: Event) -> None:
        """Tell the store about ``event``. A tracking server (``remote``) that stops answering
        within ``tracking.timeout`` stops the run at this epoch (the loop checkpoints it; nothing
        more is sent); a local store's failure is raised."""
        if self.lost is not None:
            return
        try:
            self._tell(event)
        except Exception as exc:  # noqa: BLE001 - MLflow raises many kinds for a dead server
            if not self.remote:
                raise
            self.lost = why_unreachable(exc)
            STOP.request()

    def _tell(self, event: Event) -> None:
        if isinstance(event, Started):
            if event.fresh:
                tracking.log_artifact(self.run_id, self.folder.config)
                tracking.log_artifact(self.run_id, self.folder.command)
            self._log_rows(event.rows)
        elif isinstance(event, Checkpointed):
            name = f"{runs.CHECKPOINTS}/{event.path.name}"
            tracking.log_artifact(self.run_id, event.path, name)
            self._log_rows(event.rows)
        elif isinstance(event, Finished):
            self._finished(event)

    def _log_rows(self, rows: list[Row]) -> None:
        new = [r for r in rows if int(r["env_steps"]) not in self.logged]
        tracking.log_rows(self.run_id, [tracking.mlflow_names(r) for r in new])
        self.logged |= {int(r["env_steps"]) for r in new}

    def _finished(self, event: Finished) -> None:
        self.model = event.model
        if event.blowups:
            tracking.set_tags(self.run_id, {"cnfctl.blowups": event.blowups})
        for path in event.files:
            tracking.log_artifact(self.run_id, path)
        if event.status == "FINISHED":
            total = {"wall_clock_total_s": event.wall_clock_s, **event.metrics}
            tracking.log_metrics(self.run_id, tracking.mlflow_names(total), step=event.env_steps)
            tracking.set_tags(self.run_id, {"mlflow.note.content": self._note()})

    def _note(self) -> str:
        """The finished run's description (:func:`cnfctl.tracking.run_note`)."""
        run = tracking.get_run(self.run_id)
        label = run.data.tags.get("cnfctl.title", run.info.run_name) if run else ""
        train = (self.folder.read_config() or {}).get("train", {})
        return tracking.run_note(
            label, {"eval_episodes": train.get("eval_episodes"), **self.folder.read_final()}
        )


def why_unreachable(exc: BaseException) -> str:
    """A short reason for a failed request to a tracking server: the socket error it ends in
    (``[Errno 111] Connection refused``, a read timeout), else the first 120 characters.

    >>> why_unreachable(OSError("Max retries (Caused by NewConnectionError('x: [Errno 111] "
    ...     "Connection refused'))"))
    '[Errno 111] Connection refused'
    """
    text = first_line(exc)
    found = re.search(r"\[Errno -?\d+\][^\"')]*|Read timed out|timed out", text)
    return found.group(0).strip() if found else text[:120]


def train_one(
    cfg: TrainConfig | Any,
    run_id: str,
    position: int | None = None,
    on_epoch: OnEpoch | None = None,
    desc: str | None = None,
) -> RunResult:
    """Train one configuration into the existing tracked run ``run_id``; return how it ended.

    ``position`` is the row of this run's progress bar (parallel launchers give one per worker),
    ``desc`` what its bar says first (a sweep's ``run k/N``).
    If the run folder holds a checkpoint, training continues from the last one.
    ``on_epoch`` (optional) is called with a copy of each epoch's metrics row; if it returns True
    the run stops there (checkpoint, status KILLED), e.g. an Optuna trial being pruned.
    """
    cfg = parse(cfg)
    folder = RunFolder(runs.run_dir(cfg, run_id))
    result = RunResult(run_id, cfg.policy.name, cfg.seed, "FAILED")
    result.run_dir = str(folder.path)
    uri = cfg.tracking.uri
    if not tracking.store_exists(uri):  # the launcher created it: it was deleted since
        raise tracking.TrackingError(
            f"the tracking store {uri} does not exist (deleted?); run {run_id} not started"
        )
    tracking.configure(uri, cfg.tracking.artifact_root, cfg.tracking.timeout)
    if STOP.requested() and STOP.requeue:  # requeued before it started: nothing to save
        result.status, result.message = "REQUEUED", f"{STOP.requeue} before it started"
        _requeued(run_id, result.message)
        return result
    if STOP.requested():  # a sweep that is stopping handed us a job: do not start it
        tracking.mark_not_started(run_id)
        result.status, result.message = "KILLED", "stopped before it started"
        return result
    set_up_process(cfg, folder)
    tracking.claim_run(run_id, folder.path)
    try:
        with graceful_stop():
            sink = TrackingSink(run_id, folder, remote=tracking.is_server(uri))
            train(cfg, folder, sink, result, (position, desc), on_epoch)
            if result.status == "FINISHED" and sink.lost is None:
                _rollout_gif(cfg, run_id, folder, sink.model)
    except KeyboardInterrupt:
        result.status, result.message = "KILLED", "aborted (second Ctrl-C), no final checkpoint"
        with contextlib.suppress(Exception):
            tracking.terminate(run_id, "KILLED")
        raise
    except tracking.TrackingError as exc:  # the store is gone: the run folder is what is left
        _failed(run_id, folder, result, exc)
        raise
    except Exception as exc:  # noqa: BLE001 - any failure ends the run FAILED, the sweep goes on
        _failed(run_id, folder, result, exc)
        return result
    if result.status == "REQUEUED":  # the requeued job resumes this run: it has not ended
        _requeued(run_id, result.message)
        return result
    if sink.lost is not None:  # nothing more reaches the server: the run folder has it all
        result.status = "KILLED"
        result.message = (
            f"the tracking server stopped answering ({sink.lost}); stopped at epoch "
            f"{result.epochs}, checkpointed in {folder.path}: once it is back, "
            f"cnfctl train --resume {run_id}"
        )
        raise tracking.TrackingError(f"run {run_id}: {result.message}")
    tracking.terminate(run_id, result.status)
    return result


def _rollout_gif(cfg: TrainConfig, run_id: str, folder: RunFolder, model: Any) -> None:
    """With ``train.gif``: the finished run's ``rollout.gif``, drawn from ``model`` (its final
    model, in memory) and logged to ``run_id``; not once a stop is requested. The run is finished
    and saved by then: a GIF that cannot be drawn is a warning, not a failed run."""
    if cfg.train.gif and model is not None and not STOP.requested():
        from cnfctl.experiments.launch.artifacts import rollout_gif  # the figures: only once drawn

        try:
            gif = rollout_gif(cfg, model, folder.gif)
        except Exception as exc:  # noqa: BLE001 - the run itself is done and saved
            print(f"warning: run {run_id}: rollout.gif not drawn ({first_line(exc)})", flush=True)
            return
        tracking.log_artifact(run_id, gif)


def _requeued(run_id: str, message: str) -> None:
    """A run whose Slurm job was requeued goes back to SCHEDULED (tags ``cnfctl.requeues``,
    ``cnfctl.note``); the requeued job resumes it."""
    run = tracking.get_run(run_id)
    n = int(run.data.tags.get("cnfctl.requeues", "0")) + 1 if run is not None else 1
    tracking.set_tags(run_id, {"cnfctl.requeues": str(n), "cnfctl.note": message})
    tracking.set_status(run_id, "SCHEDULED")


def _failed(run_id: str, folder: RunFolder, result: RunResult, exc: Exception) -> None:
    """End a run that raised: ``error.txt`` (traceback), tag ``cnfctl.error``, status FAILED."""
    folder.write_error(traceback.format_exc())  # none if the disk is full
    result.status = "FAILED"
    result.message = runs.failure_message(exc, folder.path)
    with contextlib.suppress(Exception):
        tracking.set_tags(run_id, {"cnfctl.error": result.message})
        tracking.log_artifact(run_id, folder.error)
        tracking.log_artifact(run_id, folder.metrics)
    with contextlib.suppress(Exception):
        tracking.terminate(run_id, "FAILED")
