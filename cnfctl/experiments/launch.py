"""`cnfctl train`: validate every sweep point, create the tracked runs, fan out, summarize.

:func:`run_sweep` is what ``cnfctl train [OVERRIDES...]`` calls:

1. every sweep point (``seed=0..9``, ``policy=cnf_n,cnf_ti``, their cross product; see
   :func:`cnfctl.config.expand_sweep`) is composed and validated — any mistake is a one-line
   :class:`~cnfctl.errors.ConfigError` *before* anything is created;
2. the tracking store is configured (and, for SQLite, initialized once, here, before any worker
   starts: parallel writers then only need :func:`cnfctl.tracking.retry` on ``database is
   locked``; for many parallel jobs an MLflow server, ``tracking.uri=http://...``, is the robust
   choice);
3. one parent run for the invocation and one child run per sweep point (status SCHEDULED,
   params = the flattened resolved config, tags ``policy``, ``seed``, command line, git commit,
   package versions) and its run folder (``config.yaml``, ``command.txt``) are created;
4. the jobs :func:`cnfctl.learners.loop.train_one` run through the launcher ``launcher.name``
   (:mod:`cnfctl.experiments.launchers`: serial, local worker processes, or Slurm);
5. a summary table is printed; the parent run ends FINISHED (all children finished), FAILED
   (one failed) or KILLED (stopped by SIGTERM / Ctrl-C: running jobs checkpoint and end KILLED,
   jobs not started end KILLED).

:func:`resume` continues a run (or every unfinished child of a parent run) from its last checkpoint
into the same tracked run.

Building blocks for other commands that drive training runs (``cnfctl study``, ``cnfctl tune``):
:func:`create_runs`, :func:`finish_parent`, :func:`end_unended`, :func:`absolute_paths`,
:func:`saved_config`.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cnfctl import runs, tracking
from cnfctl.config import compose, expand_sweep
from cnfctl.envs.factory import check_env
from cnfctl.errors import ConfigError
from cnfctl.experiments.launchers import Job, run_jobs, validate_launcher
from cnfctl.learners.loop import RunResult, validate
from cnfctl.learners.stop import STOP


@dataclass
class SweepResult:
    """How a sweep (or a resume) ended: its parent run, every run's result, the stop signal."""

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


# ----------------------------------------------------------------------------- configuration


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
    from omegaconf import OmegaConf

    points = []
    for ov in expand_sweep(list(overrides)):
        cfg = OmegaConf.to_container(compose("train", ov), resolve=True)
        assert isinstance(cfg, dict)
        validate(cfg)
        validate_launcher(cfg["launcher"])
        points.append((ov, absolute_paths(cfg)))
    first = points[0][1]
    if env_check:
        check_envs([cfg for _, cfg in points])
    for key in ("launcher", "tracking", "experiment"):
        if any(cfg[key] != first[key] for _, cfg in points):
            raise ConfigError(
                f"'{key}' cannot vary within one sweep (run one `cnfctl train` per {key})"
            )
    return points


def check_envs(cfgs: Sequence[dict[str, Any]]) -> None:
    """Build and reset each distinct ``env`` group of ``cfgs`` once
    (:func:`cnfctl.envs.factory.check_env`): an unreachable start is a one-line error before
    any run is created."""
    seen = set()
    for cfg in cfgs:
        key = json.dumps(cfg["env"], sort_keys=True)
        if key not in seen:
            seen.add(key)
            check_env(cfg["env"], cfg["train"]["eval_seed"])


def create_runs(
    points: list[tuple[list[str], dict[str, Any]]], overrides: Sequence[str], command: str
) -> tuple[str, list[Job]]:
    """One parent run and a child run per ``(overrides, resolved config)`` point, created up
    front (before any fan-out, so parallel workers only write to existing runs); returns the
    parent's id and one :class:`~cnfctl.experiments.launchers.Job` per child."""
    first = points[0][1]
    experiment = str(first["experiment"])
    prov = tracking.provenance_tags(command)
    sweep = " ".join(overrides)
    parent_id = tracking.create_run(
        experiment,
        f"sweep-{time.strftime('%Y%m%d-%H%M%S')}",
        {**prov, "cnfctl.sweep": sweep, "cnfctl.n_runs": len(points), "cnfctl.role": "sweep"},
        {
            "sweep": sweep or "(none)",
            "n_runs": len(points),
            **{f"launcher.{k}": v for k, v in first["launcher"].items()},
        },
    )
    jobs: list[Job] = []
    try:
        for index, (ov, cfg) in enumerate(points):
            tags = {
                **prov,
                "mlflow.parentRunId": parent_id,
                "policy": cfg["policy"]["name"],
                "seed": cfg["seed"],
                "cnfctl.overrides": " ".join(ov),
                "cnfctl.role": "run",
            }
            name = f"{cfg['policy']['name']}-s{cfg['seed']}"
            run_id = tracking.create_run(
                experiment, name, tags, config=cfg, command=command, status="SCHEDULED"
            )
            jobs.append(Job(cfg=cfg, run_id=run_id, index=index, overrides=ov))
    except BaseException:
        for run_id in [j.run_id for j in jobs] + [parent_id]:
            with contextlib.suppress(Exception):  # best effort while failing
                tracking.mark_not_started(run_id, "KILLED", "stopped while the sweep was created")
        raise
    return parent_id, jobs


