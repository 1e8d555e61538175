"""Where each entry of the study still fails, from the committed episodes (results/README.md).

Two sources, both one row per episode with ``is_success`` and ``final_distance`` [m]:

- the 20 evaluation starts, replayed per run (``cnfctl play RUN --episodes 20 seed=1000000``):
  ``failing_starts/episodes.csv`` (column ``entry``) or a run folder's
  :data:`cnfctl.runs.REPLAY` (play's ``episodes.csv``);
- Table I of the best run of each entry: ``offsets/episodes.csv`` (column ``policy``), beside the
  reference controllers' rows of the same cells.

A failure is put in a band of its final distance, which tells why (docs/environment.md,
"Time-to-insert" and "The +z column"): within :data:`NEAR` of the hole bottom the peg is at or in
the hole but not down when the episode ends (the clock); from :data:`BESIDE` on it ended beside
the socket, pressed against the outside of its wall; between the two, at the rim.

>>> band(0.012), band(0.05), band(0.10)
('near', 'rim', 'beside')
"""

from __future__ import annotations

import csv
from collections import Counter, defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path

from cnfctl import runs
from cnfctl.outputs import EPISODES

#: At most this many missed starts are named per entry (the most often missed first).
SHOWN = 6
#: Final distances [m] below which a failure is "near" the hole bottom, and from which "beside".
NEAR, BESIDE = 0.025, 0.09
BANDS = {
    "near": f"< {NEAR * 100:.1f} cm (at or in the hole, not down by the end: the clock)",
    "rim": f"{NEAR * 100:.1f}–{BESIDE * 100:.0f} cm (at the rim)",
    "beside": f"≥ {BESIDE * 100:.0f} cm (beside the socket, against its outside wall)",
}


def band(distance: float) -> str:
    """The band of a failed episode's final distance [m]: ``near``, ``rim`` or ``beside``."""
    return "near" if distance < NEAR else ("beside" if distance >= BESIDE else "rim")


def _read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def start_episodes(results: Path, entry: str) -> list[dict[str, str]]:
    """The replayed evaluation episodes of ``entry``'s runs (see the module doc), with ``seed``
    set to the run's seed; ``[]`` if none is committed."""
    pooled = results / "failing_starts" / EPISODES
    rows = [r for r in _read(pooled) if r["entry"] == entry] if pooled.is_file() else []
    if rows:
        return rows
    out = []
    for path in sorted((results / "runs" / entry).glob(f"seed*/{runs.REPLAY}")):
        seed = path.parent.name.removeprefix("seed")
        out += [{**r, "seed": seed} for r in _read(path)]
    return out


def _bands(rows: Iterable[dict[str, str]]) -> str:
    counts = Counter(band(float(r["final_distance"])) for r in rows)
    return "; ".join(f"{counts[b]} {BANDS[b]}" for b in BANDS if counts[b])


def starts_line(rows: Sequence[dict[str, str]]) -> str:
    """One line on the evaluation starts an entry's runs miss: per start, on how many runs."""
    failed = [r for r in rows if r["is_success"] != "True"]
    n_runs = len({r["seed"] for r in rows})
    if not failed:
        return f"every evaluation start inserted on all {n_runs} replayed runs."
    by_start: dict[str, list[dict[str, str]]] = defaultdict(list)
    for r in failed:
        by_start[r["episode"]].append(r)
    worst = sorted(by_start.items(), key=lambda kv: (-len(kv[1]), int(kv[0])))
    starts = ", ".join(
        f"start {ep} (Δy {float(rs[0]['start_gap_y']):+.3f} m) on {len(rs)}/{n_runs}"
        for ep, rs in worst[:SHOWN]
    )
    if len(worst) > SHOWN:
        starts += f" (and {len(worst) - SHOWN} more starts)"
    return (
        f"{len(failed)} of {len(rows)} episodes failed ({n_runs} runs), missed on runs: {starts}; "
        f"final distance {_bands(failed)}."
    )


def _successes(rows: Sequence[dict[str, str]], direction: str, offset: str) -> int:
    return sum(
        r["is_success"] == "True"
        for r in rows
        if r["direction"] == direction and float(r["offset"]) == float(offset)
    )


def _row(rows: Sequence[dict[str, str]], direction: str, offsets: list[str]) -> str:
    return " ".join(str(_successes(rows, direction, off)) for off in offsets)


def cells_line(rows: Sequence[dict[str, str]], refs: dict[str, list[dict[str, str]]]) -> str:
    """One line on the Table I cells of a best run: successes per cell (offsets ascending) of
    the run and of each reference, and the final distances of its misses."""
    offsets = sorted({r["offset"] for r in rows}, key=float)
    trials = sum(1 for r in rows if r["offset"] == offsets[0] and r["direction"] == "1")
    failed = [r for r in rows if r["is_success"] != "True"]
    if not failed:
        return f"every Table I cell {trials} of {trials}."
    parts = []
    for d, sign in (("1", "+z"), ("-1", "−z")):
        refs_row = ", ".join(f"{name} {_row(refs[name], d, offsets)}" for name in sorted(refs))
        parts.append(f"{sign} {_row(rows, d, offsets)} ({refs_row})")
    span = f"{float(offsets[0]):.2f} … {float(offsets[-1]):.2f} m"
    return (
        f"of {trials} per cell at {span}: {'; '.join(parts)}; final distance of the "
        f"{len(failed)} misses: {_bands(failed)}."
    )


def _impossible_line(refs: dict[str, list[dict[str, str]]]) -> str:
    """Which Table I cells no reference controller inserts on every trial."""
    cells = sorted({(r["direction"], r["offset"]) for rows in refs.values() for r in rows})
    hard = []
    for d, off in cells:
        n = sum(1 for r in next(iter(refs.values())) if (r["direction"], r["offset"]) == (d, off))
        if max(_successes(rows, d, off) for rows in refs.values()) < n:
            hard.append(f"{'+' if int(d) > 0 else '−'}z {float(off):.2f} m")
    names = ", ".join(sorted(refs))
    if not hard:
        return (
            f"Every Table I cell is inserted on every trial by at least one reference ({names}): "
            "no cell is impossible at this horizon, so each cell's target is every trial."
        )
    return f"Cells no reference ({names}) inserts on every trial: {', '.join(hard)}."


def failures_markdown(results: Path, entries: Sequence[str], references: Sequence[str]) -> str:
    """The README's section body: per entry, its missed evaluation starts and Table I cells."""
    offsets = results / "offsets" / EPISODES
    table = _read(offsets) if offsets.is_file() else []
    by_policy: dict[str, list[dict[str, str]]] = defaultdict(list)
    for r in table:
        by_policy[r["policy"]].append(r)
    refs = {name: by_policy[name] for name in references if by_policy.get(name)}
    lines = [
        "Per entry, from the committed episodes: the evaluation starts its runs miss (replays of "
        "every run on the 20 starts) and the Table I cells of its best run below 5 of 5, each "
        "next to the reference controllers' count there. A miss is classed by its final "
        'distance to the hole bottom (docs/environment.md, "Time-to-insert", "The +z '
        'column").',
        "",
    ]
    if refs:
        lines += [_impossible_line(refs), ""]
    for entry in entries:
        starts = start_episodes(results, entry)
        parts = [f"- **{entry}** — starts: "]
        parts.append(starts_line(starts) if starts else "no replay committed.")
        if by_policy.get(entry):
            parts.append(" Table I (best run): " + cells_line(by_policy[entry], refs))
        lines.append("".join(parts))
    return "\n".join(lines)
