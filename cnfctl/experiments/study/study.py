"""The whole study (docs/experiments.md): train every entry × seed of a plan, export, Table I,
its page.

:func:`run_study` is what ``cnfctl study [OVERRIDES...]`` (``make study``) calls, with the plan's
config: ``conf/study.yaml`` (the main plan) or ``conf/levers.yaml`` (``plan=levers``):

1. **Plan.** Every entry of ``entries`` (a name, a preset of ``conf/experiment/``, a
   ``conf/policy/`` file, its seeds and at most two overrides) × its seeds is one run, composed
   like ``cnfctl train +experiment=PRESET policy=P policy.name=NAME seed=K experiment=study``
   plus the entry's overrides, ``extra`` and the command line's other ``KEY=VALUE`` overrides.
   A run is identified by its export folder ``<results>/runs/<name>/seed<k>/``: with a
   ``final.json`` it is **done** (skipped; its ``config.yaml`` must match what the study asks
   for, else a one-line error). Otherwise a run folder ``<train.out>/<experiment>/<run_id>/``
   whose ``config.yaml`` matches is **exported**
   (finished), **resumed** (into the same MLflow run, from its last checkpoint) or **reused**
   (created but never checkpointed); else a **new** MLflow run is created (one sweep parent run per
   sitting). Launcher, tracking store and machine-only keys (``train.out``, ``train.progress``) are
   not part of the comparison, nor are keys only one of the two configs has (added by a later
   commit at their default); for a done run neither is the MLflow experiment it was trained under.
2. **Train.** All runs of the sitting go through one launcher call (``launcher.*`` of
   ``conf/study.yaml``, default ``local`` with 2 jobs), in lockstep order — seed 0 of every
   entry, then seed 1, … — so stopping early leaves the same seeds finished for every policy.
   A watcher exports each run the moment its ``final.json`` appears, so an interrupted sitting
   loses nothing. Ctrl-C / SIGTERM checkpoint the running runs; rerun to resume them.
3. **Table I.** ``cnfctl eval-offsets`` on the best exported run of each policy
   (``runs_dir=<results>/runs``, ``out=<results>/offsets``); skipped when the table there already
   evaluates the same runs with the same settings.
4. **Page.** :func:`cnfctl.experiments.study.readme.write_readme` regenerates the plan's page
   (``<results>/README.md``, ``LEVERS.md``) from the files in ``<results>`` only (runs,
   ``offsets/``, the plan's record): no clock, no current commit, so the
   committed page can be checked byte for byte (``cnfctl study --report-only``). The main
   plan's opening is also the generated part of the top-level ``README.md``
   (:func:`write_summary`).

The plan's record (``<results>/study.json``, ``levers.json``) holds its config and one entry per
sitting that trained (command, commit, machine, runs).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shlex
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cnfctl import runs, tracking
from cnfctl.config import compose
from cnfctl.errors import ConfigError, require
from cnfctl.experiments.evaluation.evaluate import best_per_policy, eval_offsets, finished_runs
from cnfctl.experiments.evaluation.references import controller_names
from cnfctl.experiments.inspection.report import export_run, machine_description
from cnfctl.experiments.launch import sweep as launch
from cnfctl.experiments.launch.launchers import Job, run_jobs
from cnfctl.experiments.study.plan import (
    PLANS,
    Unit,
    compose_run,
    entries,
    expanded_targets,
    load_config,
    plan,
    plan_table,
    top_key,
)
from cnfctl.experiments.study.projection import bare_env_rate, projection
from cnfctl.experiments.study.readme import (
    SUMMARY_BEGIN,
    read_record,
    summary_block,
    with_summary,
    write_readme,
)
from cnfctl.learners.epochs import steps_per_epoch
from cnfctl.learners.loop import RunResult
from cnfctl.learners.stop import STOP
from cnfctl.outputs import EPISODES, TABLE_CSV, TABLE_MD
from cnfctl.runs import RunFolder, record_id
from cnfctl.schema import TrackingSettings, as_dict, command_config
from cnfctl.schema.commands import EvalOffsetsConfig, StudyConfig


@dataclass
class StudyResult:
    units: list[Unit]
    trained: list[RunResult] = field(default_factory=list)  # this sitting's runs
    readme: Path | None = None
    offsets: list[Path] = field(default_factory=list)
    signum: int | None = None

    @property
    def exit_code(self) -> int:
        """0 if every run of the sitting finished; 128+signal if stopped; 1 if one failed."""
        if self.signum:
            return 128 + self.signum
        return 0 if all(r.status == "FINISHED" for r in self.trained) else 1


# ----------------------------------------------------------------------------- train


def export(folder: Path, results: Path) -> Path:
    """Copy a finished run folder's small files to ``<results>/runs/<name>/seed<k>/``."""
    return export_run(folder, results / "runs")


