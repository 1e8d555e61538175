"""The study's projected wall clock (``cnfctl study --dry-run``; docs/experiments.md, "The study").

Per entry of conf/study.yaml, the measured wall clock of its exported runs
(``<results>/runs/<entry>/seed<k>/final.json``: ``wall_clock_s``, measured with the study's
``launcher.jobs`` runs in parallel, so the runs' sum divided by the jobs is the elapsed time):
the whole study from scratch, and what this sitting still has to train (a run to resume only its
remaining epochs). An entry with no exported run has no measured speed and is named as such.

Beside it, the study's floor: every planned run's env steps at the bare environment's rate (zero
actions, no policy, no learning; measured here, one process) with the same jobs in parallel —
what no speed-up of the learners goes below — and the projection's ratio to it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cnfctl import runs
from cnfctl.schema import EnvSettings, LauncherSettings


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


def bare_env_rate(env: EnvSettings, steps: int = 500) -> float:
    """Env steps/s of the dual-arm environment with zero actions (the physics and the
    environment's own step, nothing of a policy or a learner), measured here over ``steps``."""
    import time

    import numpy as np

    from cnfctl.envs.factory import make_env

    sim = make_env(env)
    try:
        sim.reset(seed=0)
        zero = np.zeros(6, dtype=np.float32)
        t0 = time.perf_counter()
        for k in range(steps):
            if k and k % env.horizon == 0:
                sim.reset(seed=k)
            sim.step(zero)
        return steps / (time.perf_counter() - t0)
    finally:
        sim.close()


def floor_line(env_steps: int, rate: float, jobs: int, projected_s: float) -> str:
    """The floor's line: ``env_steps`` at ``rate`` env steps/s on ``jobs`` jobs, and the
    projection's ratio to it.

    >>> floor_line(10**6, 1000.0, 2, 3000.0).split(": ")[-1]  # 1500 s elapsed against 500 s
    '0.14 h; projected / floor = 3.00x'
    """
    floor = env_steps / rate / jobs
    ratio = projected_s / jobs / floor if floor > 0 and projected_s > 0 else math.nan
    shown = f"{ratio:.2f}x" if math.isfinite(ratio) else "n/a (no measured run)"
    return (
        f"floor: {env_steps:.3g} env steps at the bare environment's {rate:,.0f} env steps/s "
        f"(measured now, one process), {jobs} job(s) in parallel: {_hours(floor)}; "
        f"projected / floor = {shown}"
    )


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.2f} h"


def projection(
    results: Path,
    launcher: LauncherSettings,
    planned: Sequence[Any],
    units: Sequence[Any],
    floor: tuple[int, float] | None = None,
) -> str:
    """The projection's lines: one per entry (seeds, runs measured, mean wall clock per run),
    then the study from scratch and the training left, with ``launcher.jobs`` in parallel.
    ``planned``: every entry at the seeds of conf/study.yaml (the plan, whatever subset this
    sitting trains); ``units``: this sitting's runs (:func:`cnfctl.experiments.study.plan`);
    ``floor``: the planned runs' env steps and the bare environment's rate (:func:`floor_line`)."""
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
    if floor is not None:
        lines.append(floor_line(floor[0], floor[1], jobs, scratch))
    return "\n".join(lines) + "\n"
