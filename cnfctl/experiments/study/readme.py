"""The generated ``results/README.md`` of the study (docs/experiments.md): a function of the
files in the results tree only — exported runs (``runs/<name>/seed<k>/``),
``offsets/table.{md,csv}``, ``study.json`` and an optional ``NOTES.md`` — with no clock and no
current commit, so the committed README can be checked byte for byte (``cnfctl study
--report-only``).

Sections: completion, the targets with met / missed computed from the data, learning curves,
final success per seed, the linear ablation, env steps to the threshold, wall clock and speed per
run, Table I, provenance (commits, machines, commands of each sitting, from ``study.json``).
"""

from __future__ import annotations

import json
import math
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cnfctl.experiments.study.failures import failures_markdown
from cnfctl.learners.heldout import wilson


def read_record(results: Path, name: str = "study.json") -> dict[str, Any]:
    """A plan's record ``<results>/<name>`` (``{}`` if there is none)."""
    path = results / name
    return json.loads(path.read_text()) if path.is_file() else {}


def planned_entries(study: dict[str, Any]) -> list[dict[str, Any]]:
    """The entries of a record (``entries``; ``policies`` in records written before presets)."""
    return list(study.get("entries", study.get("policies", [])))


def steps_to(rec: Any, threshold: float) -> float:
    """Env steps at the first deterministic evaluation whose success rate reached ``threshold``
    (inf if none did)."""
    success = rec.column("eval_success_rate")
    hits = np.flatnonzero(~np.isnan(success) & (success >= threshold))
    return float(rec.column("env_steps")[hits[0]]) if hits.size else math.inf


def _fmt_steps(v: float) -> str:
    return f"{v:.3g}" if math.isfinite(v) else "not reached"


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


def offsets_counts(table_csv: Path, policy: str) -> tuple[int, int, int]:
    """``(successes, trials, n/a cells)`` of one policy's rows of an eval-offsets table.csv
    (cells ``3/5``, ``45/50 [0.79, 0.96]``, ``2/5 (peg +0.11)`` or ``n/a``)."""
    import csv

    ok = trials = na = 0
    with table_csv.open() as f:
        rows = list(csv.reader(f))
    for row in rows[1:]:
        if row[0] != policy:
            continue
        for cell in row[3:]:
            if cell == "n/a":
                na += 1
            else:
                a, b = cell.split(" ")[0].split("/")
                ok, trials = ok + int(a), trials + int(b)
    return ok, trials, na


def _status(met: bool, decided: bool, n: int, of: int) -> str:
    if met:
        return "**met**"
    return "**missed**" if decided else f"not met yet ({n} of {of} seeds finished)"


def _seeds_above_rows(t: dict[str, Any], records: Sequence[Any], thr: float) -> list[str]:
    rows = []
    for goal in t.get("seeds_above", []):
        policy, need, of = goal["policy"], int(goal["at_least"]), int(goal["of"])
        runs = [r for r in records if r.policy == policy]
        above = sum((r.final.get("eval_success_rate") or 0.0) >= thr for r in runs)
        left = max(of - len(runs), 0)
        rows.append(
            f"| {policy}: final eval success ≥ {thr:.0%} on at least {need} of {of} seeds "
            f"| {above} of {len(runs)} finished seeds "
            f"| {_status(above >= need, above + left < need, len(runs), of)} |"
        )
    return rows


def _steps_rows(t: dict[str, Any], planned: dict, records: Sequence[Any], thr: float) -> list:
    rows = []
    for goal in t.get("steps_to_threshold", []):
        policy, limit = goal["policy"], float(goal["at_most"])
        runs = [r for r in records if r.policy == policy]
        if runs:
            median = float(np.median([steps_to(r, thr) for r in runs]))
            status = "**met**" if median <= limit else "**missed**"
            if len(runs) < len(planned.get(policy, [])):
                status += f" on the {len(runs)} of {len(planned[policy])} seeds finished so far"
            shown = f"{_fmt_steps(median)} ({len(runs)} seeds)"
        else:
            shown, status = "no finished runs", "not measured yet"
        rows.append(
            f"| {policy}: median env steps to the first evaluation ≥ {thr:.0%} at most "
            f"{limit:.3g} | {shown} | {status} |"
        )
    return rows


def _offsets_rows(t: dict[str, Any], results: Path) -> list[str]:
    rows = []
    for key, folder, what in (
        ("offsets", "offsets", "Table I, best run"),
        ("offsets_pooled", "offsets_pooled", "Table I, every run pooled"),
    ):
        table = results / folder / "table.csv"
        for goal in t.get(key, []):
            policy, need = goal["policy"], float(goal["at_least"])
            want = f"at least {need:.0%} of the trials" if need <= 1 else f"at least {need:g}"
            if not table.is_file():
                rows.append(f"| {policy}: {what}: {want} | no table yet | not measured yet |")
                continue
            ok, trials, na = offsets_counts(table, policy)
            got = ok / trials if need <= 1 and trials else ok
            shown = f"{ok} of {trials} trials" + (f" ({na} n/a cells)" if na else "")
            rows.append(
                f"| {policy}: {what}: {want} | {shown} "
                f"| {'**met**' if trials and got >= need else '**missed**'} |"
            )
    return rows


