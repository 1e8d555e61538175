"""`cnfctl verify RUN` through the real entry point, on tiny runs it trained (the session's
learner runs, tests/conftest.py): a fresh run of each learner verifies (every non-timing column
bit-identical, model.zip re-evaluated exactly), and one changed number in metrics.csv, a
changed weight or a truncated model.zip fail it."""

from __future__ import annotations

import csv
import io
import os
import shutil
import sqlite3
import subprocess
import zipfile
from pathlib import Path

import pytest
from conftest import CNFCTL, run_command

pytestmark = [
    pytest.mark.filterwarnings("ignore::DeprecationWarning"),  # SQLAlchemy in mlflow
    # the runs are shared with tests/test_learners.py: one worker trains them once
    pytest.mark.xdist_group("learner_runs"),
]


def run(cwd: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{cwd}/mlflow.db"}
    env["PYTHONWARNINGS"] = "ignore"
    return run_command([CNFCTL, *args], cwd, env, timeout)


def n_runs(cwd: Path) -> int:
    with sqlite3.connect(cwd / "mlflow.db") as db:
        return db.execute("select count(*) from runs").fetchone()[0]


@pytest.fixture
def trained(learner_runs) -> tuple[Path, dict[str, Path]]:
    """One finished tiny run per learner (tests/conftest.py, :data:`conftest.LEARNER_RUNS`: 3
    epochs of a few 20-step episodes, evaluated every epoch on 4 episodes): ``(working folder,
    {learner: run folder})``."""
    return learner_runs


def verify(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    scratch = cwd / "scratch"
    proc = run(cwd, "verify", *args, f"scratch={scratch}", "progress=false")
    assert not scratch.exists() or not any(scratch.iterdir()), "the scratch folder was left"
    return proc


def lines_of(proc: subprocess.CompletedProcess, tag: str) -> list[str]:
    return [ln for ln in proc.stdout.splitlines() if ln.startswith(tag)]


@pytest.mark.parametrize("algo", ["ppo", "ars", "cma"])
def test_a_fresh_run_verifies_bit_for_bit(trained, algo):
    cwd, folders = trained
    before = n_runs(cwd)
    proc = verify(cwd, str(folders[algo]), "epochs=2")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert not lines_of(proc, "MISMATCH"), proc.stdout
    ok = lines_of(proc, "ok ")
    for column in ("return_mean", "success_rate", "env_steps", "eval_return"):
        assert f"ok       metrics.csv {column}: epochs 1-2 bit-identical" in ok, proc.stdout
    for key in ("eval_success_rate", "eval_return"):
        assert any(
            ln.startswith(f"ok       final.json {key}:") and "bit-identical" in ln for ln in ok
        )
    assert any("not compared" in ln and "wall_clock_s" in ln for ln in lines_of(proc, "--"))
    assert "retraining epochs 1-2 of 3" in proc.stdout
    # the commit is read from the run's MLflow tags; the retrain left no run in the store
    assert "tag cnfctl.git_commit" in proc.stdout
    assert n_runs(cwd) == before
    assert proc.stdout.rstrip().endswith(": ok")


def altered_copy(folder: Path, dest: Path) -> Path:
    shutil.copytree(folder, dest, ignore=shutil.ignore_patterns("checkpoints"))
    return dest


def test_one_changed_number_in_metrics_csv_is_a_mismatch(trained, tmp_path):
    cwd, folders = trained
    folder = altered_copy(folders["ars"], tmp_path / "altered")
    with (folder / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    old = rows[1]["return_mean"]
    rows[1]["return_mean"] = repr(float(old) * (1 + 1e-12))  # the last digits of epoch 2
    with (folder / "metrics.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    proc = verify(cwd, str(folder), "epochs=2")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    (bad,) = lines_of(proc, "MISMATCH")
    assert bad.startswith(
        f"MISMATCH metrics.csv return_mean: epoch 2: committed {rows[1]['return_mean']}"
    )
    assert f"retrained {old}" in bad
    assert proc.stdout.rstrip().endswith("1 MISMATCH(ES)")


def rewrite_model(src: Path, dest: Path) -> None:
    """``dest``: ``src`` (an SB3 model.zip) with one weight of the policy changed by 0.5."""
    import torch

    with zipfile.ZipFile(src) as z:
        members = {n: z.read(n) for n in z.namelist()}
    state = torch.load(io.BytesIO(members["policy.pth"]), weights_only=False)
    # the last weight of the mean action's net (PPO: action_net, ARS: mean)
    key = [k for k in state if k.startswith(("action_net.", "mean.")) and "bias" not in k][-1]
    state[key].view(-1)[0] += 0.5
    buf = io.BytesIO()
    torch.save(state, buf)
    members["policy.pth"] = buf.getvalue()
    with zipfile.ZipFile(dest, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)


@pytest.mark.parametrize("algo", ["ppo", "ars"])
def test_a_changed_weight_in_model_zip_is_a_mismatch(trained, tmp_path, algo):
    cwd, folders = trained
    folder = altered_copy(folders[algo], tmp_path / "weight")
    rewrite_model(folders[algo] / "model.zip", folder / "model.zip")
    proc = verify(cwd, str(folder), "epochs=1")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    bad = lines_of(proc, "MISMATCH")
    assert bad and all("model.zip on 4 starts" in ln for ln in bad), proc.stdout
    assert any(ln.startswith("MISMATCH final.json eval_return: committed") for ln in bad)
    assert lines_of(proc, "ok       metrics.csv return_mean")  # the training rows still match


def test_a_truncated_model_zip_is_a_mismatch(trained, tmp_path):
    cwd, folders = trained
    folder = altered_copy(folders["ars"], tmp_path / "truncated")
    data = (folder / "model.zip").read_bytes()
    (folder / "model.zip").write_bytes(data[: len(data) // 2])
    proc = verify(cwd, str(folder), "epochs=1")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    (bad,) = lines_of(proc, "MISMATCH")
    assert bad.startswith("MISMATCH model.zip: ") and "damaged" in bad, bad
    assert "Traceback" not in proc.stderr


def test_bad_folders_are_one_line_errors(trained, tmp_path):
    cwd, folders = trained
    empty = tmp_path / "empty"
    empty.mkdir()
    unfinished = altered_copy(folders["ppo"], tmp_path / "unfinished")
    (unfinished / "final.json").unlink()
    cases = [
        ([str(tmp_path / "nosuch")], "no run '"),
        (["0123abcd"], "no run '0123abcd': no such folder, nor a run id in runs/train"),
        ([str(empty)], f"{empty} has no config.yaml: not a run folder"),
        ([str(unfinished)], f"{unfinished} has no final.json: not a finished run folder"),
        ([str(folders["ppo"]), "epochs=0"], "epochs=0 must be a positive integer"),
        ([], "give a run folder"),
    ]
    before = n_runs(cwd)
    for args, needle in cases:
        proc = verify(cwd, *args)
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode == 2, (args, proc.stderr)
        assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], lines
        assert proc.stdout == ""
    assert n_runs(cwd) == before
