"""The text of Table I (docs/experiments.md, "Table I"): cells, rows, the plain and the Markdown
table of :func:`cnfctl.experiments.evaluation.evaluate.eval_offsets`.

>>> format_cell(3, 5), format_cell(None, 5)
('3/5', 'n/a')
>>> metric_name("cnf_ti", -1, 0.05)
'success_m0.05_cnf_ti'
"""

from __future__ import annotations

from typing import Any

from cnfctl.learners.heldout import wilson


def format_cell(
    successes: int | None,
    trials: int,
    reached: dict[str, float] | None = None,
    interval: bool = False,
) -> str:
    """``"3/5"``; ``"n/a"`` for an unreachable displacement; with ``interval`` the 95 % Wilson
    interval; with ``reached`` the displacement a best-effort start actually reached.

    >>> format_cell(3, 5), format_cell(None, 5), format_cell(2, 5, {"peg": 0.108})
    ('3/5', 'n/a', '2/5 (peg +0.11)')
    >>> format_cell(45, 50, interval=True)
    '45/50 [0.79, 0.96]'
    """
    if successes is None:
        return "n/a"
    text = f"{successes}/{trials}"
    if interval:
        lo, hi = wilson(successes, trials)
        text += f" [{lo:.2f}, {hi:.2f}]"
    if reached:
        text += " (" + ", ".join(f"{arm} {dz:+.2f}" for arm, dz in reached.items()) + ")"
    return text


def metric_name(label: str, direction: int, offset: float, what: str = "success") -> str:
    """MLflow metric of a cell: ``success_p0.05_cnf_ti`` (+0.05 m), ``success_m0.10_nn``;
    ``what="start_dz_peg"``: the peg's reached displacement."""
    return f"{what}_{'p' if direction > 0 else 'm'}{offset:.2f}_{label}"


def _direction(d: int) -> str:
    return "+z" if d > 0 else "-z"


def table_rows(cells: list[Any], offsets: list[float], pooled: bool = False) -> list[list[str]]:
    """Header + one row per (policy, direction): ``policy, run id, direction, cells...``
    (pooled: the run column counts the runs, cells carry 95 % Wilson intervals)."""
    header = ["policy", "run", "direction"] + [f"{o:.2f}" for o in offsets]
    rows: list[list[str]] = [header]
    keys: list[tuple[str, int]] = []
    for c in cells:
        if (c.label, c.direction) not in keys:
            keys.append((c.label, c.direction))
    for label, d in keys:
        mine = {c.offset: c for c in cells if c.label == label and c.direction == d}
        first = next(iter(mine.values()))
        run = f"{len(first.run_ids)} runs" if pooled else first.run_id
        rows.append(
            [label, run, _direction(d)]
            + [
                format_cell(mine[o].successes, mine[o].trials, mine[o].reached(), pooled)
                for o in offsets
            ]
        )
    return rows


def plain_table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines) + "\n"


def markdown_table(
    rows: list[list[str]], trials: int, pooled: bool = False, start: str = "exact"
) -> str:
    head = rows[0][:3] + [f"{h} m" for h in rows[0][3:]]
    what = (
        f"successful insertions / ({trials} trials x the runs of the policy), with the 95 % "
        "Wilson interval of the success rate"
        if pooled
        else f"successful insertions / {trials} trials"
    )
    starts = (
        "n/a: the arms cannot reach that start exactly (start=exact)."
        if start == "exact"
        else "Starts out of the arms' reach are best-effort (env.start=best_effort, as the paper's "
        "+z column): `(peg +0.11)` gives the mean vertical displacement an arm actually reached "
        "where it fell short; n/a: no valid start."
    )
    lines = [
        "# Generalization to untrained start positions (paper Table I)",
        "",
        f"Cells: {what} (deterministic actions, seeded starts). {starts}",
        "",
        "| " + " | ".join(head) + " |",
        "|" + " --- |" * len(head),
    ]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(lines) + "\n"
