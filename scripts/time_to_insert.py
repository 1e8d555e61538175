"""Time-to-insert from committed episodes (docs/environment.md, "Time-to-insert").

Reads the ``episodes.csv`` of the study's Table I (results/offsets/: best run of each entry and
the reference controllers), of the references at twice the horizon
(results/references/offsets_h500/), and of the held-out starts (results/heldout/: every run;
results/references/starts/: the references), and writes beside the references
``time_to_insert.md`` (tables) and ``time_to_insert.png`` (the plot, drawn by
:mod:`cnfctl.experiments.inspection.time_to_insert`, with its figure spec ``time_to_insert.json``):

- per Table I cell: inserted / trials and the median time-to-insert [steps] of the inserted;
- on held-out starts: time-to-insert against the lateral gap |Δy| of the start, in bins.

    .venv/bin/python scripts/time_to_insert.py results
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from cnfctl.config import load_defaults
from cnfctl.experiments.inspection.time_to_insert import plot_from
from cnfctl.outputs import EPISODES

ROWS = ("scripted", "linear_best", "cnf_ti_ars", "cnf_n_ars", "axis_ars")
GAP_BINS = (0.15, 0.20, 0.225, 0.25, 0.275, 0.30, 0.35)


def read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def times(eps: list[dict[str, str]]) -> list[int]:
    return [int(e["time_to_insert"]) for e in eps if e.get("time_to_insert")]


def cell_table(eps: list[dict[str, str]], label: str, title: str) -> list[str]:
    """Markdown rows: per policy, per signed offset ``k/n, median t``."""
    offs = sorted({int(e["direction"]) * float(e["offset"]) for e in eps})
    lines = [f"**{title}** (inserted/trials, median time-to-insert of the inserted [steps])", ""]
    lines += ["| policy | " + " | ".join(f"{o:+.2f}" for o in offs) + " |"]
    lines += ["|" + " --- |" * (len(offs) + 1)]
    for name in [r for r in ROWS if any(e[label] == r for e in eps)]:
        cells = []
        for o in offs:
            mine = [e for e in eps if e[label] == name
                    and abs(int(e["direction"]) * float(e["offset"]) - o) < 1e-9]  # fmt: skip
            t = times(mine)
            k = sum(e["is_success"] == "True" for e in mine)
            cells.append(f"{k}/{len(mine)}" + (f", {np.median(t):.0f}" if t else ""))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def gap_table(eps: list[dict[str, str]]) -> list[str]:
    """Markdown rows: per policy and |Δy| bin of held-out starts: inserted/n, median time."""
    bins = list(zip(GAP_BINS[:-1], GAP_BINS[1:], strict=True))
    head = "| policy | " + " | ".join(f"{a:.3f}–{b:.3f} m" for a, b in bins) + " |"
    lines = ["**Held-out starts by lateral gap |Δy|** (inserted/episodes, median time [steps])",
             "", head, "|" + " --- |" * (len(bins) + 1)]  # fmt: skip
    for name in [r for r in ROWS if any(e["label"] == r for e in eps)]:
        mine = [e for e in eps if e["label"] == name and e["starts"] == "heldout"]
        cells = []
        for a, b in bins:
            inbin = [e for e in mine if a <= abs(float(e["start_gap_y"])) < b]
            t = times(inbin)
            k = sum(e["is_success"] == "True" for e in inbin)
            cells.append(f"{k}/{len(inbin)}" + (f", {np.median(t):.0f}" if t else ""))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def geometry_table(eps: list[dict[str, str]], title: str) -> list[str]:
    """Markdown rows per +z offset: the start reached (socket and peg displacement, the peg
    tip's height above the socket rim = start_gap_z - socket wall height) and each policy's
    median final distance."""
    rim = float(load_defaults("env/dual_arm")["socket_box"][2])  # wall height above the hole bottom
    up = [e for e in eps if int(e["direction"]) > 0]
    offs = sorted({float(e["offset"]) for e in up})
    names = [r for r in ROWS if any(e["policy"] == r for e in up)]
    lines = [f"**{title}** (means over the cell's starts; final distances: median [cm])", ""]
    lines += ["| offset | socket dz | peg dz | peg tip above rim | "
              + " | ".join(f"{n} final" for n in names) + " |"]  # fmt: skip
    lines += ["|" + " --- |" * (4 + len(names))]
    for o in offs:
        cell = [e for e in up if abs(float(e["offset"]) - o) < 1e-9]
        first = [e for e in cell if e["policy"] == names[0]]
        dz_s = np.mean([float(e["start_dz_socket"]) for e in first])
        dz_p = np.mean([float(e["start_dz_peg"]) for e in first])
        tip = np.mean([float(e["start_gap_z"]) for e in first]) - rim
        finals = [
            np.median([float(e["final_distance"]) for e in cell if e["policy"] == n]) * 100
            for n in names
        ]
        lines.append(f"| +{o:.2f} | {dz_s:+.3f} | {dz_p:+.3f} | {tip:+.3f} m | "
                     + " | ".join(f"{f:.1f}" for f in finals) + " |")  # fmt: skip
    return [*lines, ""]


def main(results: Path) -> None:
    offsets = read(results / "offsets" / EPISODES)
    h500 = read(results / "references" / "offsets_h500" / EPISODES)
    runs = results / "heldout" / EPISODES  # the learned runs' (once re-evaluated)
    held = (read(runs) if runs.is_file() else []) + read(
        results / "references" / "starts" / EPISODES
    )
    text = ["# Time-to-insert", "", "Generated by `scripts/time_to_insert.py results` from the "
            "committed episodes.csv files named in it; a step is 1/240 s, the horizon 250 steps "
            "(500 in the h500 table).", ""]  # fmt: skip
    text += cell_table(offsets, "policy", "Table I (results/offsets/), horizon 250")
    text += cell_table(
        h500, "policy", "Table I, references at horizon 500 (results/references/offsets_h500/)"
    )
    text += gap_table(held)
    text += geometry_table(offsets, "+z starts, paper's rule (results/offsets/)")
    relative = results / "offsets_relative" / EPISODES
    text += geometry_table(
        read(relative), "+z starts, start_rule=relative (results/offsets_relative/)"
    )
    (results / "references" / "time_to_insert.md").write_text("\n".join(text))
    plot_from(results, results / "references" / "time_to_insert.png")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
