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
4. the jobs (:func:`cnfctl.experiments.launch.job.train_one`) run through the launcher
   ``launcher.name``
   (:mod:`cnfctl.experiments.launch.launchers`: serial, local worker processes, or Slurm);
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
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cnfctl import runs, tracking, trust
from cnfctl.config import (  # noqa: F401 - defaults_of, with_new_keys: also used from here
    GROUP_KEY,
    KEPT_GROUPS,
    PRESET_GROUP,
    compose,
    default_choices,
    defaults_of,
    expand_sweep,
    first_point,
    group_options,
    sweep_size,
    with_new_keys,
)
from cnfctl.envs.factory import check_env
from cnfctl.errors import ConfigError
from cnfctl.experiments.launch.artifacts import write_run_artifacts
from cnfctl.experiments.launch.launchers import Job, run_jobs, validate_launcher
from cnfctl.experiments.launch.naming import (
    aggregate_title,
    config_label,
    cut_name,
    distinct_labels_of,
    naming_tags,
    run_name,
    run_title,
    shared_tags,
    sweep_name,
    sweep_title,
)
from cnfctl.experiments.launch.setting import setting_line
from cnfctl.experiments.launch.summary import summary_table
from cnfctl.learners import registry, safe_load
from cnfctl.learners.loop import RunResult
from cnfctl.learners.stop import STOP
from cnfctl.outputs import check_writable
from cnfctl.runs import RunFolder
from cnfctl.schema import TrainConfig, as_dict, parse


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


