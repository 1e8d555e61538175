"""Learning curves and tables from training run folders (docs/experiments.md; paper Fig. 6b/6c).

A run folder is what :mod:`cnfctl.learners.loop` writes (``runs/train/<experiment>/<run_id>/``)
or what :func:`export_run` copies into the committed ``results/`` tree
(``results/<name>/<policy>/seed<k>/``): ``config.yaml``, ``metrics.csv`` (one row per epoch),
``final.json`` and ``model.zip``.

>>> records = []            # load_runs(Path("results/learning_check")) on a real tree
>>> summary_markdown(records).splitlines()[0]  # doctest: +ELLIPSIS
'| configuration | seed | mean training success, last 10 epochs | best eval success | ...'
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cnfctl import config_diff, runs, tracking
from cnfctl.errors import ConfigError
from cnfctl.experiments.drawing.figures import EVAL_PANELS, TRAIN_PANELS, plot_curves, run_label
from cnfctl.outputs import TABLE_MD
from cnfctl.runs import RunFolder, RunRecord, load_run

#: What an exported run folder keeps (:func:`export_run`).
RUN_FILES = runs.EXPORTED


def store_run_folders(uri: str, experiment: str) -> list[Path]:
    """The run folders of the FINISHED training runs (sweep children) of ``experiment`` in the
    store ``uri``, from their ``cnfctl.run_dir`` tag (set by
    :func:`cnfctl.experiments.launch.job.train_one`); runs whose folder is gone are left out. A
    one-line ConfigError if there are none."""
    empty = (
        f"no finished training runs in {uri} (experiment {experiment}) — run `cnfctl train` first"
    )
    if not tracking.store_exists(uri):  # not an empty new store, to find nothing in
        raise ConfigError(f"{empty} (the store does not exist)")
    tracking.configure(uri)
    query = "attributes.status = 'FINISHED' and tags.`cnfctl.role` = 'run'"
    found = tracking.search_runs(experiment, query)
    if found is None:
        raise ConfigError(empty)
    folders = sorted(
        {
            Path(r.data.tags["cnfctl.run_dir"])
            for r in found
            if "cnfctl.run_dir" in r.data.tags
            and RunFolder(r.data.tags["cnfctl.run_dir"]).finished()
        }
    )
    if not folders:
        raise ConfigError(empty)
    return folders


def load_store_runs(uri: str, experiment: str) -> list[RunRecord]:
    """:func:`store_run_folders` read as records, sorted by policy and seed."""
    records = [load_run(p) for p in store_run_folders(uri, experiment)]
    return sorted(records, key=lambda r: (r.policy, r.seed))


def report_names(runs_folder: Path) -> tuple[str, str]:
    """``(name, title)`` of a report on ``runs_folder``: its path (``results-runs``, the
    default output folder and MLflow run name) and a title naming it (the study's runs, if a
    ``study.json`` sits beside the folder: ``cnfctl study``'s results tree).

    >>> report_names(Path("some/runs"))
    ('some-runs', 'Training runs: some/runs')
    """
    shown = runs_folder.as_posix().rstrip("/")
    name = shown.strip("./").replace("/", "-") or "runs"
    if (runs_folder.parent / "study.json").is_file():
        return name, f"The study's training runs ({shown})"
    return name, f"Training runs: {shown}"


def offsets_table_for(runs_folder: Path) -> Path | None:
    """The Table I of a results tree: ``offsets/table.md`` beside ``runs_folder`` (what
    ``cnfctl study`` writes), else the newest of ``cnfctl eval-offsets``
    (:func:`latest_offsets_table`)."""
    beside = runs_folder.parent / "offsets" / TABLE_MD
    return beside if beside.is_file() else latest_offsets_table()


def latest_offsets_table(base: Path = Path("runs/eval_offsets")) -> Path | None:
    """The newest ``table.md`` of ``cnfctl eval-offsets`` below ``base`` (None if there is none)."""
    tables = [p for p in base.glob(f"*/{TABLE_MD}") if p.is_file()] if base.is_dir() else []
    return max(tables, key=lambda p: (p.stat().st_mtime, str(p))) if tables else None


OFFSETS_HEADING = "## Generalization to untrained offsets (Table I)"


def offsets_section(table: Path, records: Sequence[RunRecord] = ()) -> str:
    """The eval-offsets ``table.md`` under :data:`OFFSETS_HEADING` (its own title dropped), and
    the reader's name (:func:`record_label`) of each policy of ``records`` it names."""
    lines = table.read_text().splitlines()
    if lines and lines[0].startswith("# "):
        lines = lines[1:]
    body = "\n".join(lines).strip()
    names = {r.policy: record_label(r) for r in records}
    named = [f"`{p}` = {n}" for p, n in sorted(names.items()) if f"| {p} |" in body and p != n]
    key = f" Policies: {', '.join(named)}." if named else ""
    return f"{OFFSETS_HEADING}\n\nFrom `{table}` (`cnfctl eval-offsets`).{key}\n\n{body}\n"


def export_run(folder: Path, dest_root: Path) -> Path:
    """Copy a run folder's small files to ``dest_root/<policy>/seed<k>/`` (checkpoints are left).

    The exported ``config.yaml`` keeps what reproduces the run and drops the keys of the machine
    it ran on (:data:`cnfctl.config_diff.MACHINE_KEYS`: tracking store, launcher, run-folder root).
    """
    rec = load_run(folder)
    dest = dest_root / rec.policy / f"seed{rec.seed}"
    dest.mkdir(parents=True, exist_ok=True)
    for name in RUN_FILES:
        if (folder / name).is_file():
            shutil.copy2(folder / name, dest / name)
    cfg = RunFolder(folder).read_config()
    if cfg is not None:
        runs.write_yaml(RunFolder(dest).config, config_diff.without_machine_keys(cfg))
    return dest


def record_label(rec: RunRecord) -> str:
    """The human name of a run's configuration
    (:func:`cnfctl.experiments.drawing.figures.run_label` of its ``config.yaml``; the policy's
    name if the folder has no full config)."""
    cfg = rec.folder.read_config() or {}
    if not isinstance(cfg.get("policy"), dict) or "kind" not in cfg["policy"]:
        return rec.policy
    tuned = (cfg.get("group") or {}).get("tuned")
    return run_label(cfg, tuned=str(tuned) if tuned else None)


def plot_learning_curves(records: list[RunRecord], path: Path, title: str = "") -> list[str]:
    """Mean ± 1 std over seeds per configuration (:func:`record_label`) of (a) return and (b)
    success rate of the training episodes against env steps, and (c) the deterministic
    evaluations' success rate (the epochs where every seed was evaluated: ``train.eval_every``),
    drawn by :func:`cnfctl.experiments.drawing.figures.plot_curves` (a row per learner,
    smoothed, raw mean thin, a legend beside each row).

    Writes the figure to ``path``; returns the legend labels, one per configuration.
    """
    groups: dict[str, list[RunRecord]] = {}
    for r in sorted(records, key=lambda r: (record_label(r), r.seed)):
        groups.setdefault(record_label(r), []).append(r)
    fig = plot_curves(groups, path, panels=(*TRAIN_PANELS, EVAL_PANELS[1]), title=title)
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    return [t.get_text() for leg in legends for t in leg.get_texts()]


def summary_markdown(records: list[RunRecord], last: int = 10) -> str:
    """A Markdown table per run (named by :func:`record_label`, as in the figure): late training
    success (over the last ``last`` epochs that trained: validation epochs of
    ``algo.select=best`` have none), the best and the final deterministic evaluation's success."""
    lines = [
        f"| configuration | seed | mean training success, last {last} epochs "
        "| best eval success | final eval success | env steps | env steps/s |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in records:
        trained = r.column("success_rate")[~np.isnan(r.column("success_rate"))]
        tail = trained[-last:].mean() if trained.size else float("nan")
        evals = r.column("eval_success_rate")[~np.isnan(r.column("eval_success_rate"))]
        best = f"{evals.max():.2f}" if evals.size else "-"
        lines.append(
            f"| {record_label(r)} | {r.seed} | {tail:.2f} | {best} "
            f"| {r.final.get('eval_success_rate', float('nan')):.2f} "
            f"| {int(r.final.get('env_steps', 0))} "
            f"| {r.final.get('env_steps_per_s', float('nan')):.0f} |"
        )
    return "\n".join(lines)


def first_reaching(r: RunRecord, column: str, threshold: float) -> float:
    """Env steps at the first epoch whose ``column`` is ≥ ``threshold`` (inf if none)."""
    hits = np.flatnonzero(r.column(column) >= threshold)
    return float(r.column("env_steps")[hits[0]]) if hits.size else np.inf


def _median_steps(steps: list[float]) -> str:
    finite = [s for s in steps if np.isfinite(s)]
    if not finite:
        return "not reached"
    median = float(np.median(steps))
    shown = f"{median:.3g}" if np.isfinite(median) else "not reached by half"
    return f"{shown} ({len(finite)} of {len(steps)} seeds reach it)"


def policy_summary_markdown(records: list[RunRecord], threshold: float = 0.9) -> str:
    """Per configuration (:func:`record_label`): seeds, final eval success as mean ± std over
    seeds, how many seeds end ≥ ``threshold``, and the median env steps to the first
    deterministic evaluation ≥ ``threshold`` (and to the first epoch whose training episodes
    reach it); the study's targets, docs/experiments.md, "The study"."""
    lines = [
        "| configuration | seeds | final eval success, mean ± std "
        f"| seeds with final eval success ≥ {threshold:.0%} "
        f"| median env steps to the first evaluation ≥ {threshold:.0%} "
        f"| median env steps to training success ≥ {threshold:.0%} |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    groups: dict[str, list[RunRecord]] = {}
    for r in records:
        groups.setdefault(record_label(r), []).append(r)
    for label, group in sorted(groups.items()):
        final = np.array([r.final.get("eval_success_rate", np.nan) for r in group], dtype=float)
        above = int(np.sum(final >= threshold))
        evals = _median_steps([first_reaching(r, "eval_success_rate", threshold) for r in group])
        train = _median_steps([first_reaching(r, "success_rate", threshold) for r in group])
        lines.append(
            f"| {label} | {len(group)} | {np.nanmean(final):.2f} ± {np.nanstd(final):.2f} "
            f"| {above} | {evals} | {train} |"
        )
    return "\n".join(lines)


def commands_markdown(records: list[RunRecord]) -> list[str]:
    """The commands that made the runs (their ``command.txt``), collapsed: what every command
    shares once, then what each invocation added (``# resumed:`` lines counted, not repeated)."""
    import shlex

    lines = []
    for r in records:
        if r.folder.command.is_file():
            lines += [ln.strip() for ln in r.folder.command.read_text().splitlines()]
    resumed = {ln.removeprefix("# resumed:").strip() for ln in lines if ln.startswith("# resumed:")}
    started = {ln for ln in lines if ln and not ln.startswith("#")}
    unique = sorted(started | resumed)
    if len(unique) <= 1:
        return ["```", *unique, "```"]
    words = [shlex.split(c) for c in unique]
    common = [w for w in words[0] if all(w in ws for ws in words)]
    parts = sorted({shlex.join([w for w in ws if w not in common]) for ws in words})
    return [
        f"{len(unique)} invocations ({len(resumed)} of them also resumed interrupted runs), "
        "each the command",
        "",
        "```",
        shlex.join(common) + " …",
        "```",
        "",
        "with at `…`: " + "; ".join(f"`{p}`" if p else "nothing" for p in parts) + ".",
    ]


def cpu_description() -> str:
    """The CPU model with its family, model and vector extension (``AMD EPYC (family 26 model 2
    avx512)``): float results differ across them (docs/experiments.md, "Checking a run")."""
    import platform

    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor() or platform.machine()
    info = {k.strip(): v.strip() for k, _, v in (ln.partition(":") for ln in lines)}
    if "model name" not in info:
        return platform.processor() or platform.machine()
    ext = " avx512" if "avx512f" in info.get("flags", "").split() else ""
    family, model = info.get("cpu family"), info.get("model")
    return f"{info['model name']} (family {family} model {model}{ext})"


def machine_description() -> str:
    """One line naming the machine a result was produced on (:func:`cpu_description`, cores,
    memory, OS)."""
    import os
    import platform

    mem = ""
    try:
        kib = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kib / 2**20:.0f} GiB"
    except (OSError, ValueError, IndexError):
        pass
    system = f"{platform.system()} {platform.release()}"
    return f"{cpu_description()}, {os.cpu_count()} cores{mem}, {system}"


def write_report(
    records: list[RunRecord],
    out: Path,
    title: str,
    notes: str = "",
    offsets_table: Path | None = None,
) -> Path:
    """``learning_curves.png`` and ``README.md`` (curves, per-run table, the eval-offsets table
    ``offsets_table`` if given, commands) into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    plot_learning_curves(records, out / "learning_curves.png", title)
    text = [f"# {title}", ""]
    if notes:
        text += [notes.strip(), ""]
    text += (
        [
            "![learning curves](learning_curves.png)",
            "",
            "Curves: mean ± 1 std over seeds of the training episodes of each epoch (stochastic "
            "actions), and of the deterministic evaluations (mean actions, seeded episodes, "
            "every `train.eval_every` epochs); thick: smoothed over 5 points, thin: raw, band: "
            "±1 std over seeds. *Final eval success*: the evaluation at the end of training; "
            "*best eval success*: the best evaluation during training.",
            "",
            policy_summary_markdown(records),
            "",
            summary_markdown(records),
            "",
        ]
        + ([offsets_section(offsets_table, records)] if offsets_table is not None else [])
        + ["## How this was made", ""]
        + commands_markdown(records)
        + [
            "",
            f"- report written from commit `{runs.git_commit()}`",
            f"- machine: {machine_description()}",
            "",
        ]
    )
    path = out / "README.md"
    path.write_text("\n".join(text))
    return path


def log_report(
    folder: Path, title: str, uri: str, experiment: str = "reports", name: str = ""
) -> str:
    """Log a written report folder (PNGs, Markdown) as a tracked run ``name`` (default: the
    folder's name) of ``experiment``."""
    tracking.configure(uri)
    tags = {"cnfctl.role": "report", "cnfctl.title": title}
    with tracking.started_run(experiment, name or folder.name, tags) as run_id:
        tracking.log_artifact(run_id, folder)
    return run_id


def report_command(
    overrides: list[str],
    runs: Path | None,
    experiment: str | None,
    title: str | None,
    log: bool,
    out: Path | None = None,
    export: Path | None = None,
    notes: Path | None = None,
    offsets_table: Path | None = None,
) -> list[str]:
    """``cnfctl report``: the report of the run folders below ``runs`` (default results/runs) or
    of an MLflow ``experiment``, written to ``out`` (or ``export``, after copying the runs' small
    files there; default runs/reports/NAME), logged to MLflow if ``log``; the lines to print."""
    from cnfctl.config import compose
    from cnfctl.outputs import check_writable
    from cnfctl.runs import load_runs
    from cnfctl.schema import command_config

    uri = command_config(compose("report", overrides)).tracking.uri
    if experiment is not None:
        records = load_store_runs(uri, experiment)
        name, default_title = experiment, f"Training runs: experiment {experiment}"
    else:
        runs = runs if runs is not None else Path("results/runs")
        records = load_runs(runs)
        name, default_title = report_names(runs)
    dest = out or export or Path("runs/reports") / name
    check_writable(dest, "--out" if out else "--export" if export else "the report folder")
    if export is not None:
        for r in records:
            export_run(r.path, export)
        records = load_runs(export)
    text = notes.read_text() if notes is not None else ""
    table = offsets_table or (
        offsets_table_for(runs) if runs is not None else latest_offsets_table()
    )
    title = title or default_title
    lines = [f"report: {write_report(records, dest, title, text, table)}"]
    if log:
        lines.append(f"mlflow run: {log_report(dest, title, uri, name=name)} ({uri})")
    lines.append(f"curves: {dest / 'learning_curves.png'}")
    return lines + ([f"table I: {table}"] if table is not None else [])