def finish_parent(parent_id: str, results: list[RunResult]) -> None:
    """Log the summary table to the parent run and end it with its children's roll-up
    (:func:`cnfctl.tracking.rolled_up`)."""
    tracking.log_text(parent_id, summary_table(results), "summary.txt")
    tracking.terminate(parent_id, tracking.rolled_up(r.status for r in results))


def end_unended(parent_id: str, jobs: list[Job]) -> None:
    """After an interrupted sweep: mark every child not yet ended, and the parent, KILLED."""
    for job in jobs:
        tracking.end_run(job.run_id, "KILLED")
    tracking.end_run(parent_id, "KILLED", force=True)


# ----------------------------------------------------------------------------- entry points


def run_sweep(overrides: Sequence[str], command: str | None = None) -> SweepResult:
    """``cnfctl train OVERRIDES...``: validate, create runs, fan out, summarize (see module doc)."""
    points = prepare(overrides)
    first = points[0][1]
    tracking.configure(first["tracking"]["uri"], first["tracking"].get("artifact_root"))
    command = runs.command_line(command)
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


def resume(run_id: str, overrides: Sequence[str] = (), command: str | None = None) -> SweepResult:
    """``cnfctl train --resume RUN_ID``: continue a run from its last checkpoint (same run).

    ``RUN_ID`` may be a sweep's parent run: then every child that is not FINISHED is resumed.
    Only ``tracking.*`` (to find the store) and ``launcher.*`` overrides are accepted; the run's own
    config is fixed (it is read from its run folder).
    """
    from omegaconf import OmegaConf

    from cnfctl.experiments import slurm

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
    run = tracking.get_run(run_id)
    if run is None:
        raise ConfigError(f"no run '{run_id}' in the tracking store {uri}")
    parent_id, targets = _resume_targets(run)
    command = runs.command_line(command)
    jobs = []
    for index, r in enumerate(sorted(targets, key=lambda r: r.info.start_time or 0)):
        if tracking.run_alive(r) or slurm.queued(r):
            where = (
                f"Slurm job {r.data.tags['cnfctl.slurm_job']}"
                if slurm.queued(r)
                else f"pid {r.data.tags.get('cnfctl.pid')}"
            )
            raise ConfigError(
                f"run '{r.info.run_id}' is still {r.info.status} ({where}); stop it first"
            )
        folder = Path(r.data.tags.get("cnfctl.run_dir", ""))
        if not (folder / "config.yaml").is_file():
            raise ConfigError(
                f"run '{r.info.run_id}' has no run folder with config.yaml "
                f"(tag cnfctl.run_dir={str(folder)!r}); cannot resume it"
            )
        job = resume_job(r, folder, base, command, index)
        job.cfg["tracking"]["uri"] = uri
        jobs.append(job)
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
        tracking.update_parent(parent_id)
    return SweepResult(parent_id or run_id, results, STOP.signum)


def _resume_targets(run: Any) -> tuple[str | None, list[Any]]:
    """``(parent id, runs to resume)`` of ``--resume RUN``: a sweep's unfinished children, or
    the run itself (a one-line error if nothing is left to do)."""
    children = tracking.child_runs(run)
    run_id = run.info.run_id
    parent_id = run_id if children else run.data.tags.get("mlflow.parentRunId")
    targets = [c for c in children if c.info.status != "FINISHED"] if children else [run]
    if not targets:
        raise ConfigError(f"every run of sweep '{run_id}' is FINISHED; nothing to resume")
    if not children and run.info.status == "FINISHED":
        raise ConfigError(f"run '{run_id}' is FINISHED; nothing to resume")
    return parent_id, targets


def resume_job(run: Any, folder: Path, current: dict[str, Any], command: str, index: int) -> Job:
    """The job continuing the tracked run ``run`` from its run folder: the folder's config (plus
    the keys added since, from ``current``: :func:`saved_config`); the command is appended to
    ``command.txt`` and the tag ``cnfctl.resumes`` counts the resumes."""
    cfg = saved_config(folder, current)
    with (folder / "command.txt").open("a") as f:
        f.write(f"# resumed: {command}\n")
    n = int(run.data.tags.get("cnfctl.resumes", "0")) + 1
    tracking.set_tags(run.info.run_id, {"cnfctl.resumes": n})
    return Job(cfg=cfg, run_id=run.info.run_id, index=index)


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
