"""`cnfctl demo pointmass` through the real entry point: closed-loop properties and bad input."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import run_command

CNFCTL = [sys.executable, "-m", "cnfctl.cli"]

# RK4 with dt = 0.01: V may rise by rounding only. Allowed rise per step, relative to V(0).
V_TOL = 1e-8


def run(args: list[str], tmp_path: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path}/mlflow.db"}
    return run_command([*CNFCTL, "demo", "pointmass", *args], tmp_path, env, 300)


def pairwise(x: np.ndarray) -> np.ndarray:
    """Max pairwise distance, x (..., n, d) -> (...)."""
    diff = x[..., :, None, :] - x[..., None, :, :]
    return np.linalg.norm(diff, axis=-1).reshape(*x.shape[:-2], -1).max(-1)


CASES = {
    "fig4_cnf_n": ["--n", "4"],
    "fig5a_cnf_ti": ["--n", "2", "--controller", "cnf_ti", "--layers", "6", "--mass", "0.5"],
    "cnf_ti_tree_path5": ["--n", "5", "--controller", "cnf_ti", "--graph", "path"],
}


@pytest.mark.parametrize("case", list(CASES))
def test_closed_loop_is_passive_and_reaches_consensus(case: str, tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = run([*CASES[case], "--out", str(out)], tmp_path)
    assert res.returncode == 0, res.stderr
    assert str(out / "pointmass.png") in res.stdout and str(out / "trajectories.npz") in res.stdout
    assert (out / "pointmass.png").stat().st_size > 10_000
    data = np.load(out / "trajectories.npz")
    t, x, xdot, V = data["t"], data["x"], data["xdot"], data["V"]
    instances = x.shape[0]
    assert x.shape == xdot.shape == (instances, t.shape[0], x.shape[2], 2)
    assert V.shape == (instances, t.shape[0])
    # V non-increasing along every trajectory (Theorems 1-2: V̇ = −ẋᵀDẋ ≤ 0), up to rounding.
    rise = np.diff(V, axis=1).max(axis=1)
    assert (rise <= V_TOL * np.abs(V[:, 0])).all(), rise
    # ... and strictly dissipating overall.
    assert (V[:, -1] < 0.01 * V[:, 0]).all()
    # Consensus: final max pairwise distance below 1 % of the initial one.
    err = pairwise(x)
    assert (err[:, -1] < 0.01 * err[:, 0]).all(), err[:, -1] / err[:, 0]


def test_demo_is_logged_to_mlflow(tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = run(["--n", "3", "--steps", "50", "--instances", "2", "--out", str(out)], tmp_path)
    assert res.returncode == 0, res.stderr
    import mlflow

    mlflow.set_tracking_uri(f"sqlite:///{tmp_path}/mlflow.db")
    runs = mlflow.search_runs(experiment_names=["demo-pointmass"], output_format="list")
    assert len(runs) == 1
    run_ = runs[0]
    assert run_.data.params["n"] == "3" and run_.info.status == "FINISHED"
    assert f"mlflow run:   {run_.info.run_id} (" in res.stdout  # the demo says which run it is
    data = np.load(out / "trajectories.npz")
    assert run_.data.metrics["final_consensus_error"] == pytest.approx(
        pairwise(data["x"])[:, -1].max()
    )
    names = {a.path for a in mlflow.MlflowClient().list_artifacts(run_.info.run_id)}
    assert {"pointmass.png", "trajectories.npz", "config.yaml"} <= names


def test_translate_paths_coincide_for_cnf_ti(tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = run(
        [
            "--n",
            "2",
            "--controller",
            "cnf_ti",
            "--layers",
            "6",
            "--mass",
            "0.5",
            "--translate",
            "--steps",
            "400",
            "--out",
            str(out),
            "translation=[2.0,-1.0]",
        ],
        tmp_path,
    )
    assert res.returncode == 0, res.stderr
    data = np.load(out / "trajectories.npz")
    shifted = data["x_translated"] - np.array([2.0, -1.0])
    np.testing.assert_allclose(shifted, data["x"], atol=1e-9)
    np.testing.assert_allclose(data["xdot_translated"], data["xdot"], atol=1e-9)


def test_translate_changes_cnf_n_paths(tmp_path: Path) -> None:
    """CNF-N with a non-affine flow is not translation invariant (docs/method.md, "Controllers")."""
    out = tmp_path / "out"
    res = run(["--n", "2", "--translate", "--steps", "200", "--out", str(out)], tmp_path)
    assert res.returncode == 0, res.stderr
    data = np.load(out / "trajectories.npz")
    shifted = data["x_translated"] - np.array([2.0, -1.0])
    assert np.abs(shifted - data["x"]).max() > 1e-3


BAD = {
    "one_agent": (["--n", "1"], "n=1"),
    "disconnected": (
        ["--n", "3", "--graph", "custom", "adjacency=[[0,1,0],[1,0,0],[0,0,0]]"],
        "disconnected",
    ),
    "cnf_ti_ring": (["--n", "4", "--controller", "cnf_ti", "--graph", "ring"], "tree"),
    "unknown_key": (["stifness=3"], "stifness"),
    "negative_steps": (["--steps", "-5"], "steps=-5"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_one_line_error(case: str, tmp_path: Path) -> None:
    args, needle = BAD[case]
    out = tmp_path / "out"
    res = run([*args, "--out", str(out)], tmp_path)
    assert res.returncode != 0
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error:") and needle in lines[0]
    assert "Traceback" not in res.stderr + res.stdout
    assert not out.exists()
    assert not (tmp_path / "runs" / "demo").exists() or not any(
        (tmp_path / "runs" / "demo").iterdir()
    )