def _heldout(records: Sequence[Any]) -> list[Any]:
    """The runs that have the held-out evaluation (``final.json``)."""
    return [r for r in records if r.final.get("heldout_episodes")]


def _heldout_rows(t: dict[str, Any], planned: dict, records: Sequence[Any]) -> list[str]:
    rows = []
    for goal in t.get("heldout_mean", []):
        policy, need = goal["policy"], float(goal["at_least"])
        runs = _heldout([r for r in records if r.policy == policy])
        want = f"| {policy}: mean held-out success at least {need:.0%} "
        if not runs:
            rows.append(want + "| no held-out evaluation yet | not measured yet |")
            continue
        mean = float(np.mean([r.final["heldout_success_rate"] for r in runs]))
        status = "**met**" if mean >= need else "**missed**"
        if len(runs) < len(planned.get(policy, [])):
            status += f" on the {len(runs)} of {len(planned[policy])} seeds evaluated so far"
        rows.append(want + f"| {mean:.3f} over {len(runs)} runs | {status} |")
    return rows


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


def targets_markdown(
    study: dict[str, Any], planned: dict[str, list[int]], records: Sequence[Any], results: Path
) -> str:
    """The study's targets (``targets`` of study.json), each with what was measured and met /
    missed, from the data."""
    t = study.get("targets")
    if not t:
        return "No targets recorded in study.json."
    thr = float(t["threshold"])
    lines = ["| target | measured | status |", "| --- | --- | --- |"]
    lines += _seeds_above_rows(t, records, thr)
    lines += _steps_rows(t, planned, records, thr)
    lines += _offsets_rows(t, results)
    lines += _heldout_rows(t, planned, records)
    return "\n".join(lines)


