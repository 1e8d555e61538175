"""Tables of a lever's runs from the committed files (results/levers/<lever>/).

    python scripts/lever_table.py results/levers/<lever>/runs/<policy> [more run trees ...]

A run tree holds ``seed<k>/`` folders with ``final.json`` and ``metrics.csv`` (what
``cnfctl report --export`` copies) and, optionally, ``replay_episodes.csv`` (``cnfctl play`` on
the 20 evaluation starts). Prints one Markdown table per tree: final evaluation success per
seed, env steps to the first evaluation >= 0.9, the validated snapshot reported, and which
evaluation starts the replay misses (episode: lateral gap y [m], final distance [cm]); then a
summary row per tree (seeds >= 0.9, median env steps to the first evaluation >= 0.9, a run that
never reached it counted as never).
"""

from __future__ import annotations

import csv
import json
import math
import statistics
import sys
from pathlib import Path

from cnfctl.runs import REPLAY, RunFolder

THRESHOLD = 0.9


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _num(value: str | None) -> float:
    try:
        return float(value) if value not in (None, "") else math.nan
    except ValueError:
        return math.nan


def first_steps(metrics: list[dict[str, str]]) -> float:
    """Env steps of the first evaluation with success >= THRESHOLD (inf: never)."""
    for r in metrics:
        if _num(r.get("eval_success_rate")) >= THRESHOLD:
            return _num(r["env_steps"])
    return math.inf


def failures(replay: Path) -> str:
    """``episode (gap y, final distance)`` of the replayed episodes that failed."""
    if not replay.exists():
        return "not replayed"
    bad = [r for r in _rows(replay) if r["is_success"] != "True"]
    return (
        ", ".join(
            f"{r['episode']} ({_num(r['start_gap_y']):+.3f}, {100 * _num(r['final_distance']):.1f})"
            for r in bad
        )
        or "none"
    )


def table(tree: Path) -> tuple[str, str]:
    """The per-seed table and the summary row of one run tree."""
    lines = [
        f"`{tree}`",
        "",
        "| seed | final eval success | env steps to first eval >= 0.9 | reported snapshot (epoch)"
        " | failed starts: episode (gap y [m], final distance [cm]) |",
        "| --- | --- | --- | --- | --- |",
    ]
    finals, steps = [], []
    for run in sorted(tree.glob("seed*"), key=lambda p: int(p.name[4:])):
        folder = RunFolder(run)
        final = json.loads(folder.final.read_text())
        metrics = _rows(folder.metrics)
        best = next((r["best_epoch"] for r in reversed(metrics) if r.get("best_epoch")), "")
        s = first_steps(metrics)
        finals.append(float(final["eval_success_rate"]))
        steps.append(s)
        lines.append(
            f"| {run.name[4:]} | {finals[-1]:.2f} | {'never' if s == math.inf else f'{s:.3g}'}"
            f" | {best} | {failures(folder / REPLAY)} |"
        )
    med = statistics.median(steps) if steps else math.inf
    summary = (
        f"| `{tree}` | {len(finals)} | {sum(f >= THRESHOLD for f in finals)} | "
        f"{' '.join(f'{f:.2f}' for f in finals)} | {'never' if med == math.inf else f'{med:.3g}'} |"
    )
    return "\n".join(lines), summary


def main(trees: list[str]) -> None:
    summaries = []
    for t in trees:
        text, row = table(Path(t))
        print(text, end="\n\n")
        summaries.append(row)
    print(
        "| runs | seeds | seeds >= 0.9 | final eval success per seed | median env steps to first"
        " eval >= 0.9 |"
    )
    print("| --- | --- | --- | --- | --- |")
    print("\n".join(summaries))


if __name__ == "__main__":
    main(sys.argv[1:])