def saved_config(folder: Path, current: dict[str, Any] | None = None) -> dict[str, Any]:
    """The resolved ``config.yaml`` of run folder ``folder``, to resume it: its own values, plus
    the keys added since it started, at their values in ``current`` (default: today's defaults
    of the run's own group options, :func:`defaults_of`; :func:`with_new_keys`)."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(OmegaConf.load(RunFolder(folder).config), resolve=True)
    assert isinstance(cfg, dict)
    return with_new_keys(cfg, defaults_of(cfg) if current is None else current)


def absolute_paths(cfg: TrainConfig) -> TrainConfig:
    """Make the paths of a config absolute (workers may run elsewhere: spawned, Slurm nodes)."""
    store, uri = cfg.tracking, cfg.tracking.uri
    if uri.startswith("sqlite:///") and not uri.startswith("sqlite:////"):
        store.uri = "sqlite:///" + str(Path(uri[len("sqlite:///") :]).resolve())
    elif uri.startswith("file:") and not uri.startswith("file:/"):
        store.uri = Path(uri[len("file:") :]).resolve().as_uri()
    elif "://" not in uri and not uri.startswith("file:"):
        store.uri = str(Path(uri).resolve())
    if store.artifact_root:
        store.artifact_root = str(Path(store.artifact_root).resolve())
    cfg.train.out = str(Path(cfg.train.out).resolve())
    if cfg.launcher.folder:
        cfg.launcher.folder = str(Path(cfg.launcher.folder).resolve())
    return cfg


#: A sweep point: its overrides and its typed, checked training config.
Point = tuple[list[str], TrainConfig]


def prepare(overrides: Sequence[str], env_check: bool = True) -> list[Point]:
    """Compose and check every sweep point: ``[(point overrides, its TrainConfig), ...]`` (each
    parsed once, :func:`cnfctl.schema.parse`, paths made absolute).

    Creates nothing. Launcher, tracking and experiment must be the same for all points. With
    ``env_check``, each distinct ``env`` config is built and reset once (:func:`check_env`).
    """
    check_size(overrides)
    points = []
    for ov in expand_sweep(list(overrides)):
        cfg = parse(compose("train", ov))
        validate_launcher(cfg.launcher)
        points.append((ov, absolute_paths(cfg)))
    first = as_dict(points[0][1])
    if env_check:
        check_envs([cfg for _, cfg in points])
    for key in ("launcher", "tracking", "experiment"):
        if any(as_dict(cfg)[key] != first[key] for _, cfg in points):
            raise ConfigError(
                f"'{key}' cannot vary within one sweep (run one `cnfctl train` per {key})"
            )
    return points


def check_outputs(cfg: TrainConfig) -> None:
    """The folders a run writes — ``train.out`` and, if set, ``tracking.artifact_root`` — can be
    created or written (one-line ConfigError; nothing is created): checked before any run exists,
    so that a bad location never leaves runs or run folders behind. (:func:`cnfctl.tracking.
    configure` checks the store.)"""
    check_writable(Path(cfg.train.out), "train.out")
    if cfg.tracking.artifact_root:
        check_writable(Path(cfg.tracking.artifact_root), "tracking.artifact_root")


def check_size(overrides: Sequence[str]) -> int:
    """The number of runs of a sweep, from its axes alone: printed at once if above one, and
    refused above ``launcher.max_runs`` (of its first point) before any config is built."""
    n = sweep_size(list(overrides))
    launcher = validate_launcher(compose("train", first_point(list(overrides))).launcher)
    most = launcher.max_runs
    if n > most:
        raise ConfigError(
            f"the sweep has {n} runs, more than launcher.max_runs={most}: split it, or raise "
            f"launcher.max_runs={n} to run it"
        )
    if n > 1:
        print(f"sweep: {n} runs; checking their configs", file=sys.stderr, flush=True)
    return n


def check_envs(cfgs: Sequence[TrainConfig]) -> None:
    """Build and reset each distinct ``env`` group of ``cfgs`` once
    (:func:`cnfctl.envs.factory.check_env`): an unreachable start is a one-line error before
    any run is created."""
    seen = set()
    for cfg in cfgs:
        key = json.dumps(as_dict(cfg.env), sort_keys=True)
        if key not in seen:
            seen.add(key)
            check_env(cfg.env, cfg.train.eval_seed)


def create_runs(
    points: list[Point], overrides: Sequence[str], command: str
) -> tuple[str, list[Job]]:
    """One parent run and a child run per ``(overrides, resolved config)`` point, created up
    front (before any fan-out, so parallel workers only write to existing runs), and with
    several configurations one aggregate run per configuration beside them (:func:`
    create_aggregates`); returns the parent's id and one
    :class:`~cnfctl.experiments.launch.launchers.Job` per child.

    Names say what distinguishes the runs (:func:`run_name`, :func:`sweep_name`), the parent
    carries the :data:`NAMING_TAGS` its configurations share (:func:`shared_tags`); each child
    carries its :func:`config_label` as the tag ``cnfctl.label``, by which the aggregates
    (:func:`cnfctl.tracking.update_aggregate`) group its seeds."""
    first = points[0][1]
    experiment = first.experiment
    prov = tracking.provenance_tags(command)
    sweep = " ".join(overrides)
    parent_id = tracking.create_run(
        experiment,
        sweep_name(points),
        {
            **prov,
            **tracking.process_tags(),  # a sweep still running is not resumed a second time
            **shared_tags([cfg for _, cfg in points]),
            "cnfctl.sweep": sweep,
            "cnfctl.n_runs": len(points),
            "cnfctl.title": sweep_title(points),
            "cnfctl.role": "sweep",
        },
        {
            "sweep": sweep or "(none)",
            "n_runs": len(points),
            **{f"launcher.{k}": v for k, v in as_dict(first.launcher).items()},
        },
    )
    jobs: list[Job] = []
    try:
        holders = create_aggregates(parent_id, points, prov)
        for index, (ov, cfg) in enumerate(points):
            label = config_label(cfg, ov)
            tags = {
                **prov,
                "mlflow.parentRunId": parent_id,
                **naming_tags(cfg),  # short names for the UI's columns
                "seed": cfg.seed,
                "cnfctl.overrides": " ".join(ov),
                "cnfctl.label": label,
                "cnfctl.title": run_title(cfg, ov),
                "cnfctl.role": "run",
                **({"cnfctl.aggregate": holders[label]} if label in holders else {}),
            }
            run_id = tracking.create_run(
                experiment,
                run_name(cfg, ov),
                tags,
                config=as_dict(cfg),
                command=command,
                status="SCHEDULED",
            )
            jobs.append(Job(cfg=cfg, run_id=run_id, index=index, overrides=ov))
    except BaseException:
        _abandon(parent_id, [j.run_id for j in jobs])
        raise
    return parent_id, jobs


def _abandon(parent_id: str, run_ids: list[str]) -> None:
    """Best effort while a sweep's creation fails: its runs so far, its aggregate runs and its
    parent end KILLED."""
    with contextlib.suppress(Exception):
        parent = tracking.get_run(parent_id)
        run_ids = run_ids + [h.info.run_id for h in tracking.child_runs(parent, aggregates=True)]
    for run_id in [*run_ids, parent_id]:
        with contextlib.suppress(Exception):
            tracking.mark_not_started(run_id, "KILLED", "stopped while the sweep was created")


def create_aggregates(parent_id: str, points: list[Point], prov: dict[str, str]) -> dict[str, str]:
    """With several configurations in ``points``: one aggregate run per configuration, a child
    of the sweep's parent that trains nothing (tag ``cnfctl.role`` = ``aggregate``), named by
    what tells it apart (:func:`aggregate_title`) and carrying its :data:`NAMING_TAGS`; returns
    ``{config label: its id}`` (``{}`` for one configuration: the parent is its aggregate)."""
    by_label: dict[str, list[Point]] = {}
    for ov, cfg in points:
        by_label.setdefault(config_label(cfg, ov), []).append((ov, cfg))
    if len(by_label) < 2:
        return {}
    apart = distinct_labels_of(list(by_label))
    experiment = points[0][1].experiment
    holders = {}
    for label, mine in by_label.items():
        title = aggregate_title(label, apart[label], mine)
        tags = {
            **prov,
            "mlflow.parentRunId": parent_id,
            **naming_tags(mine[0][1]),
            "cnfctl.label": label,
            "cnfctl.title": title,
            "cnfctl.role": tracking.AGGREGATE_ROLE,
            "cnfctl.n_runs": len(mine),
        }
        holders[label] = tracking.create_run(
            experiment, cut_name(title), tags, {"n_runs": len(mine)}
        )
    return holders


def finish_parent(parent_id: str, results: list[RunResult]) -> None:
    """Log the summary table and the aggregate (:func:`cnfctl.tracking.update_aggregate`) to
    the parent run and end it with its children's roll-up (:func:`cnfctl.tracking.rolled_up`)."""
    tracking.log_text(parent_id, summary_table(results), "summary.txt")
    with contextlib.suppress(Exception):  # bookkeeping: the parent must end regardless
        tracking.update_aggregate(parent_id)
    with contextlib.suppress(Exception):
        parent = tracking.get_run(parent_id)
        tracking.end_aggregates(parent, tracking.child_runs(parent))
    tracking.terminate(parent_id, tracking.rolled_up(r.status for r in results))


