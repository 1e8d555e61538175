"""Reference controllers as rows of `cnfctl eval-offsets` (conf/references.yaml), the relative
start rule and the time-to-insert column of episodes.csv."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cnfctl.envs.factory import make_env
from cnfctl.experiments.references import load_reference
from cnfctl.learners.heldout import rollout

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow


def cli(tmp: Path, *args: str) -> subprocess.CompletedProcess:
    env = {
        **os.environ,
        "MLFLOW_TRACKING_URI": f"sqlite:///{tmp}/mlflow.db",
        "PYTHONWARNINGS": "ignore",
    }
    return subprocess.run(
        [sys.executable, "-m", "cnfctl.cli", *args],
        cwd=tmp, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


def episodes(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_the_references_insert_from_a_training_start_and_time_it():
    """Both references insert from seed 0 (docs/environment.md); the time-to-insert is where the
    distance enters the radius for good, and the scripted one is stateful per episode."""
    env = make_env({})
    try:
        for name in ("scripted", "linear_best"):
            ref = load_reference(name)
            first = rollout(ref, env, 0, 0.0)
            again = rollout(ref, env, 0, 0.0)  # reset_episode: the same episode again
            assert first["success"] and first == again
            assert 1 <= first["time_to_insert"] <= first["steps"] == 250
    finally:
        env.close()


def test_eval_offsets_rows_for_references_and_the_relative_start_rule(tmp_path):
    args = ["eval-offsets", "learned=false", "controller=[scripted,linear_best]",
            "offsets=[0.3]", "directions=[1]", "trials=2", "env.horizon=40"]  # fmt: skip
    paper = cli(tmp_path, *args, "out=paper")
    assert paper.returncode == 0, paper.stderr
    relative = cli(tmp_path, *args, "out=relative", "start_rule=relative")
    assert relative.returncode == 0, relative.stderr
    table = (tmp_path / "paper" / "table.md").read_text()
    assert "| scripted | reference | +z |" in table and "| linear_best | reference | +z |" in table
    assert "reference controllers (conf/references.yaml)" in table
    p, r = (
        episodes(tmp_path / "paper" / "episodes.csv"),
        episodes(tmp_path / "relative" / "episodes.csv"),
    )
    assert len(p) == len(r) == 4 and "time_to_insert" in p[0]
    for a, b in zip(p, r, strict=True):
        socket, peg = float(a["start_dz_socket"]), float(a["start_dz_peg"])
        # the paper's rule: the socket rises the full 0.30 m, the peg arm saturates below it
        assert socket == pytest.approx(0.30, abs=2e-3) and peg < 0.2
        # relative: the socket is lowered by the peg's shortfall; the peg starts where it did
        assert float(b["start_dz_peg"]) == pytest.approx(peg, abs=1e-6)
        assert float(b["start_dz_socket"]) == pytest.approx(peg, abs=2e-3)
        gap = [float(b[f"start_gap_{k}"]) for k in "xyz"]
        assert 0.15 < gap[2] < 0.20  # the trained vertical gap (peg tip 17.5 cm above), not ~0
        assert a["time_to_insert"] == "" or int(a["time_to_insert"]) <= 40
    assert "Start rule `relative`" in (tmp_path / "relative" / "table.md").read_text()
    assert np.isfinite([float(e["final_distance"]) for e in p + r]).all()


@pytest.mark.parametrize(
    ("arg", "needle"),
    [
        ("controller=pid", "controller='pid' is no reference controller"),
        ("start_rule=up", "start_rule='up' is unknown (choose from: paper, relative)"),
        ("learned=maybe", "learned='maybe' must be true or false"),
    ],
)
def test_eval_offsets_bad_reference_input_is_one_line_exit_2(tmp_path, arg, needle):
    proc = cli(tmp_path, "eval-offsets", "learned=false", "controller=scripted", "out=o", arg)
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "o").exists()
