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

from cnfctl.runs import read_yaml


def read_study_json(results: Path) -> dict[str, Any]:
    path = results / "study.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def steps_to(rec: Any, threshold: float) -> float:
    """Env steps at the first epoch whose training success rate reached ``threshold`` (inf)."""
    hits = np.flatnonzero(rec.column("success_rate") >= threshold)
    return float(rec.column("env_steps")[hits[0]]) if hits.size else math.inf


def _fmt_steps(v: float) -> str:
    return f"{v:.3g}" if math.isfinite(v) else "not reached"


def _fmt_rate(v: Any) -> str:
    return "—" if v is None or not math.isfinite(float(v)) else f"{float(v):.2f}"


def _plan(study: dict[str, Any], records: Sequence[Any]) -> dict[str, list[int]]:
    """name -> planned seeds (study.json), plus any exported entry it does not name."""
    planned = {p["name"]: list(p["seeds"]) for p in study.get("policies", [])}
    for r in records:
        planned.setdefault(r.policy, [])
        if r.seed not in planned[r.policy]:
            planned[r.policy] = sorted([*planned[r.policy], r.seed])
    return planned


def offsets_counts(table_csv: Path, policy: str) -> tuple[int, int, int]:
    """``(successes, trials, n/a cells)`` of one policy's rows of an eval-offsets table.csv."""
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
                a, b = cell.split("/")
                ok, trials = ok + int(a), trials + int(b)
    return ok, trials, na


def _status(met: bool, decided: bool, n: int, of: int) -> str:
    if met:
        return "**met**"
    return "**missed**" if decided else f"not met yet ({n} of {of} seeds finished)"


def targets_markdown(
    study: dict[str, Any],
    planned: dict[str, list[int]],
    records: Sequence[Any],
    offsets_csv: Path | None,
) -> str:
    """The study's targets (``targets`` of study.json), each with what was measured and met /
    missed, from the data."""
    t = study.get("targets")
    if not t:
        return "No targets recorded in study.json."
    thr = float(t["threshold"])
    lines = ["| target | measured | status |", "| --- | --- | --- |"]
    sa = t["seeds_above"]
    for policy in sa["policies"]:
        runs = [r for r in records if r.policy == policy]
        above = sum((r.final.get("eval_success_rate") or 0.0) > thr for r in runs)
        left = int(sa["of"]) - len(runs)
        met = above >= int(sa["at_least"])
        lines.append(
            f"| {policy}: final eval success above {thr:.0%} on at least {sa['at_least']} of "
            f"{sa['of']} seeds | {above} of {len(runs)} finished seeds "
            f"| {_status(met, above + max(left, 0) < int(sa['at_least']), len(runs), sa['of'])} |"
        )
    ot = t["offsets"]
    if offsets_csv is not None and offsets_csv.is_file():
        ok, trials, na = offsets_counts(offsets_csv, ot["policy"])
        shown = f"{ok} of {trials} trials" + (f" (unreachable n/a cells: {na})" if na else "")
        met = ok >= int(ot["at_least"])
        status = "**met**" if met else "**missed**"
        if not met and trials < int(ot["of"]):
            status += f" (only {trials} of the {ot['of']} trials are reachable)"
    else:
        shown, status = "no offsets table yet", "not measured yet"
    lines.append(
        f"| {ot['policy']}: at least {ot['at_least']} of the {ot['of']} offset trials "
        f"(Table I) | {shown} | {status} |"
    )
    st = t["steps_to_threshold"]
    runs = [r for r in records if r.policy == st["policy"]]
    if runs:
        median = float(np.median([steps_to(r, thr) for r in runs]))
        met = median < float(st["below"])
        n_planned = len(planned.get(st["policy"], []))
        status = "**met**" if met else "**missed**"
        if len(runs) < n_planned:
            status += f" on the {len(runs)} of {n_planned} seeds finished so far"
        shown = f"{_fmt_steps(median)} ({len(runs)} seeds)"
    else:
        shown, status = "no finished runs", "not measured yet"
    lines.append(
        f"| {st['policy']}: median env steps to first reach {thr:.0%} training success below "
        f"{float(st['below']):.3g} | {shown} | {status} |"
    )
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
    head = "| policy | " + " | ".join(f"seed {s}" for s in seeds) + f" | above {thr:.0%} |"
    lines = [head, "|" + " --- |" * (len(seeds) + 2)]
    for name in planned:
        cells = []
        for s in seeds:
            rec = by.get((name, s))
            cells.append(_fmt_rate(rec.final.get("eval_success_rate")) if rec else "—")
        runs = [r for r in records if r.policy == name]
        above = sum((r.final.get("eval_success_rate") or 0.0) > thr for r in runs)
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {above} of {len(runs)} |")
    return "\n".join(lines)