def after_run(job: Job, result: RunResult) -> None:
    """What follows each training run in the launching process (:func:`run_jobs`'s
    ``on_result``): a finished run's learning curve (:func:`write_run_artifacts`), then its sweep
    parent's aggregate, so the parent shows the seeds done while the sweep goes on."""
    if result.status == "FINISHED" and not STOP.requested():
        write_run_artifacts(job.cfg, job.run_id, Path(result.run_dir))
    run = tracking.get_run(job.run_id)
    parent = run.data.tags.get("mlflow.parentRunId") if run is not None else None
    if parent:
        tracking.update_aggregate(parent)


def end_unended(parent_id: str, jobs: list[Job]) -> None:
    """After an interrupted sweep: mark every child not yet ended, its aggregate runs and the
    parent KILLED."""
    for job in jobs:
        tracking.end_run(job.run_id, "KILLED")
    with contextlib.suppress(Exception):
        for holder in tracking.child_runs(tracking.get_run(parent_id), aggregates=True):
            tracking.end_run(holder.info.run_id, "KILLED")
    tracking.end_run(parent_id, "KILLED", force=True)


# ----------------------------------------------------------------------------- entry points


def run_sweep(overrides: Sequence[str], command: str | None = None) -> SweepResult:
    """``cnfctl train OVERRIDES...``: validate, create runs, fan out, summarize (see module doc)."""
    points = prepare(overrides)
    first = points[0][1]
    check_outputs(first)
    store = first.tracking
    tracking.configure(store.uri, store.artifact_root, store.timeout)
    command = runs.command_line(command)
    parent_id, jobs = create_runs(points, overrides, command)
    print(setting_line(overrides), file=sys.stderr, flush=True)  # once the input is valid
    print(
        f"sweep: {len(jobs)} run(s), launcher {first.launcher.name}, parent run "
        f"{parent_id}, tracking {store.uri}",
        file=sys.stderr,
    )
    results: list[RunResult] = []
    try:
        results = run_jobs(jobs, first.launcher, after_run)
    finally:
        if not results:  # aborted (second Ctrl-C): end whatever is not ended
            end_unended(parent_id, jobs)
        else:
            finish_parent(parent_id, results)
    return SweepResult(parent_id, results, STOP.signum)


