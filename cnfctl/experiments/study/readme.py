"""The generated page of a plan (``results/README.md``, ``results/LEVERS.md``; docs/experiments.md,
"The study"): a function of the files in the results tree only — exported runs
(``runs/<name>/seed<k>/``), ``offsets/table.{md,csv}`` and the plan's record (``study.json``) —
with no clock and no current commit, so the committed page can be checked byte for byte
(``cnfctl study --report-only``). How each entry came about is told by hand elsewhere
(``HISTORY.md``, ``levers/README.md``); the page links there.

Sections: a headline line per setting and the entry × target table
(:mod:`cnfctl.experiments.study.summary`), the learning curves (Fig. 6), Table I as the paper
lays it out, final success per seed, ablations, held-out starts, env steps to the threshold,
speed, the references' Table I variants, where each entry still fails, provenance (commits,
machines, commands of each sitting).
"""

from __future__ import annotations

import json
import math
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cnfctl.errors import ConfigError
from cnfctl.experiments.study import summary
from cnfctl.experiments.study.failures import failures_markdown
from cnfctl.experiments.study.summary import fmt_steps, steps_to
from cnfctl.learners.heldout import wilson
from cnfctl.outputs import TABLE_MD


def read_record(results: Path, name: str = "study.json") -> dict[str, Any]:
    """A plan's record ``<results>/<name>`` (``{}`` if there is none)."""
    path = results / name
    return json.loads(path.read_text()) if path.is_file() else {}


def planned_entries(study: dict[str, Any]) -> list[dict[str, Any]]:
    """The entries of a record (``entries``; ``policies`` in records written before presets)."""
    return list(study.get("entries", study.get("policies", [])))


def _fmt_rate(v: Any) -> str:
    return "—" if v is None or not math.isfinite(float(v)) else f"{float(v):.2f}"


def _fmt_heldout(final: dict[str, Any]) -> str:
    """``0.93 [0.86, 0.97] of 100`` from a ``final.json``; ``—`` without the keys."""
    if not final.get("heldout_episodes"):
        return "—"
    lo, hi = final["heldout_ci95"]
    rate, n = float(final["heldout_success_rate"]), int(final["heldout_episodes"])
    return f"{rate:.2f} [{lo:.2f}, {hi:.2f}] of {n}"


def _plan(study: dict[str, Any], records: Sequence[Any]) -> dict[str, list[int]]:
    """name -> planned seeds (the record), plus the seeds exported beyond them; without a
    record, every exported entry."""
    planned = {p["name"]: list(p["seeds"]) for p in planned_entries(study)}
    for r in records:
        if planned and r.policy not in planned:
            continue
        planned.setdefault(r.policy, [])
        if r.seed not in planned[r.policy]:
            planned[r.policy] = sorted([*planned[r.policy], r.seed])
    return planned


def _heldout(records: Sequence[Any]) -> list[Any]:
    """The runs that have the held-out evaluation (``final.json``)."""
    return [r for r in records if r.final.get("heldout_episodes")]


