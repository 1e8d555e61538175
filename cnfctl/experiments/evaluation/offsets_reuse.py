"""Episodes of an earlier Table I that a new evaluation may take over (``reuse=true``,
conf/eval_offsets.yaml; docs/experiments.md, "Table I").

A cell's episodes depend only on the trained model (a run id names one ``model.zip``, which a
finished run never changes), the cell (direction, offset) and the settings of the evaluation. So
when ``out`` already holds a table written with the same settings (its ``config.yaml`` equal to
this one's, except for which runs are chosen and ``reuse`` itself), the episodes of every
(run, direction, offset) it holds in full are read back from its ``episodes.csv`` instead of
rolled out again; only new runs and cells are evaluated. Reference controllers are always
rolled out again (their gains live in conf/references.yaml, outside the table's config).

Read back, an episode is what :func:`cnfctl.learners.heldout.rollout` returned, to the bit:
``episodes.csv`` holds Python's shortest round-trip form of every float.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from cnfctl import runs
from cnfctl.outputs import EPISODES

#: Keys of the written config that may differ between the earlier table and this one (which runs,
#: whether to reuse, whether a pickle may be loaded: none changes an episode).
FREE_KEYS = ("runs", "reuse", "trust")
#: (run id, direction, offset) -> the cell's episodes of that run, episode 0 first.
Reusable = dict[tuple[str, int, float], list[dict[str, Any]]]


def episode_of(row: dict[str, str]) -> dict[str, Any]:
    """The episode of one ``episodes.csv`` row, as :func:`~cnfctl.learners.heldout.rollout`
    returned it (the keys the tables read)."""
    t = row["time_to_insert"]
    return {
        "success": row["is_success"] == "True",
        "distance": float(row["final_distance"]),
        "return": float(row["return"]),
        "time_to_insert": None if t == "" else int(t),
        "start_dz": [float(row["start_dz_socket"]), float(row["start_dz_peg"])],
        "start_gap": [float(row[f"start_gap_{a}"]) for a in "xyz"],
    }


def _settings(config: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in config.items() if k not in FREE_KEYS}


def reusable(out: Path, config: dict[str, Any], trials: int) -> Reusable:
    """The complete cells of learned runs in the table at ``out`` if it was written with the
    same settings as ``config`` (the config this evaluation writes), else nothing."""
    earlier, episodes = out / runs.CONFIG, out / EPISODES
    if not (earlier.is_file() and episodes.is_file()):
        return {}
    old = OmegaConf.to_container(OmegaConf.load(earlier), resolve=True)
    if not isinstance(old, dict) or _settings(old) != _settings(config):
        return {}
    cells: dict[tuple[str, int, float], dict[int, dict[str, Any]]] = defaultdict(dict)
    with episodes.open(newline="") as f:
        for row in csv.DictReader(f):
            if row["run"] != "reference":
                key = (row["run"], int(row["direction"]), float(row["offset"]))
                cells[key][int(row["episode"])] = episode_of(row)
    return {
        key: [eps[j] for j in range(trials)]
        for key, eps in cells.items()
        if sorted(eps) == list(range(trials))
    }
