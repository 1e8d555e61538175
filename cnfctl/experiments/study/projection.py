"""The study's projected wall clock (``cnfctl study --dry-run``; docs/experiments.md, "The study").

Per entry of conf/study.yaml, the measured wall clock of its exported runs
(``<results>/runs/<entry>/seed<k>/final.json``: ``wall_clock_s``, measured with the study's
``launcher.jobs`` runs in parallel, so the runs' sum divided by the jobs is the elapsed time):
the whole study from scratch, and what this sitting still has to train (a run to resume only its
remaining epochs). An entry with no exported run has no measured speed and is named as such.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cnfctl import runs
from cnfctl.schema import LauncherSettings


def measured_wall_clock(results: Path, name: str) -> list[float]:
    """``wall_clock_s`` of every exported run of entry ``name`` [s]."""
    out = []
    for path in sorted((results / "runs" / name).glob(f"seed*/{runs.FINAL}")):
        try:
            wall = json.loads(path.read_text()).get("wall_clock_s")
        except (OSError, ValueError):
            continue
        if isinstance(wall, int | float) and math.isfinite(wall) and wall > 0:
            out.append(float(wall))
    return out


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.2f} h"


def projection(
    results: Path, launcher: LauncherSettings, planned: Sequence[Any], units: Sequence[Any]
) -> str:
    """The projection's lines: one per entry (seeds, runs measured, mean wall clock per run),
    then the study from scratch and the training left, with ``launcher.jobs`` in parallel.
    ``planned``: every entry at the seeds of conf/study.yaml (the plan, whatever subset this
    sitting trains); ``units``: this sitting's runs (:func:`cnfctl.experiments.study.plan`)."""
    jobs = launcher.jobs if launcher.name != "serial" else 1
    per_run: dict[str, float] = {}
    w = max([len("entry"), *(len(e.name) for e in planned)])
    lines = ["", f"{'entry':<{w}} {'seeds':>5} {'measured':>8} {'per run':>9}"]
    unmeasured = []
    scratch = 0.0
    for e in planned:
        walls = measured_wall_clock(results, e.name)
        if not walls:
            unmeasured.append(e.name)
            lines.append(f"{e.name:<{w}} {len(e.seeds):>5} {0:>8} {'n/a':>9}")
            continue
        per_run[e.name] = sum(walls) / len(walls)
        scratch += per_run[e.name] * len(e.seeds)
        lines.append(
            f"{e.name:<{w}} {len(e.seeds):>5} {len(walls):>8} {per_run[e.name] / 60:>7.1f} m"
        )
    left = 0.0
    for u in units:
        if u.action == "done" or u.entry.name not in per_run:
            continue
        remaining = 1.0 - u.epoch / u.cfg.train.epochs if u.action == "resume" else 1.0
        left += per_run[u.entry.name] * remaining
    n_runs = sum(len(e.seeds) for e in planned)
    note = f" (not counted: {', '.join(unmeasured)}: no exported run)" if unmeasured else ""
    lines.append(
        f"projection from the runs' measured wall clock, {jobs} job(s) in parallel: the whole "
        f"study ({n_runs} runs) from scratch {_hours(scratch / jobs)}, this sitting "
        f"{_hours(left / jobs)}{note}"
    )
    return "\n".join(lines) + "\n"
