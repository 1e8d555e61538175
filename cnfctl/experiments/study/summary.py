"""What a plan's page opens with (docs/experiments.md, "The study"), from the files of the
results tree only: the plan's ``groups`` (settings, each a few entries, named by display
names), every entry's measurement of each kind of target with met / missed / open where a
target profile of ``conf/plans/common.yaml`` sets one, a headline line per setting, and Table I
laid out as the paper's (a row per policy, the offsets of +z and −z as columns).

>>> Cell("10 of 10", "≥ 10 of 10", "met").markdown()
'10 of 10 (≥ 10 of 10: **met**)'
>>> Cell("0.42", "", "").markdown()
'0.42'
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cnfctl.experiments.drawing.figures import policy_name
from cnfctl.experiments.drawing.palette import display_name
from cnfctl.outputs import TABLE_CSV

#: The kinds of target in the order of the page's columns, with their column headers.
KINDS = {
    "seeds_above": "final success ≥ {thr} (seeds)",
    "heldout_mean": "held-out success (mean)",
    "steps_to_threshold": "env steps to ≥ {thr} (median)",
    "offsets": "Table I, best run",
    "offsets_pooled": "Table I, every run",
}
#: Table I's folders: the best run of each entry, and every run of each entry pooled.
OFFSET_FOLDERS = {"offsets": "offsets", "offsets_pooled": "offsets_pooled"}


@dataclass(frozen=True)
class Cell:
    """One entry's measurement of one kind: what was measured, the target (``""``: none) and
    its status (``met``, ``missed``, ``open``: not decided by the seeds finished so far)."""

    measured: str
    want: str = ""
    status: str = ""

    def markdown(self) -> str:
        """The table cell: the measurement, and the target with its status if there is one."""
        if not self.want:
            return self.measured
        status = "open" if self.status == "open" else f"**{self.status}**"
        return f"{self.measured} ({self.want}: {status})"


def steps_to(rec: Any, threshold: float) -> float:
    """Env steps at the first deterministic evaluation whose success rate reached ``threshold``
    (inf if none did)."""
    success = rec.column("eval_success_rate")
    hits = np.flatnonzero(~np.isnan(success) & (success >= threshold))
    return float(rec.column("env_steps")[hits[0]]) if hits.size else math.inf


def fmt_steps(v: float) -> str:
    """``1.8e+05``, or ``not reached``."""
    return f"{v:.3g}" if math.isfinite(v) else "not reached"


def offsets_counts(table_csv: Path, policy: str) -> tuple[int, int, int]:
    """``(successes, trials, n/a cells)`` of one policy's rows of an eval-offsets table.csv
    (cells ``3/5``, ``45/50 [0.79, 0.96]``, ``2/5 (peg +0.11)`` or ``n/a``)."""
    ok = trials = na = 0
    for row in offsets_rows(table_csv).get(policy, {}).values():
        for cell in row:
            if cell == "n/a":
                na += 1
            else:
                a, b = cell.split(" ")[0].split("/")
                ok, trials = ok + int(a), trials + int(b)
    return ok, trials, na


def offsets_rows(table_csv: Path) -> dict[str, dict[str, list[str]]]:
    """policy -> direction (``+z``, ``-z``; ``1``, ``-1`` in older tables) -> its cells."""
    if not table_csv.is_file():
        return {}
    with table_csv.open(newline="") as f:
        rows = list(csv.reader(f))
    out: dict[str, dict[str, list[str]]] = {}
    for row in rows[1:]:
        out.setdefault(row[0], {})[row[2]] = row[3:]
    return out


def offsets_header(table_csv: Path) -> list[str]:
    """The offsets of a table.csv's columns (``0.05`` …)."""
    with table_csv.open(newline="") as f:
        return next(csv.reader(f))[3:]


def _goals(study: Mapping[str, Any]) -> dict[tuple[str, str], dict[str, Any]]:
    """(kind, entry) -> its goal in the record's expanded targets."""
    targets = study.get("targets") or {}
    return {(kind, g["policy"]): g for kind in KINDS for g in targets.get(kind, [])}


