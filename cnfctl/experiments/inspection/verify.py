"""`cnfctl verify RUN...`: does a committed run follow from its config and the code?
(docs/experiments.md, "Checking a run").

A run is a finished run folder (``config.yaml``, ``command.txt``, ``metrics.csv``, ``final.json``,
``model.zip``): an exported ``results/runs/<name>/seed<k>/``, a
``runs/train/<experiment>/<run_id>/``, or a run id looked up below ``runs_dir``.
:func:`verify_run` checks it in four steps, each printed as it is done, one line per check
(``ok`` / ``MISMATCH`` with both numbers; ``--`` not compared):

1. **Provenance.** The commit and machine the run was trained at (the sitting of
   ``<results>/study.json`` that lists it, or the tag ``cnfctl.git_commit`` of its MLflow run) and
   the files of ``code`` (conf/verify.yaml) that differ between that commit and this checkout:
   where they do, the numbers may differ by design.
2. **Retrain.** The run's config (plus the keys added to the code since, at today's defaults, as
   ``cnfctl train --resume`` does) with only the machine keys changed: a scratch folder for
   ``train.out`` and a scratch SQLite store for the tracking, both removed afterwards. The tracked
   run is created as ``cnfctl train`` creates it (:func:`~cnfctl.experiments.launch.sweep.
   create_runs`) and trained by the job every launcher runs (:func:`~cnfctl.experiments.launch.
   job.train_one`: the same seeding), stopped after ``epochs`` epochs. ``train.epochs`` stays the
   run's, so the schedules, the evaluation epochs and ARS's selection phase are the run's own.
3. **Metrics.** Every column of the first ``epochs`` rows of ``metrics.csv`` against the retrain:
   bit-identical, or within ``tolerance`` (column: rtol). The timing columns
   (:data:`cnfctl.runs.TIMING_COLUMNS`) measure the machine's speed and are not compared.
4. **Model.** ``model.zip`` loaded and evaluated with mean actions on the ``train.eval_episodes``
   evaluation starts by the learner's ``evaluate_model`` (what the run's last epoch did): success
   rate and mean return against ``final.json``, mean final distance against the last row of
   ``metrics.csv``; ``final.json``'s epochs and env steps against that row.

:attr:`VerifyResult.exit_code` is 1 if any check is a mismatch. A folder that is no finished run
(or a config the code refuses) is a one-line :class:`~cnfctl.errors.ConfigError`.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cnfctl import config_diff, runs, tracking, trust
from cnfctl.config import compose
from cnfctl.errors import ConfigError, first_line, is_number, require
from cnfctl.experiments.inspection.report import machine_description
from cnfctl.experiments.launch import sweep as launch
from cnfctl.experiments.launch.job import train_one
from cnfctl.experiments.launch.launchers import launcher_settings
from cnfctl.experiments.study.plan import PLANS, entries, load_config, record_names
from cnfctl.learners import loop, safe_load
from cnfctl.learners.stop import STOP
from cnfctl.runs import RunFolder
from cnfctl.schema import TrackingSettings, TrainConfig, command_config, parse
from cnfctl.schema.commands import VerifyConfig

#: The files of a finished run folder that verify reads.
RUN_FILES = (runs.CONFIG, runs.COMMAND, runs.METRICS, runs.FINAL, runs.MODEL)
#: The root of this checkout (where ``git`` compares the code with a run's commit).
ROOT = Path(__file__).resolve().parent.parent.parent

Say = Callable[[str], None]


@dataclass
class Check:
    """One comparison: what, whether it holds (None: not compared) and the numbers.

    ``numeric``: a comparison of computed numbers (which another machine type may round
    differently), not of the files' consistency; ``excused``: a numeric difference on another
    machine type than the run's, shown as ``differs`` and not counted (``strict=false``)."""

    what: str
    ok: bool | None
    detail: str
    numeric: bool = True
    excused: bool = False

    def line(self) -> str:
        tag = (
            "--"
            if self.ok is None
            else "ok"
            if self.ok
            else "differs"
            if self.excused
            else "MISMATCH"
        )
        return f"{tag:<8} {self.what}: {self.detail}"