def heldout_markdown(planned: dict[str, list[int]], records: Sequence[Any]) -> str:
    """Per entry: the held-out success of its runs (mean, range) and pooled with its 95 %
    Wilson interval."""
    lines = [
        "| entry | runs | mean held-out success | min – max | pooled [95 % interval] |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name in planned:
        runs = _heldout([r for r in records if r.policy == name])
        if not runs:
            continue
        rates = [float(r.final["heldout_success_rate"]) for r in runs]
        n = sum(int(r.final["heldout_episodes"]) for r in runs)
        k = round(
            sum(
                rate * int(r.final["heldout_episodes"]) for rate, r in zip(rates, runs, strict=True)
            )
        )
        lo, hi = wilson(k, n)
        lines.append(
            f"| {name} | {len(runs)} | {np.mean(rates):.3f} | {min(rates):.2f} – {max(rates):.2f} "
            f"| {k}/{n} [{lo:.3f}, {hi:.3f}] |"
        )
    return "\n".join(lines)


def seed_ranges(seeds: Sequence[int]) -> str:
    """``0–3, 7`` of sorted seeds (runs of consecutive seeds as a range).

    >>> seed_ranges([0, 1, 2, 3, 7, 9, 10])
    '0–3, 7, 9–10'
    """
    parts: list[list[int]] = []
    for s in sorted(seeds):
        if parts and s == parts[-1][-1] + 1:
            parts[-1].append(s)
        else:
            parts.append([s])
    return ", ".join(f"{p[0]}–{p[-1]}" if len(p) > 1 else f"{p[0]}" for p in parts)


def completion_markdown(planned: dict[str, list[int]], records: Sequence[Any]) -> str:
    """One line: every planned run finished, or how many and which seeds are missing."""
    done = {(r.policy, r.seed) for r in records}
    total = sum(len(seeds) for seeds in planned.values())
    missing = {n: [s for s in seeds if (n, s) not in done] for n, seeds in planned.items()}
    if not any(missing.values()):
        return f"**Complete**: all {total} planned runs are finished and exported."
    left = "; ".join(f"`{n}` seeds {seed_ranges(m)}" for n, m in missing.items() if m)
    return (
        f"**{total - sum(map(len, missing.values()))} of {total} planned runs finished**; not yet: "
        f"{left} (`make study` trains them). The numbers are over the finished seeds."
    )


def seed_grid_markdown(planned: dict[str, list[int]], records: Sequence[Any], thr: float) -> str:
    """policy × seed grid of final eval success (— = not finished)."""
    seeds = sorted({s for v in planned.values() for s in v})
    by = {(r.policy, r.seed): r for r in records}
    head = "| entry | " + " | ".join(f"seed {s}" for s in seeds) + f" | ≥ {thr:.0%} |"
    lines = [head, "|" + " --- |" * (len(seeds) + 2)]
    for name in planned:
        cells = []
        for s in seeds:
            rec = by.get((name, s))
            cells.append(_fmt_rate(rec.final.get("eval_success_rate")) if rec else "—")
        runs = [r for r in records if r.policy == name]
        above = sum((r.final.get("eval_success_rate") or 0.0) >= thr for r in runs)
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {above} of {len(runs)} |")
    return "\n".join(lines)


def ablation_markdown(study: dict[str, Any], records: Sequence[Any]) -> str:
    """One table per group of ``ablations`` (entries at the same learner and budget): final eval
    success per entry, mean ± std over its finished seeds, and per seed."""
    labels = entry_labels(study, records)
    out = []
    for group in study.get("ablations", []):
        lines = [
            "| entry | what | seeds | final eval success, mean ± std | per seed |",
            "| --- | --- | --- | --- | --- |",
        ]
        for name in group:
            runs = sorted((r for r in records if r.policy == name), key=lambda r: r.seed)
            vals = [float(r.final.get("eval_success_rate") or 0.0) for r in runs]
            stat = f"{np.mean(vals):.2f} ± {np.std(vals):.2f}" if vals else "—"
            per = ", ".join(f"{r.seed}: {v:.2f}" for r, v in zip(runs, vals, strict=True))
            lines.append(
                f"| {name} | {labels.get(name, '—')} | {len(runs)} | {stat} | {per or '—'} |"
            )
        out.append("\n".join(lines))
    return "\n\n".join(out)


def steps_markdown(planned: dict[str, list[int]], records: Sequence[Any], thr: float) -> str:
    """Per entry: median env steps to the first evaluation ≥ ``thr``, and per seed."""
    lines = [
        f"| entry | finished seeds | median env steps to the first evaluation ≥ {thr:.0%} "
        "| per seed |",
        "| --- | --- | --- | --- |",
    ]
    for name in planned:
        runs = sorted((r for r in records if r.policy == name), key=lambda r: r.seed)
        if not runs:
            lines.append(f"| {name} | 0 | — | — |")
            continue
        steps = [steps_to(r, thr) for r in runs]
        per = ", ".join(f"{r.seed}: {fmt_steps(v)}" for r, v in zip(runs, steps, strict=True))
        lines.append(f"| {name} | {len(runs)} | {fmt_steps(float(np.median(steps)))} | {per} |")
    return "\n".join(lines)


def provenance_markdown(study: dict[str, Any], records: Sequence[Any]) -> str:
    """Settings, commits, machines and the exact commands of the sittings."""
    sittings = study.get("sittings", [])
    commits = list(dict.fromkeys(s["commit"] for s in sittings))
    machines = list(dict.fromkeys(s["machine"] for s in sittings))
    commands = list(dict.fromkeys(s["command"] for s in sittings))
    budget = ""
    if records:
        cfg = records[0].folder.read_config() or {}
        with_train = cfg.get("train", {})
        if with_train:
            budget = (
                f"- budget per run: {with_train.get('epochs')} epochs × "
                f"{with_train.get('episodes_per_epoch')} episodes × "
                f"{cfg.get('env', {}).get('horizon')} steps; final eval: "
                f"{with_train.get('eval_episodes')} deterministic episodes\n"
            )
    per = [
        f"  - `{p['name']}`: "
        + (f"+experiment={p['preset']} " if p.get("preset") else "")
        + f"policy={p['policy']}"
        + "".join(f" {o}" for o in p["overrides"])
        + f", seeds {', '.join(map(str, p['seeds']))}"
        for p in planned_entries(study)
    ]
    results = str(study.get("results", "results"))
    plan = study.get("plan", "main")
    regenerate = (
        "cnfctl study --report-only"
        + ("" if plan == "main" else f" plan={plan}")
        + ("" if results == "results" else f" results={shlex.quote(results)}")
    )
    extra = " ".join(study.get("extra", [])) or "(none)"
    text = [
        budget + f"- overrides of every run (`extra` of conf/study.yaml, command line): `{extra}`",
        "- entries (conf/experiment/ presets):"
        if any(p.get("preset") for p in planned_entries(study))
        else "- policies:",
        *per,
        "- trained at commit(s): " + (", ".join(f"`{c}`" for c in commits) or "(not recorded)"),
        "- machine(s): " + ("; ".join(machines) or "(not recorded)"),
        "",
        "Commands (one line per sitting; each skips finished runs and resumes interrupted ones), "
        "then the one that regenerates this README from the files in this folder:",
        "",
        "```",
        *commands,
        regenerate,
        "```",
    ]
    return "\n".join(text)


def entry_labels(study: dict[str, Any], records: Sequence[Any]) -> dict[str, str]:
    """entry name -> human curve name (``CNF-TI (ARS)``, ``NN (PPO, tuned)``) from the exported
    config of its first run and the entry's overrides in study.json (the entry's name if that
    config names no policy kind)."""
    from cnfctl.experiments.drawing.figures import run_label

    overrides = {p["name"]: p.get("overrides", []) for p in planned_entries(study)}
    labels = {}
    for rec in records:
        if rec.policy not in labels:
            cfg = rec.folder.read_config() or {}
            tuned = [
                o.split("=", 1)[1] for o in overrides.get(rec.policy, []) if o.startswith("tuned=")
            ]
            known = isinstance(cfg.get("policy"), dict) and "kind" in cfg["policy"]
            labels[rec.policy] = (
                run_label(cfg, tuned[0] if tuned else None) if known else rec.policy
            )
    return labels


def speed_markdown(planned: dict[str, list[int]], records: Sequence[Any]) -> str:
    """Per entry: runs, mean wall clock per run, mean env steps/s."""
    lines = [
        "| entry | runs | wall clock per run (mean) | env steps/s (mean) |",
        "| --- | --- | --- | --- |",
    ]
    for name in planned:
        runs = [r for r in records if r.policy == name]
        if not runs:
            continue
        wall = np.mean([float(r.final.get("wall_clock_s") or math.nan) for r in runs])
        speed = np.mean([float(r.final.get("env_steps_per_s") or math.nan) for r in runs])
        lines.append(f"| {name} | {len(runs)} | {wall / 60:.1f} min | {speed:.0f} |")
    total = sum(float(r.final.get("wall_clock_s") or 0.0) for r in records)
    steps = sum(int(r.final.get("env_steps", 0)) for r in records)
    return "\n".join(lines) + (
        f"\n\nTotal: {len(records)} runs, {steps} env steps, {total / 3600:.1f} h of run wall "
        "clock (runs in parallel overlap); each run's own numbers are in its `final.json`."
    )


def _table_section(
    results: Path,
    folder: str,
    what: str,
    command: str = "eval-offsets",
    rows: Sequence[str] | None = None,
) -> list[str]:
    """A committed table's Markdown; with ``rows``, only the rows of those names (the plan's
    entries and the references) are kept."""
    table_md = results / folder / TABLE_MD
    if not table_md.is_file():
        return ["Not evaluated yet.", ""]
    lines = table_md.read_text().splitlines()
    lines = lines[1:] if lines and lines[0].startswith("# ") else lines
    if rows is not None:
        keep = {f"| {name} |" for name in rows}
        lines = [
            ln
            for ln in lines
            if not ln.startswith("| ")
            or ln.startswith(("| policy |", "| --- |"))
            or any(ln.startswith(k) for k in keep)
        ]
    body = "\n".join(lines).strip()
    return [f"From `{folder}/` (`cnfctl {command}`, {what}).", "", body, ""]


def _heldout_section(results: Path, planned: dict, records: Sequence[Any]) -> list[str]:
    return [
        "## Held-out starts",
        "",
        "Every finished run once on the held-out starts (`final.json` `heldout_*`: training "
        "distribution, reset seeds disjoint from training, validation, the 20 evaluation starts "
        "and Table I; docs/experiments.md), deterministic actions.",
        "",
        heldout_markdown(planned, records),
        "",
        *_table_section(results, "references/starts", "the reference controllers", "eval-heldout"),
    ]


#: What Table I's cells are (both layouts of the page).
TABLE1_NOTE = (
    "Successful insertions of the trials of a cell (5 per cell, deterministic actions, seeded "
    "starts), both start targets displaced by the offset. Above +0.05 m the arms cannot reach "
    "the displaced start: the trial starts where their IK lands, as the paper's +z column did "
    '(the reached displacement is in `offsets/table.md`; docs/environment.md, "Start '
    'positions").'
)


def _offsets_sections(results: Path, groups: Sequence, references: Sequence[str]) -> list[str]:
    """Table I as the paper lays it out: the best run of each entry, every run pooled."""
    return [
        "## Table I: generalization to untrained offsets",
        "",
        TABLE1_NOTE,
        "",
        "The best run of each entry (the paper's protocol; `offsets/`):",
        "",
        summary.table1_markdown(results, "offsets", groups, references),
        "",
        "Every finished run of each entry pooled, so that one lucky seed does not decide it "
        "(`offsets_pooled/`, with 95 % intervals there):",
        "",
        summary.table1_markdown(results, "offsets_pooled", groups, []),
        "",
    ]


def _records(results: Path, study: dict[str, Any]) -> tuple[dict[str, list[int]], list[Any]]:
    """The plan (:func:`_plan`) and the exported runs of its entries."""
    from cnfctl.runs import load_runs

    records = load_runs(results / "runs")
    planned = _plan(study, records)
    return planned, [r for r in records if r.policy in planned]


def _references_sections(results: Path) -> list[str]:
    """The references' Table I variants: twice the horizon, and the relative start rule."""
    return [
        "## The references' Table I at twice the horizon and with the relative start rule",
        "",
        "At 500 steps (2.08 s), what cannot be done apart from what cannot be done in 1.04 s:",
        "",
        *_table_section(results, "references/offsets_h500", "env.horizon=500"),
        "With `start_rule=relative` (the socket lowered by what the peg arm could not reach), "
        "the best cnf_ti_ars and cnf_n_ars runs and the references:",
        "",
        *_table_section(results, "offsets_relative", "start_rule=relative"),
    ]


def _groups(study: dict[str, Any], planned: dict, records: Sequence[Any]) -> list:
    """The page's groups (:func:`cnfctl.experiments.study.summary.page_groups`)."""
    by_entry = {n: [r for r in records if r.policy == n] for n in planned}
    return summary.page_groups(study, list(planned), by_entry, entry_labels(study, records))


def _cells(study: dict[str, Any], planned: dict, records: Sequence[Any], results: Path) -> dict:
    """entry -> kind -> :class:`cnfctl.experiments.study.summary.Cell`."""
    return {
        n: summary.entry_cells(n, [r for r in records if r.policy == n], len(seeds), study, results)
        for n, seeds in planned.items()
    }


def _opening(study: dict[str, Any], planned: dict, records: Sequence[Any], results: Path) -> list:
    """The headline (a line per headline group), completion, the entry × target table."""
    thr = float(study.get("targets", {}).get("threshold", 0.9))
    groups = _groups(study, planned, records)
    cells = _cells(study, planned, records, results)
    heads = summary.headline_lines(summary.headline_groups(study, groups), cells, thr)
    return [
        *[f"- {line}" for line in heads],
        "",
        completion_markdown(planned, records),
        "",
        "## Every entry against its targets",
        "",
        summary.matrix_markdown(groups, cells, thr),
        "",
        'Targets: the profiles of `conf/plans/common.yaml` (docs/experiments.md, "The study"); '
        "*open*: not decided by the seeds finished so far; a cell without a target is measured "
        "only. Final success: the 20 seeded evaluation starts at the end of training; held-out: "
        "100 further starts per run; Table I: the trials inserted (below).",
        "",
    ]


#: The lines of the top-level README.md between which :func:`summary_block` goes.
SUMMARY_BEGIN = (
    "<!-- generated by `cnfctl study --report-only` from results/ (conf/study.yaml, "
    "conf/plans/common.yaml): do not edit up to the end marker -->"
)
SUMMARY_END = "<!-- end of the generated results -->"


def summary_block(results: Path, study: dict[str, Any] | None = None) -> str:
    """The top-level README's results, between :data:`SUMMARY_BEGIN` and :data:`SUMMARY_END`:
    the headline of the main plan's page and its entry × target table, headline groups only."""
    study = read_record(results) if study is None else study
    planned, records = _records(results, study)
    thr = float(study.get("targets", {}).get("threshold", 0.9))
    groups = summary.headline_groups(study, _groups(study, planned, records))
    cells = _cells(study, planned, records, results)
    return "\n".join(
        [
            SUMMARY_BEGIN,
            *[f"- {line}" for line in summary.headline_lines(groups, cells, thr)],
            "",
            completion_markdown(planned, records),
            "",
            summary.matrix_markdown(groups, cells, thr),
            SUMMARY_END,
        ]
    )


def with_summary(text: str, block: str) -> str:
    """``text`` (the top-level README.md) with its generated results replaced by ``block``."""
    head, begin, rest = text.partition(SUMMARY_BEGIN)
    _, end, tail = rest.partition(SUMMARY_END)
    if not (begin and end):
        raise ConfigError("README.md has no generated results (its markers are missing)")
    return head + block + tail


def _curves_section(study: dict[str, Any]) -> list[str]:
    """The learning-curve figure and what it shows."""
    return [
        "## Learning curves (Fig. 6)",
        "",
        f"![learning curves]({study.get('curves', 'learning_curves.png')})",
        "",
        "As the paper's Fig. 6b/6c: return (left) and success rate (right) of the deterministic "
        "evaluations (the same 20 seeded starts for every run and epoch) against env steps, a row "
        "per setting of the table above, one colour per policy in every figure; per entry the "
        "mean over its finished seeds smoothed over 5 evaluations (thick), the raw mean (thin) "
        "and ±1 std over seeds (band). The return axis spans the smoothed means.",
        "",
    ]


def readme_text(results: Path, study: dict[str, Any] | None = None) -> str:
    """The page of a plan (its record ``study``, default ``<results>/study.json``), from the
    files of the results tree only (deterministic)."""
    study = read_record(results) if study is None else study
    planned, records = _records(results, study)
    thr = float(study.get("targets", {}).get("threshold", 0.9))
    main = study.get("plan", "main") == "main"
    plan = "" if main else f" plan={study['plan']}"
    story = (
        "how each entry came about: [HISTORY.md](HISTORY.md); the levers that led to the "
        "recipe: [levers/README.md](levers/README.md) and their page [LEVERS.md](LEVERS.md)"
        if main
        else "how each lever came about: [levers/README.md](levers/README.md); the paper's "
        "experiment and the recipe: [README.md](README.md)"
    )
    text = [
        "# The study" if main else f"# The study: the {study['plan']} plan",
        "",
        f"Generated by `cnfctl study --report-only{plan}` from the files in this folder; do not "
        f"edit ({story}).",
        "",
        *_opening(study, planned, records, results),
        *_curves_section(study),
        *_offsets_sections(results, _groups(study, planned, records), study.get("references", [])),
        "## Final success per seed",
        "",
        seed_grid_markdown(planned, records, thr),
        "",
        *(
            ["## Ablations", "", "Entries at the same learner and budget.", "", ablation, ""]
            if (ablation := ablation_markdown(study, records))
            else []
        ),
        *_heldout_section(results, planned, records),
        f"## Env steps to the first evaluation ≥ {thr:.0%}",
        "",
        steps_markdown(planned, records, thr),
        "",
        "## Runs: wall clock and speed",
        "",
        speed_markdown(planned, records),
        "",
        *_references_sections(results),
        "## Where each entry still fails",
        "",
        failures_markdown(results, list(planned), study.get("references", [])),
        "",
        "## How this was made",
        "",
        provenance_markdown(study, records),
        "",
    ]
    return "\n".join(text)


def write_readme(
    results: Path,
    out: Path | None = None,
    record: str = "study.json",
    study: dict[str, Any] | None = None,
) -> Path:
    """A plan's page (``README.md``) and its learning curves (``learning_curves.png``, a row per
    group of the page; the names of its record ``record``, or of ``study`` given in its place)
    into ``out`` (default: ``results`` itself)."""
    from cnfctl.experiments.drawing.figures import plot_rows

    out = out or results
    out.mkdir(parents=True, exist_ok=True)
    study = read_record(results, record) if study is None else study
    text = readme_text(results, study)
    planned, records = _records(results, study)
    rows = {
        title: {
            label: runs
            for name, label in labels.items()
            if (runs := [r for r in records if r.policy == name])
        }
        for title, labels in _groups(study, planned, records)
    }
    plan = "" if study.get("plan", "main") == "main" else f"The {study['plan']}: "
    title = (
        f"{plan}deterministic evaluations (20 seeded starts) against env steps, a row per setting"
    )
    title = title[0].upper() + title[1:]
    plot_rows(
        {t: g for t, g in rows.items() if g},
        out / study.get("curves", "learning_curves.png"),
        title=title,
    )
    path = out / study.get("page", "README.md")
    path.write_text(text)
    return path