def _seeds_cell(runs: Sequence[Any], planned: int, thr: float, goal: dict | None) -> Cell:
    above = sum((r.final.get("eval_success_rate") or 0.0) >= thr for r in runs)
    measured = f"{above} of {len(runs)}" + ("" if len(runs) >= planned else " finished")
    if goal is None:
        return Cell(measured)
    need, of = int(goal["at_least"]), int(goal["of"])
    left = max(of - len(runs), 0)
    status = "met" if above >= need else ("missed" if above + left < need else "open")
    return Cell(measured, f"≥ {need} of {of}", status)


def _level_cell(value: float, shown: str, goal: dict | None, key: str, higher: bool) -> Cell:
    if goal is None:
        return Cell(shown)
    limit = float(goal[key])
    met = value >= limit if higher else value <= limit
    want = (f"≥ {limit:.0%}" if limit <= 1 else f"≥ {limit:g}") if higher else f"≤ {limit:.3g}"
    return Cell(shown, want, "met" if met else "missed")


def _partial(cell: Cell, runs: Sequence[Any], planned: int) -> Cell:
    """A level met on the seeds finished so far is open until every planned seed is in."""
    if cell.status == "met" and len(runs) < planned:
        return Cell(cell.measured + f" ({len(runs)} of {planned} seeds)", cell.want, "open")
    return cell


def entry_cells(
    name: str, runs: Sequence[Any], planned: int, study: Mapping[str, Any], results: Path
) -> dict[str, Cell]:
    """kind -> the entry's :class:`Cell` (runs: its finished runs; planned: its seeds)."""
    thr = float((study.get("targets") or {}).get("threshold", 0.9))
    goals = _goals(study)
    cells = {"seeds_above": _seeds_cell(runs, planned, thr, goals.get(("seeds_above", name)))}
    held = [float(r.final["heldout_success_rate"]) for r in runs if r.final.get("heldout_episodes")]
    if held:
        mean = float(np.mean(held))
        cell = _level_cell(mean, f"{mean:.3f}", goals.get(("heldout_mean", name)), "at_least", True)
        cells["heldout_mean"] = _partial(cell, runs, planned)
    if runs:
        median = float(np.median([steps_to(r, thr) for r in runs]))
        goal = goals.get(("steps_to_threshold", name))
        cell = _level_cell(median, fmt_steps(median), goal, "at_most", False)
        cells["steps_to_threshold"] = _partial(cell, runs, planned)
    for kind, folder in OFFSET_FOLDERS.items():
        ok, trials, _ = offsets_counts(results / folder / TABLE_CSV, name)
        if trials:
            goal = goals.get((kind, name))
            need = float(goal["at_least"]) if goal else 0.0
            pooled = kind == "offsets_pooled"
            shown = f"{ok} of {trials}" + (f" ({ok / trials:.1%})" if pooled else "")
            value = ok / trials if need <= 1 and goal else ok
            cells[kind] = _level_cell(value, shown, goal, "at_least", True)
    return cells


# ----------------------------------------------------------------------------- groups


def entry_policy(name: str, runs: Sequence[Any], study: Mapping[str, Any]) -> str:
    """The display name of the policy an entry trains (its first run's config, else the
    entry's ``policy`` file name)."""
    for rec in runs:
        cfg = rec.folder.read_config() or {}
        if isinstance(cfg.get("policy"), dict) and "kind" in cfg["policy"]:
            return policy_name(cfg)
    entry = next((e for e in study.get("entries", []) if e["name"] == name), {})
    return display_name(str(entry.get("policy", name)))


def page_groups(
    study: Mapping[str, Any], planned: Sequence[str], by_entry: Mapping[str, Sequence[Any]],
    fallback: Mapping[str, str],
) -> list[tuple[str, dict[str, str]]]:  # fmt: skip
    """The page's groups: ``(title, {entry: curve name})`` in the record's order, a curve name
    being the entry's policy display name and, if the group gives one, its note in brackets;
    entries of no group (or every entry, for a record without ``groups``) last, under their
    :func:`cnfctl.experiments.study.readme.entry_labels` name (``fallback``)."""
    out, seen = [], set()
    for group in study.get("groups") or []:
        labels = {}
        members = group.get("entries") or []
        for name, note in members.items() if isinstance(members, dict) else members:
            if name in planned:
                base = entry_policy(name, by_entry.get(name, []), study)
                labels[name] = f"{base} ({note})" if note else base
                seen.add(name)
        if labels:
            out.append((str(group["title"]), labels))
    rest = {n: fallback.get(n, n) for n in planned if n not in seen}
    if rest:
        out.append(("other entries" if out else "entries", rest))
    return out