def completion_markdown(planned: dict[str, list[int]], records: Sequence[Any]) -> str:
    """Complete, or which seeds are missing (and which are finished for every policy)."""
    done = {n: sorted(r.seed for r in records if r.policy == n) for n in planned}
    missing = {n: [s for s in seeds if s not in done[n]] for n, seeds in planned.items()}
    plan = "Planned: " + ", ".join(f"{n} × {len(s)} seeds" for n, s in planned.items()) + "."
    if not any(missing.values()):
        return f"{plan} **The study is complete**: every planned run is finished and exported."
    parts = [f"{n} {len(done[n])} of {len(seeds)} seeds" for n, seeds in planned.items()]
    sets = [set(done[n]) for n, seeds in planned.items() if seeds]
    common = sorted(set.intersection(*sets)) if sets else []
    return (
        f"{plan} **Incomplete**: {', '.join(parts)} finished; seeds finished for every policy: "
        f"{', '.join(map(str, common)) or 'none'}. The numbers below are over the finished "
        "seeds. The study is resumable: rerun the same `cnfctl study` command (`make study`)."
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
        per = ", ".join(f"{r.seed}: {_fmt_steps(v)}" for r, v in zip(runs, steps, strict=True))
        lines.append(f"| {name} | {len(runs)} | {_fmt_steps(float(np.median(steps)))} | {per} |")
    return "\n".join(lines)


def runs_markdown(planned: dict[str, list[int]], records: Sequence[Any]) -> str:
    """Per run: run id, final eval success and return, env steps, wall clock, env steps/s."""
    lines = [
        "| policy | seed | run id | final eval success | held-out success [95 %] "
        "| final eval return | env steps | wall clock | env steps/s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    order = {n: i for i, n in enumerate(planned)}
    for r in sorted(records, key=lambda r: (order.get(r.policy, len(order)), r.seed)):
        f = r.final
        wall = f.get("wall_clock_s")
        lines.append(
            f"| {r.policy} | {r.seed} | `{f.get('run_id', '')}` "
            f"| {_fmt_rate(f.get('eval_success_rate'))} | {_fmt_heldout(f)} "
            f"| {float(f.get('eval_return') or math.nan):.1f} | {int(f.get('env_steps', 0))} "
            f"| {'—' if wall is None else f'{float(wall) / 3600:.2f} h'} "
            f"| {float(f.get('env_steps_per_s') or math.nan):.0f} |"
        )
    total = sum(float(r.final.get("wall_clock_s") or 0.0) for r in records)
    steps = sum(int(r.final.get("env_steps", 0)) for r in records)
    return "\n".join(lines) + (
        f"\n\nTotal: {len(records)} runs, {steps} env steps, {total / 3600:.1f} h of run wall "
        "clock (runs in parallel overlap)."
    )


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
    config of its first run and the entry's overrides in study.json."""
    from cnfctl.experiments.figures import run_label

    overrides = {p["name"]: p.get("overrides", []) for p in planned_entries(study)}
    labels = {}
    for rec in records:
        if rec.policy not in labels:
            cfg = rec.folder.read_config() or {}
            tuned = [
                o.split("=", 1)[1] for o in overrides.get(rec.policy, []) if o.startswith("tuned=")
            ]
            labels[rec.policy] = run_label(cfg, tuned[0] if tuned else None)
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
    return "\n".join(lines)


def _table_section(
    results: Path,
    folder: str,
    what: str,
    command: str = "eval-offsets",
    rows: Sequence[str] | None = None,
) -> list[str]:
    """A committed table's Markdown; with ``rows``, only the rows of those names (the plan's
    entries and the references) are kept."""
    table_md = results / folder / "table.md"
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


def _offsets_sections(results: Path, rows: Sequence[str] | None = None) -> list[str]:
    """Table I (best run, with the references' rows), pooled (the rows of ``rows`` only, if
    given), the references at 500 steps and the relative start rule."""
    best = "the best run of each entry, the paper's protocol"
    return [
        "## Generalization to untrained offsets (Table I)",
        "",
        *_table_section(results, "offsets", best, rows=rows),
        "Pooled over every finished run of each entry, so that one lucky seed does not decide it:",
        "",
        *_table_section(results, "offsets_pooled", "every run of each entry", rows=rows),
        "The reference controllers at twice the horizon (500 steps, 2.08 s), a named variant "
        "that separates what cannot be done from what cannot be done in 1.04 s:",
        "",
        *_table_section(results, "references/offsets_h500", "env.horizon=500"),
        "The alternative start rule (`start_rule=relative`: the socket lowered by what the peg "
        "arm could not reach), the best cnf_ti_ars and cnf_n_ars runs and the references:",
        "",
        *_table_section(results, "offsets_relative", "start_rule=relative"),
    ]


def _records(results: Path, study: dict[str, Any]) -> tuple[dict[str, list[int]], list[Any]]:
    """The plan (:func:`_plan`) and the exported runs of its entries."""
    from cnfctl.runs import load_runs

    records = load_runs(results / "runs")
    planned = _plan(study, records)
    return planned, [r for r in records if r.policy in planned]


def readme_text(results: Path, study: dict[str, Any] | None = None) -> str:
    """The page of a plan (its record ``study``, default ``<results>/study.json``), from the
    files of the results tree only (deterministic)."""
    study = read_record(results) if study is None else study
    planned, records = _records(results, study)
    thr = float(study.get("targets", {}).get("threshold", 0.9))
    labels = entry_labels(study, records)
    main = study.get("plan", "main") == "main"
    notes = results / "NOTES.md"
    plan = "" if main else f" plan={study['plan']}"
    text = [
        "# The study" if main else f"# The study: the {study['plan']} plan",
        "",
        f"Generated by `cnfctl study --report-only{plan}` from the files in this folder; do not "
        "edit" + (" (notes go to `NOTES.md`)." if main else "."),
        "",
    ]
    if main and notes.is_file():
        text += [notes.read_text().strip(), ""]
    text += [
        completion_markdown(planned, records),
        "",
        "## Targets",
        "",
        targets_markdown(study, planned, records, results),
        "",
        "## Learning curves",
        "",
        f"![learning curves]({study.get('curves', 'learning_curves.png')})",
        "",
        "Laid out like the paper's Fig. 6b/6c: return (left) and success rate (right) of the "
        "deterministic evaluations (the same 20 seeded starts for every run and epoch) against env "
        "steps, one row per learner on the same axes, one colour per policy; per entry the mean "
        "over its finished seeds, smoothed over 5 evaluations (thick), the raw mean (thin) and ±1 "
        "std over seeds (band). The return axis spans the smoothed means: a band or a raw dip "
        "beyond it is cut. Entries: "
        + ", ".join(f"`{n}` = {labels[n]}" for n in planned if n in labels)
        + ".",
        "",
        "## Final success per seed",
        "",
        "Final eval success: deterministic actions on the 20 seeded evaluation starts at the end "
        "of training (`final.json`).",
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
        runs_markdown(planned, records),
        "",
        *_offsets_sections(results, [*planned, *study.get("references", [])]),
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
    """A plan's page (``README.md``) and its learning curves (``learning_curves.png``; the names
    of its record ``record``, or of ``study`` given in its place) into ``out`` (default:
    ``results`` itself)."""
    from cnfctl.experiments.figures import plot_curves

    out = out or results
    out.mkdir(parents=True, exist_ok=True)
    study = read_record(results, record) if study is None else study
    text = readme_text(results, study)
    planned, records = _records(results, study)
    labels = entry_labels(study, records)
    groups = {labels[n]: [r for r in records if r.policy == n] for n in planned if n in labels}
    title = "The study: deterministic evaluations (20 seeded starts) against env steps"
    plot_curves(groups, out / study.get("curves", "learning_curves.png"), title=title)
    path = out / study.get("page", "README.md")
    path.write_text(text)
    return path