@dataclass
class VerifyResult:
    """The checks of one run (:func:`verify_run`)."""

    folder: Path
    checks: list[Check] = field(default_factory=list)

    @property
    def mismatches(self) -> list[Check]:
        return [c for c in self.checks if c.ok is False and not c.excused]

    @property
    def exit_code(self) -> int:
        return 1 if self.mismatches else 0


# ----------------------------------------------------------------------------- the run folder


def find_folder(ref: str, runs_dir: Path) -> Path:
    """The run folder ``ref`` (a path, or a run id below ``runs_dir``: RunFolder.resolve),
    checked to hold every file of :data:`RUN_FILES` (one-line ConfigError naming what's missing)."""
    path = Path(ref)
    require(not path.is_file(), f"{ref} is not a folder (give a run folder or a run id)")
    found = RunFolder.resolve(ref, runs_dir)
    if found is None:
        near = sorted(p.name for p in path.parent.iterdir()) if path.parent.is_dir() else []
        shown = f" ({path.parent} holds: {', '.join(near[:12])})" if near else ""
        raise ConfigError(f"no run '{ref}': no such folder, nor a run id in {runs_dir}{shown}")
    path = found.path
    require(
        RunFolder(path).config.is_file(),
        f"{path} has no {runs.CONFIG}: not a run folder (a finished run holds "
        f"{', '.join(RUN_FILES)})",
    )
    missing = [n for n in RUN_FILES if not (path / n).is_file()]
    require(
        not missing,
        f"{path} has no {', '.join(missing)}: not a finished run folder (a finished run holds "
        f"{', '.join(RUN_FILES)})",
    )
    return path


