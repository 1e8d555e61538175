"""Learning curves and tables from training run folders (docs/experiments.md; paper Fig. 6b/6c).

A run folder is what :mod:`cnfctl.learners.loop` writes (``runs/train/<experiment>/<run_id>/``)
or what :func:`export_run` copies into the committed ``results/`` tree
(``results/<name>/<policy>/seed<k>/``): ``config.yaml``, ``metrics.csv`` (one row per epoch),
``final.json`` and ``model.zip``.

>>> records = []            # load_runs(Path("results/learning_check")) on a real tree
>>> summary_markdown(records).splitlines()[0]  # doctest: +ELLIPSIS
'| policy | seed | first epoch with an insertion | mean success, last 10 training epochs | ...'
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from cnfctl import runs, tracking
from cnfctl.errors import ConfigError
from cnfctl.experiments.figures import EVAL_PANELS, TRAIN_PANELS, plot_curves, run_label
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


def latest_offsets_table(base: Path = Path("runs/eval_offsets")) -> Path | None:
    """The newest ``table.md`` of ``cnfctl eval-offsets`` below ``base`` (None if there is none)."""
    tables = [p for p in base.glob("*/table.md") if p.is_file()] if base.is_dir() else []
    return max(tables, key=lambda p: (p.stat().st_mtime, str(p))) if tables else None


OFFSETS_HEADING = "## Generalization to untrained offsets (Table I)"


def offsets_section(table: Path) -> str:
    """The eval-offsets ``table.md`` under :data:`OFFSETS_HEADING` (its own title dropped)."""
    lines = table.read_text().splitlines()
    if lines and lines[0].startswith("# "):
        lines = lines[1:]
    body = "\n".join(lines).strip()
    return f"{OFFSETS_HEADING}\n\nFrom `{table}` (`cnfctl eval-offsets`).\n\n{body}\n"


def export_run(folder: Path, dest_root: Path) -> Path:
    """Copy a run folder's small files to ``dest_root/<policy>/seed<k>/`` (checkpoints are left).

    The exported ``config.yaml`` keeps what reproduces the run and drops the keys of the machine
    it ran on (:data:`cnfctl.runs.MACHINE_KEYS`: tracking store, launcher, run-folder root).
    """
    rec = load_run(folder)
    dest = dest_root / rec.policy / f"seed{rec.seed}"
    dest.mkdir(parents=True, exist_ok=True)
    for name in RUN_FILES:
        if (folder / name).is_file():
            shutil.copy2(folder / name, dest / name)
    cfg = RunFolder(folder).read_config()
    if cfg is not None:
        runs.write_yaml(RunFolder(dest).config, runs.without_machine_keys(cfg))
    return dest


def record_label(rec: RunRecord) -> str:
    """The human name of a run's configuration (:func:`cnfctl.experiments.figures.run_label`
    of its ``config.yaml``; the policy's name if the folder has no full config)."""
    cfg = rec.folder.read_config() or {}
    if not isinstance(cfg.get("policy"), dict) or "kind" not in cfg["policy"]:
        return rec.policy
    tuned = (cfg.get("group") or {}).get("tuned")
    return run_label(cfg, tuned=str(tuned) if tuned else None)


def plot_learning_curves(records: list[RunRecord], path: Path, title: str = "") -> list[str]:
    """Mean ± 1 std over seeds per configuration (:func:`record_label`) of (a) return and (b)
    success rate of the training episodes against env steps, and (c) the deterministic
    evaluations' success rate (the epochs where every seed was evaluated: ``train.eval_every``),
    drawn by :func:`cnfctl.experiments.figures.plot_curves` (smoothed, raw mean thin, legend
    below the panels).

    Writes the figure to ``path``; returns the legend labels, one per configuration.
    """
    groups: dict[str, list[RunRecord]] = {}
    for r in sorted(records, key=lambda r: (record_label(r), r.seed)):
        groups.setdefault(record_label(r), []).append(r)
    fig = plot_curves(groups, path, panels=(*TRAIN_PANELS, EVAL_PANELS[1]), title=title)
    return [t.get_text() for t in fig.legends[0].get_texts()]


