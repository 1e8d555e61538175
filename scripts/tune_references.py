"""Tune the scripted reference inserter for speed on starts of the TRAINING distribution.

Grid over the ScriptedInserter's gains, hover height, alignment tolerance and descent speed; each
setting is rolled out from ``reset(seed=TUNE_SEED + j)``, ``j < EPISODES``, offset 0 (the training
distribution: start targets perturbed within env.start_noise), never from a Table I cell, the
evaluation, validation or held-out starts (tests/test_heldout.py checks the seed ranges). The
best setting inserts on every start and has the smallest mean time-to-insert; it becomes
``scripted`` in conf/references.yaml (docs/environment.md, "Reference ceilings").

    .venv/bin/python scripts/tune_references.py results/references coarse
    .venv/bin/python scripts/tune_references.py results/references fine
"""

from __future__ import annotations

import csv
import itertools
import sys
import time
from pathlib import Path

import numpy as np

from cnfctl.envs.factory import make_env
from cnfctl.envs.scripted import ScriptedInserter
from cnfctl.experiments.evaluation.references import Reference
from cnfctl.learners.heldout import rollout

TUNE_SEED = 5_000_000
EPISODES = 20
#: Stage 1 (coarse), then stage 2 around its best (k = 2000, c = 20, hover 0.10, descent 1 m/s):
#: the higher stiffness and the faster descent helped, so stage 2 goes further along both.
GRIDS = {
    "coarse": {
        "k": [500.0, 2000.0],
        "c": [5.0, 10.0, 20.0],
        "hover": [0.06, 0.10],
        "xy_tolerance": [0.008],
        "descent_speed": [0.3, 1.0],
    },
    "fine": {
        "k": [2000.0, 8000.0],
        "c": [10.0, 20.0, 40.0],
        "hover": [0.10],
        "xy_tolerance": [0.008, 0.016],
        "descent_speed": [1.0, 2.0],
    },
}


def main(out: Path, stage: str) -> None:
    grid = GRIDS[stage]
    out.mkdir(parents=True, exist_ok=True)
    env = make_env({})
    rows, t0 = [], time.time()
    for values in itertools.product(*grid.values()):
        params = dict(zip(grid, values, strict=True))
        ref = Reference("scripted", ScriptedInserter(**params))
        eps = [rollout(ref, env, TUNE_SEED + j, 0.0) for j in range(EPISODES)]
        times = [e["time_to_insert"] for e in eps if e["time_to_insert"] is not None]
        rows.append(
            {
                **params,
                "successes": sum(e["success"] for e in eps),
                "episodes": EPISODES,
                "mean_time_to_insert": float(np.mean(times)) if times else float("nan"),
                "max_time_to_insert": max(times) if times else float("nan"),
            }
        )
        print(rows[-1], f"{time.time() - t0:.0f} s", flush=True)
    env.close()
    rows.sort(key=lambda r: (-r["successes"], r["mean_time_to_insert"]))
    with (out / f"tuning_{stage}.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2])