class Exporter:
    """Exports each run of a sitting the moment its ``final.json`` appears (a watcher thread)."""

    def __init__(self, folders: Sequence[Path], results: Path, period: float = 2.0) -> None:
        self.pending = list(folders)
        self.results = results
        self.period = period
        self.exported: list[Path] = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> Exporter:
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join()
        self.sweep()

    def _loop(self) -> None:
        while not self._stop.wait(self.period):
            self.sweep()

    def sweep(self) -> None:
        """Export every pending folder that is finished."""
        with self._lock:
            for folder in list(self.pending):
                if RunFolder(folder).finished() and RunFolder(folder).has_model():
                    dest = export(folder, self.results)
                    self.pending.remove(folder)
                    self.exported.append(dest)
                    print(f"study: exported {dest}", file=sys.stderr)


def _resume_job(unit: Unit, index: int, command: str) -> Job:
    """The job continuing ``unit``'s run folder into its tracked run (with the study's store)."""
    assert unit.folder is not None and unit.run_id is not None
    launch.refuse_untrusted(unit.folder)  # a checkpoint only unpickling could load: one line
    run = tracking.get_run(unit.run_id)
    job = launch.resume_job(run, unit.folder, as_dict(unit.cfg), command, index)
    job.cfg.tracking = unit.cfg.tracking
    return job


def _known_run(unit: Unit) -> bool:
    """Does the tracking store hold the run of ``unit``'s folder? (A one-line error if that run
    is still running: another `cnfctl study` is at work.)"""
    from cnfctl.experiments.launch import slurm

    run = tracking.get_run(str(unit.run_id))
    if run is None:
        return False
    require(
        not tracking.run_alive(run) and not slurm.queued(run),
        f"run {unit.run_id} ({unit.key}) is still RUNNING (pid {run.data.tags.get('cnfctl.pid')})"
        " — is another `cnfctl study` running?",
    )
    return True


def _update_parents(units: Sequence[Unit]) -> None:
    """After resuming runs of earlier sittings: their sweep parents follow their children."""
    import contextlib

    with contextlib.suppress(Exception):  # noqa: BLE001 - bookkeeping only
        for u in units:
            parent = tracking.get_run(str(u.run_id)).data.tags.get("mlflow.parentRunId")
            if parent:
                tracking.update_parent(parent)