def read_final(folder: Path) -> dict[str, Any]:
    try:
        data = json.loads(RunFolder(folder).final.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{RunFolder(folder).final} is damaged ({first_line(exc)})") from None
    require(isinstance(data, dict), f"{RunFolder(folder).final} is not a JSON object")
    return data


def read_cells(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """The header and rows of a metrics CSV as the strings written (empty cells ``''``)."""
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), [dict(r) for r in reader]


# ----------------------------------------------------------------------------- provenance


@dataclass
class Provenance:
    """Where and how a run was trained, as far as the files and the store say."""

    commit: str = ""  # "" if unknown
    machine: str = ""
    source: str = ""  # where it is recorded
    command: str = ""  # command.txt's first line
    resumes: int = 0


def provenance(folder: Path, tracking_uri: str) -> Provenance:
    """The commit and machine of the run in ``folder``: the last sitting of a plan's record (in
    the results tree above an exported run) that lists it, else the run's MLflow tags."""
    lines = [ln for ln in RunFolder(folder).command.read_text().splitlines() if ln.strip()]
    prov = Provenance(command=lines[0] if lines else "", resumes=len(lines) - 1)
    key = f"{folder.parent.name}/{folder.name}"
    for study in (folder.parent.parent.parent / name for name in record_names()):
        if not study.is_file():
            continue
        try:
            sittings = json.loads(study.read_text()).get("sittings", [])
        except ValueError:
            sittings = []
        mine = [s for s in sittings if key in s.get("runs", [])]
        if mine:
            prov.commit, prov.machine = str(mine[-1]["commit"]), str(mine[-1].get("machine", ""))
            prov.source = f"{runs.shown_path(study)}, sitting '{mine[-1].get('command', '')}'"
            return prov
    if tracking.store_exists(tracking_uri):
        try:
            tracking.configure(tracking_uri)
            run = tracking.get_run(folder.name)
        except Exception:  # noqa: BLE001 - provenance is best effort
            run = None
        if run is not None:
            prov.commit = run.data.tags.get("cnfctl.git_commit", "")
            prov.source = f"tag cnfctl.git_commit of its MLflow run {folder.name}"
    return prov


def code_changes(commit: str, paths: Sequence[str]) -> list[str] | None:
    """The files under ``paths`` that differ between ``commit`` and this checkout (working tree);
    None if git cannot tell (no git, or the commit is not in this clone)."""
    sha = commit.removesuffix("-dirty")
    try:
        out = subprocess.run(
            ["git", "-C", str(ROOT), "diff", "--name-only", sha, "--", *paths],
            capture_output=True,
            text=True,
            timeout=30,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return [ln for ln in out.splitlines() if ln.strip()]


def _short(commit: str) -> str:
    """A commit's first 12 hex digits, keeping ``-dirty``."""
    return commit[:12] + ("-dirty" if commit.endswith("-dirty") else "")


def machine_type(description: str) -> str:
    """The CPU model and core count of :func:`machine_description` (what the numbers depend on).

    >>> machine_type("Intel(R) Xeon(R) Processor, 2 cores, 24 GiB, Linux 6.1")
    'Intel(R) Xeon(R) Processor, 2 cores'
    """
    return ", ".join(p.strip() for p in description.split(",")[:2])


def other_machine(prov: Provenance) -> bool:
    """Was the run trained on another machine type than this one (as far as it is recorded)?"""
    return bool(prov.machine) and machine_type(prov.machine) != machine_type(machine_description())


def provenance_checks(prov: Provenance, code: Sequence[str]) -> list[str]:
    """Lines saying how comparable the run is with what this checkout and machine produce."""
    here = machine_description()
    out = [
        f"trained by: {prov.command}"
        + (f" (resumed {prov.resumes} time(s): see command.txt)" if prov.resumes else "")
    ]
    if not prov.commit:
        out.append("note: the run's commit is not recorded: the code may differ from its own")
    else:
        changed = code_changes(prov.commit, code)
        head = runs.git_commit(ROOT)
        out.append(
            f"run's commit {_short(prov.commit)} ({prov.source}); this checkout {_short(head)}"
        )
        if prov.commit.endswith("-dirty"):
            out.append("note: the run's commit had uncommitted changes: its code is not known")
        if changed is None:
            out.append(f"note: commit {prov.commit[:12]} is not in this clone: code not compared")
        elif changed:
            out.append(
                f"note: the code differs from {prov.commit[:12]} in {len(changed)} file(s) that "
                f"can change the numbers: {', '.join(changed)}"
            )
        else:
            out.append(f"the files that make the numbers are those of {prov.commit[:12]}")
    if prov.machine:
        verdict = (
            "note: another machine type: the policy's float arithmetic may round differently"
            if other_machine(prov)
            else "same machine type"
        )
        out.append(f"trained on: {prov.machine}; here: {here} ({verdict})")
    else:
        out.append(f"note: the run's machine is not recorded; here: {here}")
    return out


# ----------------------------------------------------------------------------- the retrain


def retrain_config(folder: Path, scratch: Path, progress: bool) -> tuple[TrainConfig, list[str]]:
    """The run's config for a retrain into ``scratch``, and the keys it lacked (added to the
    code since, filled at today's defaults of its own group options)."""
    saved = RunFolder(folder).read_config()
    require(saved is not None, f"{RunFolder(folder).config} is not a YAML mapping")
    assert saved is not None
    algo, policy = saved.get("algo"), saved.get("policy")
    require(
        isinstance(algo, dict) and "name" in algo and isinstance(policy, dict) and "kind" in policy,
        f"{RunFolder(folder).config} names no algo.name or policy.kind",
    )
    current = launch.defaults_of(saved)
    cfg = launch.with_new_keys(saved, current)
    added = sorted(
        k
        for k in set(config_diff.comparable(cfg)) - set(config_diff.comparable(saved))
        if not k.startswith("group.")
    )
    typed = parse(cfg)  # the run's config, typed once
    typed.train.out, typed.train.progress, typed.train.gif = str(scratch / "runs"), progress, False
    typed.tracking = TrackingSettings(f"sqlite:///{scratch / 'mlflow.db'}", None, None)
    typed.launcher = launcher_settings(current["launcher"])  # today's default launcher
    return launch.absolute_paths(parse(typed)), added


def retrain(cfg: TrainConfig, epochs: int, command: str) -> tuple[Path, str, str]:
    """Train ``cfg``'s first ``epochs`` epochs as `cnfctl train` does (into its scratch store
    and folder); ``(run folder, status, message)``."""
    tracking.configure(cfg.tracking.uri)
    launch.check_envs([cfg])
    _, jobs = launch.create_runs([([], cfg)], [], command)
    result = train_one(cfg, jobs[0].run_id, on_epoch=lambda row: int(row["epoch"]) >= epochs)
    if STOP.requested() and STOP.signum:
        raise KeyboardInterrupt
    return Path(result.run_dir), result.status, result.message


# ----------------------------------------------------------------------------- comparisons


def _number(cell: str) -> float:
    return math.nan if cell == "" else float(cell)


def _relative(a: float, b: float) -> float:
    """``|a - b| / max(|a|, |b|)`` (0 if equal or not both numbers)."""
    if math.isnan(a) or math.isnan(b) or a == b:
        return 0.0
    return abs(a - b) / max(abs(a), abs(b))


def _same(a: float, b: float, rtol: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b or abs(a - b) <= rtol * max(abs(a), abs(b))


def compare_column(
    name: str, have: list[dict[str, str]], got: list[dict[str, str]], rtol: float
) -> Check:
    """The column ``name`` of the committed rows ``have`` against the retrained ``got``."""
    what = f"metrics.csv {name}"
    worst = 0.0
    for row_a, row_b in zip(have, got, strict=True):
        cell_a, cell_b = row_a.get(name) or "", row_b.get(name) or ""
        a, b = _number(cell_a), _number(cell_b)
        rel = _relative(a, b)
        if not _same(a, b, rtol):
            return Check(
                what,
                False,
                f"epoch {row_a['epoch']}: committed {cell_a or '(empty)'}, retrained "
                f"{cell_b or '(empty)'}" + (f" (relative difference {rel:.1e})" if rel else ""),
            )
        worst = max(worst, rel)
    span = f"epochs 1-{len(have)}" if len(have) > 1 else "epoch 1"
    if not any(r.get(name) for r in have):
        return Check(what, None, f"no value in {span}, in both")
    if rtol and worst:
        return Check(what, True, f"{span} within rtol {rtol:g} (largest {worst:.1e})")
    return Check(what, True, f"{span} bit-identical")


def compare_metrics(
    committed: Path, retrained: Path, epochs: int, tolerance: dict[str, float]
) -> list[Check]:
    """One check per column of the first ``epochs`` rows (the timing columns: one line, not
    compared)."""
    cols_a, have = read_cells(committed)
    cols_b, got = read_cells(retrained)
    checks = []
    if len(have) < epochs or len(got) != epochs:
        return [
            Check(
                "metrics.csv rows",
                False,
                f"committed {len(have)}, retrained {len(got)}, compared {epochs}",
                numeric=False,
            )
        ]
    have = have[:epochs]
    columns = [c for c in cols_a if c not in runs.TIMING_COLUMNS]
    checks.extend(compare_column(c, have, got, float(tolerance.get(c, 0.0))) for c in columns)
    new = [c for c in cols_b if c not in cols_a and any(r.get(c) for r in got)]
    if new:
        checks.append(Check("metrics.csv new columns", None, f"{', '.join(new)} (not in the run)"))
    timing = [c for c in runs.TIMING_COLUMNS if c in cols_a]
    checks.append(Check("metrics.csv " + ", ".join(timing), None, "machine speed, not compared"))
    return checks


def evaluate_zip(cfg: TrainConfig, model_zip: Path) -> dict[str, float]:
    """The learner's deterministic evaluation of ``model_zip`` on the run's evaluation starts."""
    algo = loop.learner(cfg)
    runs.check_zip(model_zip)
    vec_env = loop.make_vec_env(cfg)
    try:
        try:
            model = algo.load(model_zip, vec_env, cfg)
        except trust.Untrusted:
            raise
        except Exception as exc:  # noqa: BLE001 - a zip that is no model of this learner
            raise ConfigError(
                f"{model_zip} cannot be loaded ({type(exc).__name__}: {first_line(exc)})"
            ) from None
        return algo.evaluate(model, vec_env, cfg)
    finally:
        vec_env.close()


def model_checks(
    cfg: TrainConfig, folder: Path, final: dict[str, Any], eval_rtol: float
) -> list[Check]:
    """model.zip re-evaluated against final.json and metrics.csv's last row; final.json's epochs
    and env steps against that row."""
    _, rows = read_cells(RunFolder(folder).metrics)
    last, by = (rows[-1] if rows else {}), "metrics.csv's last row"
    checks = [
        _value_check(f"final.json {k}", final.get(k), _number(last.get(col) or ""), 0.0, by, False)
        for k, col in (("epochs", "epoch"), ("env_steps", "env_steps"))
        if k in final
    ]
    try:
        ev = evaluate_zip(cfg, RunFolder(folder).model)
    except ConfigError as exc:
        return [*checks, Check(runs.MODEL, False, first_line(exc), numeric=False)]
    n = cfg.train.eval_episodes
    for key, ref, rtol in (
        ("eval_success_rate", final.get("eval_success_rate"), 0.0),
        ("eval_return", final.get("eval_return"), eval_rtol),
    ):
        checks.append(
            _value_check(f"final.json {key}", ref, ev[key], rtol, f"model.zip on {n} starts")
        )
    checks.append(
        _value_check(
            "metrics.csv eval_final_distance (last row)",
            _number(last.get("eval_final_distance") or ""),
            ev["eval_final_distance"],
            eval_rtol,
            f"model.zip on {n} starts",
        )
    )
    return checks


def _value_check(
    what: str, ref: Any, value: float, rtol: float, by: str, numeric: bool = True
) -> Check:
    if not is_number(ref):
        return Check(what, False, f"committed {ref!r} is not a number; {by}: {value!r}", False)
    ok = _same(float(ref), float(value), rtol)
    how = "bit-identical" if float(ref) == float(value) else f"rtol {rtol:g}"
    rel = _relative(float(ref), float(value))
    detail = f"committed {ref!r}, {by}: {value!r}"
    detail += f" ({how})" if ok else f" (relative difference {rel:.1e})" if rel else ""
    return Check(what, ok, detail, numeric)


# ----------------------------------------------------------------------------- the command


def settings(vcfg: VerifyConfig) -> tuple[int, dict[str, float], float]:
    """``(epochs, tolerance, eval_rtol)`` of conf/verify.yaml (checked by its schema,
    :class:`~cnfctl.schema.commands.VerifyConfig`); ``trust`` applied."""
    trust.apply(vcfg.trust)
    return vcfg.epochs, dict(vcfg.tolerance or {}), vcfg.eval_rtol


def verify_run(
    ref: str, vcfg: VerifyConfig, say: Say, command: str = "cnfctl verify"
) -> VerifyResult:
    """Check the run ``ref`` (see the module doc), saying each line as it is done."""
    epochs, tolerance, eval_rtol = settings(vcfg)
    folder = find_folder(ref, Path(vcfg.runs_dir))
    final = read_final(folder)
    result = VerifyResult(folder)
    say(f"verify {runs.shown_path(folder)}")
    prov = provenance(folder, vcfg.tracking.uri)
    for line in provenance_checks(prov, vcfg.code):
        say(f"   {line}")
    lenient = other_machine(prov) and not vcfg.strict
    if lenient:
        say("   numeric differences are shown as 'differs' on another machine type (strict=true)")

    def report(checks: list[Check]) -> None:
        for check in checks:
            check.excused = lenient and check.numeric and check.ok is False
            say(check.line())
            result.checks.append(check)

    base = Path(vcfg.scratch) if vcfg.scratch else None
    if base is not None:
        base.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix="cnfctl-verify-", dir=base))
    try:
        cfg, new_keys = retrain_config(folder, scratch, vcfg.progress)
        if new_keys:
            keys = ", ".join(new_keys)
            say(f"   note: keys added to the code since the run, at today's defaults: {keys}")
        n, total = min(epochs, cfg.train.epochs), cfg.train.epochs
        say(f"   retraining epochs 1-{n} of {total} (seed {cfg.seed}) in a scratch folder")
        out, status, message = retrain(cfg, n, command)
        if status not in ("KILLED", "FINISHED") or not RunFolder(out).metrics.is_file():
            report([Check("retrain", False, f"{status}: {message}", numeric=False)])
        else:
            report(compare_metrics(RunFolder(folder).metrics, RunFolder(out).metrics, n, tolerance))
        report(model_checks(cfg, folder, final, eval_rtol))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    bad, differ = result.mismatches, [c for c in result.checks if c.excused]
    verdict = f"{len(bad)} MISMATCH(ES)" if bad else "ok"
    if differ:
        verdict += f" ({len(differ)} numeric difference(s) on another machine type)"
    say(f"verify {runs.shown_path(folder)}: {verdict}")
    return result


def study_folders(results: Path) -> list[str]:
    """``<results>/runs/<entry>/seed<s>`` of every entry of every plan (``s``: its first seed)."""

    plans = [entries(load_config([f"plan={name}"])[0]) for name in PLANS]
    return [str(results / "runs" / e.name / f"seed{e.seeds[0]}") for es in plans for e in es]


def write_record(out: Path, command: str, lines: Sequence[str], code: int) -> Path:
    """``out/README.md``: the command, commit, machine and date, and every line printed."""
    import os
    import time

    from cnfctl.outputs import check_writable

    check_writable(out, "--out")
    out.mkdir(parents=True, exist_ok=True)
    text = "\n".join(
        [
            "# cnfctl verify",
            "",
            'Written by `cnfctl verify` (docs/experiments.md, "Checking a run").',
            "",
            f"- command: `{command}`",
            f"- commit: {runs.git_commit(ROOT)}",
            f"- machine: {machine_description()} (nproc {os.cpu_count()})",
            f"- date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}",
            f"- exit code: {code} ({'every check ok' if code == 0 else 'mismatches below'})",
            "",
            "```",
            *lines,
            "```",
            "",
        ]
    )
    path = out / "README.md"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def run_verify(
    refs: Sequence[str],
    overrides: Sequence[str],
    say: Say,
    study: bool = False,
    out: Path | None = None,
    command: str | None = None,
) -> int:
    """``cnfctl verify``: every run of ``refs`` (and with ``study`` seed 0 of every study entry)
    checked (:func:`verify_run`); the exit code (1 if any check is a mismatch). Every folder is
    checked to be a finished run before any retrain starts."""
    vcfg: VerifyConfig = command_config(compose("verify", list(overrides)))
    settings(vcfg)
    command = runs.command_line(command)
    refs = [*refs, *(study_folders(Path(vcfg.results)) if study else [])]
    require(bool(refs), "give a run folder (or a run id), or --study")
    folders = [find_folder(r, Path(vcfg.runs_dir)) for r in refs]
    for folder in folders:
        read_final(folder)
        safe_load.check_loadable(RunFolder(folder).model)  # a refusal: before any retrain
    if out is not None:
        from cnfctl.outputs import check_writable

        check_writable(out, "--out")
    lines: list[str] = []

    def tee(line: str) -> None:
        lines.append(line)
        say(line)

    results = [verify_run(str(f), vcfg, tee, command) for f in folders]
    bad = [r for r in results if r.exit_code]
    if len(results) > 1:
        names = ", ".join(runs.shown_path(r.folder) for r in bad)
        tee(
            f"verify: {len(results) - len(bad)} of {len(results)} runs ok"
            + (f"; mismatches in {names}" if bad else "")
        )
    code = 1 if bad else 0
    if out is not None:
        say(f"record: {write_record(out, command, lines, code)}")
    return code