def resume(run_id: str, overrides: Sequence[str] = (), command: str | None = None) -> SweepResult:
    """``cnfctl train --resume RUN_ID``: continue a run from its last checkpoint (same run).

    ``RUN_ID`` may be a sweep's parent run: then every child that is not FINISHED is resumed.
    A parent left RUNNING by a killed launcher is ended with its children's roll-up, also when
    nothing is left to train. Only ``tracking.*`` (to find the store), ``launcher.*`` and
    ``trust=true`` (to load a checkpoint only unpickling can: :mod:`cnfctl.trust`) overrides
    are accepted; the run's own config is fixed (it is read from its run folder).
    """
    overrides = take_trust(overrides)
    bad = [o for o in overrides if not o.lstrip("+~").startswith(("tracking", "launcher"))]
    if bad:
        raise ConfigError(
            f"with --resume only tracking.*, launcher.* and trust= overrides are allowed, "
            f"got '{bad[0]}' (the run's config is fixed)"
        )
    base = absolute_paths(parse(compose("train", list(overrides))))
    validate_launcher(base.launcher)
    uri = base.tracking.uri
    if not tracking.store_exists(uri):  # do not create an empty store to look for the run
        raise ConfigError(f"no run '{run_id}': the tracking store {uri} does not exist")
    tracking.configure(uri, base.tracking.artifact_root, base.tracking.timeout)
    run = tracking.get_run(run_id)
    if run is None:
        raise ConfigError(f"no run '{run_id}' in the tracking store {uri}")
    parent_id, targets = _resume_targets(run)
    if not targets:
        return _repaired(run, parent_id)
    targets = sorted(targets, key=lambda r: r.info.start_time or 0)
    with contextlib.ExitStack() as held:  # one resume of a run at a time (runs.LOCK)
        for r in targets:
            _check_resumable(r)
            refuse_untrusted(_run_dir(r))
            held.enter_context(RunFolder(_run_dir(r)).held(r.info.run_id))
        results = _resume_jobs(targets, base, overrides, uri, runs.command_line(command))
    if parent_id:
        tracking.update_parent(parent_id)
    return SweepResult(parent_id or run_id, results, STOP.signum)


def _run_dir(run: Any) -> Path:
    """The run folder a tracked run names (its tag ``cnfctl.run_dir``)."""
    return Path(run.data.tags.get("cnfctl.run_dir", ""))


def _resume_jobs(
    targets: list[Any], base: TrainConfig, overrides: Sequence[str], uri: str, command: str
) -> list[RunResult]:
    """Run the jobs continuing ``targets`` with the launcher of the first one's config (or of
    the ``launcher.*`` overrides given)."""
    jobs = []
    for index, r in enumerate(targets):
        job = resume_job(r, _run_dir(r), None, command, index)
        job.cfg.tracking.uri = uri
        jobs.append(job)
    launcher = (
        base.launcher
        if any(o.lstrip("+~").startswith("launcher") for o in overrides)
        else jobs[0].cfg.launcher
    )
    if launcher is not base.launcher:
        validate_launcher(launcher)
    print(f"resuming {len(jobs)} run(s) with launcher {launcher.name}", file=sys.stderr)
    return run_jobs(jobs, launcher, after_run)


def take_trust(overrides: Sequence[str]) -> list[str]:
    """``overrides`` without ``trust=true|false``, which is applied (:func:`cnfctl.trust.apply`)."""
    rest = []
    for o in overrides:
        key, _, value = o.partition("=")
        if key != "trust":
            rest.append(o)
            continue
        trust.apply({"true": True, "false": False}.get(value.strip().lower(), value))
    return rest


def refuse_untrusted(folder: Path) -> None:
    """Refuse, before any run is resumed, one whose last checkpoint only unpickling could load
    (one line, :mod:`cnfctl.trust`)."""
    cfg = RunFolder(folder).read_config() or {}
    name = (cfg.get("algo") or {}).get("name") or registry.DEFAULT
    needs = registry.get(name).resume_state
    safe_load.check_last_checkpoint(RunFolder(folder).checkpoints, needs)


