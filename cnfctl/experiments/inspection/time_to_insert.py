"""The time-to-insert plot, ``results/references/time_to_insert.png`` (docs/environment.md,
"Time-to-insert"), from committed episodes: Table I's (``offsets/episodes.csv``, the
references at twice the horizon ``references/offsets_h500/episodes.csv``) and the held-out
starts' (``heldout/episodes.csv``, ``references/starts/episodes.csv``).

Left: per Table I offset the median time-to-insert of the inserted trials; right: on the
held-out starts, the median and interquartile range per bin of the lateral start gap |Δy|.
Curves are named by :data:`cnfctl.experiments.drawing.palette.DISPLAY_NAMES` and coloured by
:func:`cnfctl.experiments.drawing.palette.colour`; the horizon is a labelled dotted line.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cnfctl.experiments.drawing.figures import pyplot, save
from cnfctl.experiments.drawing.palette import colour
from cnfctl.outputs import EPISODES

#: The rows plotted (code name in the episodes) and their curve names.
PLOTTED = {
    "scripted": "scripted inserter",
    "linear_best": "hand-set linear consensus",
    "cnf_ti_ars": "CNF-TI (ARS, paper's start)",
    "cnf_n_ars": "CNF-N (ARS, paper's start)",
}
#: Bins of the lateral start gap |Δy| [m] of the held-out panel.
GAP_BINS = (0.15, 0.20, 0.225, 0.25, 0.275, 0.30, 0.35)
#: The episode horizon of Table I and of the held-out starts [steps] (conf/env/dual_arm.yaml).
HORIZON = 250


def read(path: Path) -> list[dict[str, str]]:
    """The rows of an ``episodes.csv``."""
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def times(eps: Sequence[dict[str, str]]) -> list[int]:
    """The time-to-insert [steps] of the inserted episodes of ``eps``."""
    return [int(e["time_to_insert"]) for e in eps if e.get("time_to_insert")]


def _offset(e: dict[str, str]) -> float:
    return int(e["direction"]) * float(e["offset"])


def offsets_curve(eps: Sequence[dict[str, str]], name: str) -> tuple[list[float], list[float]]:
    """(signed offsets, median time-to-insert of the inserted trials there, NaN if none) of the
    rows of ``name``."""
    mine = [e for e in eps if e["policy"] == name]
    offs = sorted({_offset(e) for e in mine})
    med = []
    for o in offs:
        t = times([e for e in mine if abs(_offset(e) - o) < 1e-9])
        med.append(float(np.median(t)) if t else float("nan"))
    return offs, med


def gap_curve(held: Sequence[dict[str, str]], name: str) -> tuple[np.ndarray, ...]:
    """(bin centres, median, 25th and 75th percentile of the time-to-insert) of the inserted
    held-out episodes of ``name`` per |Δy| bin (NaN for a bin without one)."""
    mine = [e for e in held if e["label"] == name and e["starts"] == "heldout"]
    rows = []
    for a, b in zip(GAP_BINS[:-1], GAP_BINS[1:], strict=True):
        t = times([e for e in mine if a <= abs(float(e["start_gap_y"])) < b])
        rows.append([(a + b) / 2, *(np.percentile(t, [50, 25, 75]) if t else [np.nan] * 3)])
    return tuple(np.array(rows, dtype=float).T)


def _horizon(ax: Any) -> None:
    """The horizon as a dotted line, labelled on the axes (no legend entry)."""
    ax.axhline(HORIZON, color="k", lw=0.8, ls=":")
    ax.annotate(
        f"horizon: {HORIZON} steps (1.04 s)", (0.99, HORIZON), xycoords=("axes fraction", "data"),
        xytext=(0, -10), textcoords="offset points", fontsize=8, ha="right",
    )  # fmt: skip


def plot(offsets: list, h500: list, held: list, out: Path) -> Any:
    """The figure (see the module) into ``out``, with its figure spec beside it."""
    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.8), layout="constrained")
    for eps, style, suffix in ((offsets, "-o", ""), (h500, "--s", " (horizon 500)")):
        for name, label in PLOTTED.items():
            if any(e["policy"] == name for e in eps):
                x, y = offsets_curve(eps, name)
                a.plot(x, y, style, color=colour(label), ms=4, label=label + suffix)
    _horizon(a)
    a.set(xlabel="start offset z [m] (Table I, the paper's start rule)")
    a.set(ylabel="median time-to-insert [steps]", title="Table I cells: inserted trials")
    a.legend(fontsize=7.5, loc="upper left", ncol=2, frameon=False)
    for name, label in PLOTTED.items():
        x, med, lo, hi = gap_curve(held, name)
        if np.isfinite(med).any():
            c = colour(label)
            b.plot(x, med, "-o", color=c, ms=4, label=label)
            b.fill_between(x, lo, hi, color=c, alpha=0.15, lw=0)
    _horizon(b)
    b.set(xlabel="lateral start gap |Δy| [m] (held-out starts, bins)",
          ylabel="time-to-insert [steps]: median, band 25–75 %",
          title="Held-out starts, offset 0: inserted episodes")  # fmt: skip
    b.legend(fontsize=7.5, loc="upper left", ncol=2, frameon=False)
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.set_ylim(100, 345)
    save(fig, out, dpi=90)
    return fig


def plot_from(results: Path, out: Path) -> Path:
    """:func:`plot` of the committed episodes of ``results`` into ``out``."""
    offsets = read(results / "offsets" / EPISODES)
    h500 = read(results / "references" / "offsets_h500" / EPISODES)
    runs = results / "heldout" / EPISODES  # the learned runs' (once re-evaluated)
    held = (read(runs) if runs.is_file() else []) + read(
        results / "references" / "starts" / EPISODES
    )
    plot(offsets, h500, held, out)
    return out