def headline_groups(study: Mapping[str, Any], groups: Sequence[tuple[str, dict]]) -> list:
    """The groups the headline has a line for: those of ``groups`` flagged ``headline`` in the
    record (every group if none is)."""
    flagged = {str(g["title"]) for g in study.get("groups") or [] if g.get("headline")}
    return [g for g in groups if g[0] in flagged] or list(groups)


def headline_lines(
    groups: Sequence[tuple[str, dict[str, str]]], cells: Mapping[str, Mapping[str, Cell]],
    thr: float,
) -> list[str]:  # fmt: skip
    """One line per group: the seeds at or above ``thr`` per policy, and its targets counted
    met / missed / open."""
    lines = []
    for title, labels in groups:
        per = ", ".join(
            f"{label} {cells[n]['seeds_above'].measured}" for n, label in labels.items()
        )
        status = [c.status for n in labels for c in cells[n].values() if c.status]
        counts = [f"{status.count(s)} {s}" for s in ("met", "missed", "open") if s in status]
        tail = f"; targets: {', '.join(counts)}" if counts else ""
        head = title[:1].upper() + title[1:]
        lines.append(f"**{head}** — final success ≥ {thr:.0%} on {_md(per)} seeds{tail}.")
    return lines


def matrix_markdown(
    groups: Sequence[tuple[str, dict[str, str]]], cells: Mapping[str, Mapping[str, Cell]],
    thr: float,
) -> str:  # fmt: skip
    """The entry × target table: a row per entry (its setting, its policy, its code name), a
    column per kind, each cell the measurement and, where a target is set, met / missed /
    open."""
    heads = [h.format(thr=f"{thr:g}") for h in KINDS.values()]
    lines = [
        "| setting | policy | entry | " + " | ".join(heads) + " |",
        "|" + " --- |" * (3 + len(heads)),
    ]
    for title, labels in groups:
        for name, label in labels.items():
            row = [cells[name][k].markdown() if k in cells[name] else "—" for k in KINDS]
            lines.append(f"| {title} | {_md(label)} | `{name}` | " + " | ".join(row) + " |")
    return "\n".join(lines)


def _md(text: str) -> str:
    """``text`` safe in a Markdown table cell (a ``|`` escaped)."""
    return text.replace("|", "\\|")


def _short(cell: str) -> str:
    """A Table I cell without its interval and reached displacement: ``45/50``."""
    return cell.split(" ")[0]


def table1_markdown(
    results: Path, folder: str, groups: Sequence[tuple[str, dict[str, str]]],
    references: Sequence[str],
) -> str:  # fmt: skip
    """Table I of ``<results>/<folder>/table.csv`` as the paper lays it out: a row per entry of
    ``groups`` (its setting and policy) and per reference controller, the offsets of +z then
    of −z as columns, and the row's total."""
    table = results / folder / TABLE_CSV
    rows = offsets_rows(table)
    if not rows:
        return "Not evaluated yet."
    offs = offsets_header(table)
    up, down = ("+z", "-z") if "+z" in next(iter(rows.values())) else ("1", "-1")
    heads = [f"+{o}" for o in offs] + [f"−{o}" for o in offs]
    lines = [
        "| setting | policy | " + " | ".join(heads) + " | total |",
        "|" + " --- |" * (3 + len(heads)),
    ]
    named = [(t, n, label) for t, labels in groups for n, label in labels.items()]
    named += [("reference", n, display_name(n)) for n in references]
    for title, name, label in named:
        if name not in rows:
            continue
        cells = [_short(c) for c in rows[name].get(up, []) + rows[name].get(down, [])]
        ok, trials, _ = offsets_counts(table, name)
        lines.append(f"| {title} | {_md(label)} | " + " | ".join(cells) + f" | {ok}/{trials} |")
    return "\n".join(lines)