def ablation_markdown(study: dict[str, Any], records: Sequence[Any]) -> str:
    """For each entry that is another entry's policy with overrides (``linear`` = ``cnf_ti``
    with ``flow.layers=0``): mean final eval success of both on the seeds both finished."""
    names = {p["name"] for p in study.get("policies", [])}
    out = []
    for p in study.get("policies", []):
        base = p["policy"]
        if p["name"] == base or base not in names:
            continue
        mine = {r.seed: r for r in records if r.policy == p["name"]}
        theirs = {r.seed: r for r in records if r.policy == base}
        common = sorted(set(mine) & set(theirs))
        if not common:
            continue
        ours, base_mean = (
            float(np.mean([runs[s].final.get("eval_success_rate") or 0.0 for s in common]))
            for runs in (mine, theirs)
        )
        out.append(
            f"Ablation: `{base}` vs `{p['name']}` ({base} with {' '.join(p['overrides'])}) on "
            f"seeds {', '.join(map(str, common))}: mean final eval success "
            f"{base_mean:.2f} vs {ours:.2f}."
        )
    return "\n\n".join(out)


def steps_markdown(planned: dict[str, list[int]], records: Sequence[Any], thr: float) -> str:
    """Per policy: median env steps to first reach ``thr`` training success, and per seed."""
    lines = [
        f"| policy | finished seeds | median env steps to {thr:.0%} training success | per seed |",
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
        "| policy | seed | run id | final eval success | final eval return | env steps "
        "| wall clock | env steps/s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    order = {n: i for i, n in enumerate(planned)}
    for r in sorted(records, key=lambda r: (order.get(r.policy, len(order)), r.seed)):
        f = r.final
        wall = f.get("wall_clock_s")
        lines.append(
            f"| {r.policy} | {r.seed} | `{f.get('run_id', '')}` "
            f"| {_fmt_rate(f.get('eval_success_rate'))} "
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
        cfg = read_yaml(records[0].path / "config.yaml") or {}
        with_train = cfg.get("train", {})
        if with_train:
            budget = (
                f"- budget per run: {with_train.get('epochs')} epochs × "
                f"{with_train.get('episodes_per_epoch')} episodes × "
                f"{cfg.get('env', {}).get('horizon')} steps; final eval: "
                f"{with_train.get('eval_episodes')} deterministic episodes\n"
            )
    per = [
        f"  - `{p['name']}`: policy={p['policy']}"
        + "".join(f" {o}" for o in p["overrides"])
        + f", seeds {', '.join(map(str, p['seeds']))}"
        for p in study.get("policies", [])
    ]
    results = str(study.get("results", "results"))
    regenerate = "cnfctl study --report-only" + (
        "" if results == "results" else f" results={shlex.quote(results)}"
    )
    extra = " ".join(study.get("extra", [])) or "(none)"
    text = [
        budget + f"- overrides of every run (`extra` of conf/study.yaml, command line): `{extra}`",
        "- policies:",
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


def readme_text(results: Path) -> str:
    """The README of a results tree, from its files only (deterministic)."""
    from cnfctl.experiments.report import load_runs

    study = read_study_json(results)
    records = load_runs(results / "runs")
    planned = _plan(study, records)
    thr = float(study.get("targets", {}).get("threshold", 0.9))
    table_md = results / "offsets" / "table.md"
    table_csv = results / "offsets" / "table.csv"
    notes = results / "NOTES.md"
    text = [
        "# The study",
        "",
        "Generated by `cnfctl study --report-only` from the files in this folder; do not edit "
        "(notes go to `NOTES.md`).",
        "",
    ]
    if notes.is_file():
        text += [notes.read_text().strip(), ""]
    text += [
        completion_markdown(planned, records),
        "",
        "## Targets",
        "",
        targets_markdown(study, planned, records, table_csv if table_csv.is_file() else None),
        "",
        "## Learning curves",
        "",
        "![learning curves](learning_curves.png)",
        "",
        "Mean ± std over the finished seeds of each policy, training episodes of each epoch "
        "(stochastic actions) against env steps: return (left) and success rate (right).",
        "",
        "## Final success per seed",
        "",
        f"Final eval success: deterministic actions, seeded evaluation episodes at the end of "
        f"training (`final.json`); above {thr:.0%} means strictly more.",
        "",
        seed_grid_markdown(planned, records, thr),
        "",
        *([ablation, ""] if (ablation := ablation_markdown(study, records)) else []),
        f"## Env steps to {thr:.0%} training success",
        "",
        steps_markdown(planned, records, thr),
        "",
        "## Runs: wall clock and speed",
        "",
        runs_markdown(planned, records),
        "",
        "## Generalization to untrained offsets (Table I)",
        "",
    ]
    if table_md.is_file():
        lines = table_md.read_text().splitlines()
        body = "\n".join(lines[1:] if lines and lines[0].startswith("# ") else lines).strip()
        text += ["From `offsets/` (`cnfctl eval-offsets`, best run of each policy).", "", body, ""]
    else:
        text += ["Not evaluated yet.", ""]
    text += ["## How this was made", "", provenance_markdown(study, records), ""]
    return "\n".join(text)


def write_readme(results: Path, out: Path | None = None) -> Path:
    """``README.md`` and ``learning_curves.png`` of the results tree into ``out`` (default:
    ``results`` itself)."""
    from cnfctl.experiments.report import load_runs, plot_learning_curves

    out = out or results
    out.mkdir(parents=True, exist_ok=True)
    text = readme_text(results)
    plot_learning_curves(load_runs(results / "runs"), out / "learning_curves.png")
    path = out / "README.md"
    path.write_text(text)
    return path