def train_units(units: Sequence[Unit], cfg: StudyConfig, command: str) -> list[RunResult]:
    """Run every unit that needs training through the study's launcher; return RunResults."""
    todo = [u for u in units if u.action in ("resume", "reuse", "new")]
    if not todo:
        return []
    store = todo[0].cfg.tracking
    tracking.configure(store.uri, store.artifact_root, store.timeout)
    for u in todo:
        if u.action in ("resume", "reuse") and not _known_run(u):
            print(
                f"study: {u.folder} is not in the tracking store {store.uri}; "
                f"starting {u.key} anew",
                file=sys.stderr,
            )
            u.action, u.folder, u.run_id = "new", None, None
    launch.check_envs([u.cfg for u in todo])  # what only the env can see, before any run
    new = [u for u in todo if u.action == "new"]
    parent_id = None
    if new:
        points = [(u.overrides, u.cfg) for u in new]
        parent_id, jobs = launch.create_runs(points, [f"study {cfg.experiment}"], command)
        for u, job in zip(new, jobs, strict=True):
            u.run_id, u.folder = job.run_id, runs.run_dir(u.cfg, job.run_id)
    jobs = []
    for index, u in enumerate(todo):
        if u.action == "new":
            jobs.append(Job(cfg=u.cfg, run_id=str(u.run_id), index=index))
        else:
            jobs.append(_resume_job(u, index, command))
    print(
        f"study: training {len(jobs)} run(s) with launcher {cfg.launcher.name} "
        f"(jobs {cfg.launcher.jobs}), tracking {store.uri}",
        file=sys.stderr,
    )
    results: list[RunResult] = []
    folders = [Path(str(u.folder)) for u in todo]
    try:
        with Exporter(folders, Path(cfg.results)):
            results = run_jobs(jobs, cfg.launcher, launch.after_run)
    finally:
        _update_parents([u for u in todo if u.action != "new"])
        if parent_id is not None:
            new_ids = {u.run_id for u in new}
            mine = [r for r in results if r.run_id in new_ids]
            if mine:
                launch.finish_parent(parent_id, mine)
            else:
                launch.end_unended(parent_id, [j for j in jobs if j.run_id in new_ids])
    return results


# ----------------------------------------------------------------------------- study.json


def study_record(cfg: StudyConfig, extra: Sequence[str] = ()) -> dict[str, Any]:
    """The part of the plan's config that its page reports: the entries, the overrides of every
    run (``extra`` of the config, then those of the command line), the targets of its entries."""
    planned = entries(cfg)
    return {
        "plan": cfg.plan,
        "page": cfg.page,
        "curves": cfg.curves,
        "experiment": cfg.experiment,
        "extra": [*cfg.extra, *extra],
        "results": cfg.results,
        "entries": [  # a list: the config's order is the tables' order
            {
                "name": e.name,
                "preset": e.preset,
                "policy": e.policy,
                "seeds": list(e.seeds),
                "overrides": list(e.overrides),
            }
            for e in planned
        ],
        "targets": expanded_targets(cfg.targets, [e.name for e in planned]),
        "ablations": [list(g) for g in cfg.ablations or []],
        "groups": [  # entries as [name, note] pairs: a record's keys are written sorted
            {**g, "entries": [[n, note] for n, note in g["entries"].items()]}
            for g in cfg.groups or []
        ],
        "offsets": list(cfg.offsets),
        "references": controller_names(cfg.references),
    }


def plan_record(cfg: StudyConfig, extra: Sequence[str] = ()) -> dict[str, Any]:
    """The plan's record as conf/ has the plan now (:func:`study_record`, the planned seeds
    whatever subset a sitting trains) with the sittings of ``<results>/<record>``."""
    data = read_record(Path(cfg.results), cfg.record)
    plan = dataclasses.replace(cfg, seeds=planned_seeds(cfg.plan))
    return {**study_record(plan, extra), "sittings": list(data.get("sittings", []))}


def record_sitting(
    cfg: StudyConfig, extra: Sequence[str], command: str, keys: Sequence[str]
) -> None:
    """Write the plan's record (``<results>/study.json``): its config, and this sitting if it
    trains ``keys`` (sittings are appended; one that trains nothing leaves them as they are)."""
    results = Path(cfg.results)
    results.mkdir(parents=True, exist_ok=True)
    data = plan_record(cfg, extra)
    if keys:
        data["sittings"].append(
            {
                "command": command,
                "commit": runs.git_commit(),
                "machine": machine_description(),
                "runs": list(keys),
            }
        )
    runs.write_json(results / cfg.record, data)


def planned_seeds(plan_name: str = "main") -> Any:
    """``seeds`` of the plan's config: the plan, whatever subset one sitting trains."""
    from omegaconf import OmegaConf

    return OmegaConf.to_container(compose(PLANS[plan_name], [])).get("seeds")


