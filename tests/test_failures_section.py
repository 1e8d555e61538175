"""The results README's "Where each entry still fails" (cnfctl/experiments/study/failures.py):
counts and bands from the episodes, on small trees written here."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from cnfctl import runs
from cnfctl.experiments.study.failures import band, failures_markdown

OFFSETS = ("0.05", "0.10")
START_COLS = ["policy", "episode", "seed", "is_success", "final_distance", "start_gap_y"]
CELL_COLS = ["policy", "run", "direction", "offset", "episode", "is_success", "final_distance"]


def write(path: Path, cols: list[str], rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, cols)
        w.writeheader()
        w.writerows(rows)


def cell_rows(policy: str, wins: dict[tuple[str, str], int], miss: float) -> list[dict]:
    """Two trials per cell, ``wins[(direction, offset)]`` of them successful."""
    out = []
    for d in ("1", "-1"):
        for off in OFFSETS:
            for k in range(2):
                ok = k < wins.get((d, off), 2)
                out.append({"policy": policy, "run": "r", "direction": d, "offset": off,
                            "episode": k, "is_success": ok,
                            "final_distance": 0.004 if ok else miss})  # fmt: skip
    return out


BANDS = [(0.011, "near"), (0.024, "near"), (0.025, "rim"), (0.0899, "rim"), (0.09, "beside")]


@pytest.mark.parametrize("d,expected", BANDS)
def test_bands_split_at_the_documented_distances(d: float, expected: str) -> None:
    assert band(d) == expected


def test_the_section_counts_starts_and_cells_from_the_files(tmp_path: Path) -> None:
    for seed, fails in ((0, {1}), (1, {1, 6})):
        rows = [{"policy": "p", "episode": j, "seed": 1000000 + j, "is_success": j not in fails,
                 "final_distance": 0.10 if j in fails else 0.003, "start_gap_y": -0.3 + 0.01 * j}
                for j in range(8)]  # fmt: skip
        write(tmp_path / "runs" / "p" / f"seed{seed}" / runs.REPLAY, START_COLS, rows)
    table = cell_rows("p", {("1", "0.10"): 0, ("-1", "0.05"): 1}, miss=0.015)
    table += cell_rows("scripted", {}, miss=0.0) + cell_rows("linear_best", {("1", "0.10"): 1}, 0.1)
    write(tmp_path / "offsets" / "episodes.csv", CELL_COLS, table)
    text = failures_markdown(tmp_path, ["p", "q"], ["scripted", "linear_best"])
    assert "3 of 16 episodes failed (2 runs), missed on runs: start 1 (Δy -0.290 m) on 2/2," in text
    assert "start 6 (Δy -0.240 m) on 1/2;" in text
    assert "3 ≥ 9 cm" in text
    assert "+z 2 0 (linear_best 2 1, scripted 2 2); −z 1 2" in text
    assert "final distance of the 3 misses: 3 < 2.5 cm" in text
    assert "no cell is impossible" in text  # scripted inserts every trial of every cell
    assert "**q** — starts: no replay committed." in text


def test_a_cell_no_reference_inserts_is_named(tmp_path: Path) -> None:
    table = cell_rows("p", {}, 0.1) + cell_rows("scripted", {("-1", "0.10"): 1}, miss=0.1)
    write(tmp_path / "offsets" / "episodes.csv", CELL_COLS, table)
    text = failures_markdown(tmp_path, ["p"], ["scripted"])
    assert "Cells no reference (scripted) inserts on every trial: −z 0.10 m." in text
    assert "**p** — starts: no replay committed. Table I (best run): every Table I cell" in text