def summary_markdown(records: list[RunRecord], last: int = 10) -> str:
    """A Markdown table per run: first insertion, late training success (over the last ``last``
    epochs that trained: validation epochs of ``algo.select=best`` have none), final eval
    success."""
    lines = [
        "| policy | seed | first epoch with an insertion "
        f"| mean success, last {last} training epochs | final eval success "
        "| env steps | env steps/s |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in records:
        trained = r.column("success_rate")[~np.isnan(r.column("success_rate"))]
        tail = trained[-last:].mean() if trained.size else float("nan")
        hits = np.flatnonzero(r.column("success_rate") > 0)
        first = str(int(r.column("epoch")[hits[0]])) if hits.size else "never"
        lines.append(
            f"| {r.policy} | {r.seed} | {first} | {tail:.2f} "
            f"| {r.final.get('eval_success_rate', float('nan')):.2f} "
            f"| {int(r.final.get('env_steps', 0))} "
            f"| {r.final.get('env_steps_per_s', float('nan')):.0f} |"
        )
    return "\n".join(lines)


def policy_summary_markdown(records: list[RunRecord], threshold: float = 0.9) -> str:
    """Per policy: how many seeds end above ``threshold`` final eval success, and the median
    env steps at which training success first reached ``threshold`` (the study's targets,
    docs/experiments.md, "The study")."""
    lines = [
        f"| policy | seeds | seeds with final eval success ≥ {threshold:.0%} "
        f"| median env steps to {threshold:.0%} training success |",
        "| --- | --- | --- | --- |",
    ]
    for policy in sorted({r.policy for r in records}):
        group = [r for r in records if r.policy == policy]
        above = sum(r.final.get("eval_success_rate", 0.0) >= threshold for r in group)
        reached = []
        for r in group:
            hits = np.flatnonzero(r.column("success_rate") >= threshold)
            reached.append(r.column("env_steps")[hits[0]] if hits.size else np.inf)
        median = float(np.median(reached))
        shown = f"{median:.3g}" if np.isfinite(median) else "not reached"
        lines.append(f"| {policy} | {len(group)} | {above} | {shown} |")
    return "\n".join(lines)


def machine_description() -> str:
    """One line naming the machine a result was produced on (CPU model, cores, memory, OS)."""
    import os
    import platform

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kib = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kib / 2**20:.0f} GiB"
    except (OSError, ValueError, IndexError):
        pass
    return f"{cpu}, {os.cpu_count()} cores{mem}, {platform.system()} {platform.release()}"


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
    commands = sorted({r.folder.read_command() for r in records if r.folder.command.is_file()})
    text = [f"# {title}", ""]
    if notes:
        text += [notes.strip(), ""]
    text += (
        [
            "![learning curves](learning_curves.png)",
            "",
            "Curves: mean ± 1 std over seeds of the training episodes of each epoch (stochastic "
            "actions), and of the deterministic evaluations (mean actions, seeded episodes, "
            "every `train.eval_every` epochs); thick: smoothed over 5 points, thin: raw. "
            "*Final eval success*: the evaluation at the end of training.",
            "",
            policy_summary_markdown(records),
            "",
            summary_markdown(records),
            "",
        ]
        + ([offsets_section(offsets_table)] if offsets_table is not None else [])
        + [
            "## How this was made",
            "",
            "```",
        ]
        + commands
        + [
            "```",
            "",
            f"- report written from commit `{runs.git_commit()}`",
            f"- machine: {machine_description()}",
            "",
        ]
    )
    path = out / "README.md"
    path.write_text("\n".join(text))
    return path


def log_report(folder: Path, title: str, uri: str, experiment: str = "reports") -> str:
    """Log a written report folder (PNGs, Markdown) as a tracked run of ``experiment``."""
    tracking.configure(uri)
    tags = {"cnfctl.role": "report", "cnfctl.title": title}
    with tracking.started_run(experiment, folder.name, tags) as run_id:
        tracking.log_artifact(run_id, folder)
    return run_id