def report_only(overrides: Sequence[str], out: Path | None = None) -> list[Path]:
    """``cnfctl study --report-only``: the page of the plan ``plan=`` names, or of every plan
    without it, from the files in ``<results>``. Each record's plan part is refreshed from
    conf/ (its sittings kept) and written back, unless the pages go to ``out``."""
    given = any(ov.split("=", 1)[0] == "plan" for ov in overrides)
    pages = []
    for name in [None] if given else list(PLANS):
        cfg, extra = load_config([*overrides, *([f"plan={name}"] if name else [])])
        results = Path(cfg.results)
        if not (results / "runs").is_dir():
            raise ConfigError(f"no finished runs in {results / 'runs'} yet — run `cnfctl study`")
        data = plan_record(cfg, extra)
        if not extra:  # the runs' overrides are the sittings' (a page reports what they used)
            data["extra"] = read_record(results, cfg.record).get("extra", data["extra"])
        if out is None:
            runs.write_json(results / cfg.record, data)
        pages.append(write_readme(results, out, study=data))
        if cfg.plan == "main" and out is None and (top := write_summary(results, data)):
            pages.append(top)
    return pages


#: The top-level README whose generated results a main-plan page refreshes (docs/experiments.md).
TOP_README = Path("README.md")


def write_summary(results: Path, study: dict[str, Any]) -> Path | None:
    """:data:`TOP_README`'s generated results (:func:`readme.summary_block`) rewritten from
    ``results``, the rest of the file left as it is; ``None`` (nothing written) where there is
    no such README or it has no generated results."""
    if not TOP_README.is_file() or SUMMARY_BEGIN not in (text := TOP_README.read_text()):
        return None
    TOP_README.write_text(with_summary(text, summary_block(results, study)))
    return TOP_README


# ----------------------------------------------------------------------------- Table I


#: Table I of the study: ``(folder under <results>, pool)``: the best run of each entry (the
#: paper's protocol) and every run of each entry pooled.
OFFSET_TABLES = (("offsets", False), ("offsets_pooled", True))


def _offsets_config(
    cfg: StudyConfig, extra: Sequence[str], store: TrackingSettings, name: str, pool: bool
) -> EvalOffsetsConfig:
    """The typed config of one of the study's Table I (:data:`OFFSET_TABLES`), evaluated with
    the study's launcher and tracking store."""
    results = Path(cfg.results).resolve()
    env_ov = [o for o in [*cfg.extra, *extra] if top_key(o) == "env"]
    ev = compose(
        "eval_offsets",
        [
            *env_ov,
            *cfg.offsets,
            f"runs_dir={json.dumps(str(results / 'runs'))}",
            f"out={json.dumps(str(results / name))}",
            f"pool={str(pool).lower()}",
            f"controller={json.dumps([] if pool else controller_names(cfg.references))}",
        ],
    )
    typed = command_config(ev)
    typed.launcher, typed.tracking = cfg.launcher, store
    return typed


def _same_offsets(out: Path, ev: EvalOffsetsConfig, best: dict[str, Any]) -> bool:
    """Does ``out`` hold a table of exactly these runs and evaluation settings?"""
    import csv

    from omegaconf import OmegaConf

    if not (out / TABLE_CSV).is_file() or not (out / runs.CONFIG).is_file():
        return False
    refs = {(name, "reference") for name in controller_names(ev.controller)}
    old = OmegaConf.to_container(OmegaConf.load(out / runs.CONFIG), resolve=True)
    assert isinstance(old, dict)
    new = as_dict(ev)
    old = {"start_rule": "paper", **old, "controller": controller_names(old.get("controller"))}
    new = {**new, "controller": controller_names(new.get("controller"))}
    for key in ("env", "offsets", "directions", "trials", "seed", "runs", "pool", "controller"):
        if old.get(key) != new.get(key):
            return False
    if old["start_rule"] != new["start_rule"]:
        return False
    if ev.pool:  # pooled: the same runs are listed in episodes.csv
        with (out / EPISODES).open() as f:
            have = {(r["policy"], r["run"]) for r in csv.DictReader(f)}
        want = {(r.policy, record_id(r)) for r in finished_runs(Path(ev.runs_dir))}
        return have == want | refs
    with (out / TABLE_CSV).open() as f:
        rows = list(csv.reader(f))[1:]
    return {(r[0], r[1]) for r in rows} == {(k, record_id(v)) for k, v in best.items()} | refs