def _check_resumable(run: Any) -> None:
    """Refuse a run whose process is still alive (or whose Slurm job is still queued), or
    that has no run folder."""
    from cnfctl.experiments.launch import slurm

    if tracking.run_alive(run) or slurm.queued(run):
        where = (
            f"Slurm job {run.data.tags['cnfctl.slurm_job']}"
            if slurm.queued(run)
            else f"pid {run.data.tags.get('cnfctl.pid')}"
        )
        raise ConfigError(
            f"run '{run.info.run_id}' is still {run.info.status} ({where}); stop it first"
        )
    folder = _run_dir(run)
    if not RunFolder(folder).config.is_file():
        raise ConfigError(
            f"run '{run.info.run_id}' has no run folder with config.yaml "
            f"(tag cnfctl.run_dir={str(folder)!r}); cannot resume it"
        )


def _resume_targets(run: Any) -> tuple[str | None, list[Any]]:
    """``(parent id, runs to resume)`` of ``--resume RUN``: a sweep's unfinished children, or
    the run itself. Nothing to resume is ``[]`` when a parent is left to repair (unended while
    its launcher is gone), else a one-line error."""
    children = tracking.child_runs(run)
    run_id = run.info.run_id
    if run.data.tags.get("cnfctl.role") == tracking.AGGREGATE_ROLE:
        raise ConfigError(
            f"run '{run_id}' is a configuration's aggregate, it trains nothing: resume its "
            f"sweep, --resume {run.data.tags.get('mlflow.parentRunId')}"
        )
    if children:
        if tracking.run_alive(run):
            raise ConfigError(
                f"sweep '{run_id}' is still running (pid {run.data.tags.get('cnfctl.pid')}); "
                "stop it first"
            )
        parent_id = run_id
        targets = [c for c in children if c.info.status != "FINISHED"]
    else:
        parent_id = run.data.tags.get("mlflow.parentRunId")
        targets = [] if run.info.status == "FINISHED" else [run]
    if not targets and not _needs_repair(parent_id):
        what = f"every run of sweep '{run_id}' is" if children else f"run '{run_id}' is"
        raise ConfigError(f"{what} FINISHED; nothing to resume")
    return parent_id, targets


def _needs_repair(parent_id: str | None) -> bool:
    """Is ``parent_id`` a sweep's parent left unended by a launcher that is gone?"""
    parent = tracking.get_run(parent_id) if parent_id else None
    return (
        parent is not None
        and parent.info.status not in tracking.TERMINAL
        and not tracking.run_alive(parent)
    )


def _repaired(run: Any, parent_id: str | None) -> SweepResult:
    """Nothing to train, but the parent was left unended by a launcher that is gone: end it
    with its children's roll-up and report its runs as they are."""
    assert parent_id is not None
    tracking.update_parent(parent_id)
    parent = tracking.get_run(parent_id)
    kids = tracking.child_runs(parent) if parent is not None else [run]
    status = parent.info.status if parent is not None else "?"
    what = (
        "every run of the sweep is FINISHED"
        if run.info.run_id == parent_id
        else f"run '{run.info.run_id}' is FINISHED"
    )
    print(
        f"nothing to resume: {what}; its parent run {parent_id}, left unended by a launcher "
        f"that is gone, is now {status}",
        file=sys.stderr,
    )
    return SweepResult(parent_id, [_result_of(k) for k in kids])


def _result_of(run: Any) -> RunResult:
    """The :class:`RunResult` of a tracked run that has ended, from its tags and metrics."""
    m, t = run.data.metrics, run.data.tags
    return RunResult(
        run.info.run_id,
        t.get("policy", "?"),
        int(t.get("seed", 0)),
        run.info.status,
        epochs=int(m.get("epoch", 0)),
        eval_success_rate=tracking.final_value(m, tracking.SUCCESS),
        eval_return=tracking.final_value(m, tracking.RETURN),
        wall_clock_s=float(m.get("wall_clock_total_s", 0.0)),
        run_dir=t.get("cnfctl.run_dir", ""),
    )


def resume_job(
    run: Any, folder: Path, current: dict[str, Any] | None, command: str, index: int
) -> Job:
    """The job continuing the tracked run ``run`` from its run folder: the folder's config (plus
    the keys added since, from ``current``: :func:`saved_config`), parsed; the command is
    appended to ``command.txt`` and the tag ``cnfctl.resumes`` counts the resumes."""
    cfg = parse(saved_config(folder, current))
    RunFolder(folder).append_command(f"# resumed: {command}")
    n = int(run.data.tags.get("cnfctl.resumes", "0")) + 1
    tracking.set_tags(run.info.run_id, {"cnfctl.resumes": n})
    return Job(cfg=cfg, run_id=run.info.run_id, index=index)
