"""Every registered learner's model, through the real entry point: a tiny `cnfctl train` run of
each (its folder holds model.zip, learning_curve.png and rollout.gif; the session's learner
runs, tests/conftest.py, which tests/test_verify.py verifies too), played by `cnfctl play` and
evaluated by `cnfctl eval-offsets` (docs/learning.md, "Adding a learner")."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import pytest
from conftest import LEARNER_RUNS, run_cli

from cnfctl.learners import registry

# the runs are shared with tests/test_verify.py: one worker trains them once
pytestmark = pytest.mark.xdist_group("learner_runs")


def cnfctl(tmp: Path, *args: str) -> subprocess.CompletedProcess:
    return run_cli(tmp, *args, timeout=600)


def test_every_registered_learner_is_played_here() -> None:
    assert set(LEARNER_RUNS) == set(registry.ALGOS)


@pytest.mark.parametrize("name", sorted(registry.ALGOS))
def test_a_model_of_every_learner_plays_and_is_evaluated(
    tmp: Path, learner_runs: tuple[Path, dict[str, Path]], name: str
) -> None:
    root, folders = learner_runs  # trained by `cnfctl train` (tests/conftest.py)
    folder = folders[name]
    assert json.loads((folder / "final.json").read_text())["algo"] == name
    for artifact in ("model.zip", "learning_curve.png", "rollout.gif"):
        assert (folder / artifact).stat().st_size > 0, artifact

    played = cnfctl(tmp, "play", str(folder), "episodes=1", "env.horizon=20", "out=played")
    assert played.returncode == 0, played.stderr
    with (tmp / "played" / "episodes.csv").open() as f:
        (episode,) = list(csv.DictReader(f))
    assert float(episode["final_distance"]) > 0 and episode["is_success"] in ("True", "False")

    table = cnfctl(
        tmp,
        "eval-offsets",
        f"runs_dir={root}/runs/train",
        f"runs={folder.name}",
        "offsets=[0.05]",
        "directions=[1]",
        "trials=1",
        "env.horizon=20",
        "out=table",
    )
    assert table.returncode == 0, table.stderr
    with (tmp / "table" / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1 and rows[0]["is_success"] in ("True", "False")
    assert float(rows[0]["final_distance"]) > 0 and float(rows[0]["start_dz_peg"]) > 0.04