def run_offsets(cfg: StudyConfig, extra: Sequence[str], store: TrackingSettings) -> list[Path]:
    """``cnfctl eval-offsets`` into ``<results>/offsets`` (the best exported run of each entry)
    and ``<results>/offsets_pooled`` (every run of each entry, pooled), each skipped when its
    table is already of the same runs and settings; ``store`` is the ``tracking`` group."""
    outs = []
    for name, pool in OFFSET_TABLES:
        ev = _offsets_config(cfg, extra, store, name, pool)
        out = Path(str(ev.out))
        best = best_per_policy(finished_runs(Path(ev.runs_dir)))
        if _same_offsets(out, ev, best):
            up_to_date = f"study: {out / TABLE_MD} is up to date (same runs and settings)"
            print(up_to_date, file=sys.stderr)
        else:
            what = "every run of" if pool else "the best run of"
            print(f"study: eval-offsets on {what} {', '.join(best)} -> {out}", file=sys.stderr)
            result = eval_offsets(ev)
            sys.stdout.write(result.table)
        outs.append(out)
    return outs


def planned_floor(
    cfg: StudyConfig, planned: Sequence[Any], extra: Sequence[str]
) -> tuple[int, float]:
    """Every planned run's env steps (its epochs x episodes x horizon) and the bare
    environment's rate measured here (:func:`~cnfctl.experiments.study.projection.bare_env_rate`):
    the study's floor."""
    steps, env = 0, None
    for e in planned:
        run = compose_run(cfg, e, e.seeds[0], extra)
        steps += steps_per_epoch(run) * run.train.epochs * len(e.seeds)
        env = env or run.env
    return steps, bare_env_rate(env) if env is not None else math.nan


# ----------------------------------------------------------------------------- the command


def run_study(
    overrides: Sequence[str],
    train: bool = True,
    dry_run: bool = False,
    command: str | None = None,
) -> StudyResult:
    """``cnfctl study``: plan, train (skip / export / resume / new), Table I, README;
    ``trust=true`` lets it resume checkpoints only unpickling can load (:mod:`cnfctl.trust`)."""
    command = command or shlex.join(["cnfctl", "study", *overrides])
    overrides = launch.take_trust(overrides)
    cfg, extra = load_config(overrides)
    units = plan(cfg, extra)
    sys.stdout.write(plan_table(units))
    result = StudyResult(units)
    if dry_run:
        planned = entries(dataclasses.replace(cfg, seeds=planned_seeds(cfg.plan), only=None))
        floor = planned_floor(cfg, planned, extra)
        sys.stdout.write(projection(Path(cfg.results), cfg.launcher, planned, units, floor))
        return result
    results = Path(cfg.results)
    for u in units:
        if u.action == "export":
            assert u.folder is not None
            print(f"study: exported {export(u.folder, results)}", file=sys.stderr)
    todo = [u.key for u in units if u.action in ("resume", "reuse", "new")] if train else []
    record_sitting(cfg, extra, command, todo)
    if todo:
        result.trained = train_units(units, cfg, command)
        result.signum = STOP.signum
        if result.signum:
            print("study: stopped; rerun the same command to resume", file=sys.stderr)
            return result
    if not (results / "runs").is_dir():
        raise ConfigError(f"no finished runs in {results / 'runs'} yet — run `cnfctl study`")
    result.offsets = run_offsets(cfg, extra, units[0].cfg.tracking)
    result.readme = write_readme(results, record=cfg.record)
    if cfg.plan == "main":
        write_summary(results, read_record(results, cfg.record))
    return result
