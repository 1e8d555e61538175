"""The last faults, through the real entry point (subprocesses): a YAML syntax error in conf/, an
override value with spaces Hydra cannot read, the umask of output folders, SIGTERM and Ctrl-C
during `tune`, and a disk that fills up during a run (a small tmpfs, as root)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
from pathlib import Path

import pytest
from test_faults import (
    CNFCTL,
    TINY,
    all_runs,
    env_of,
    one_line_error,
    run,
    start,
    wait_for,
)

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow

CONF = Path(__file__).resolve().parent.parent / "conf"


@pytest.fixture
def broken_conf(tmp: Path) -> Path:
    """A copy of conf/ whose tracking/default.yaml (composed by every command) has an unclosed
    flow sequence on its last line."""
    conf = tmp / "conf"
    shutil.copytree(CONF, conf)
    path = conf / "tracking" / "default.yaml"
    lines = path.read_text().splitlines()
    path.write_text("\n".join([*lines, "broken: [1, 2"]) + "\n")
    return conf


@pytest.mark.parametrize(
    "args",
    [
        ["train", "train.epochs=1"],
        ["ui", "--dry-run"],
        ["demo", "pointmass", "--steps", "10"],
        ["report", "--no-mlflow"],
        ["eval-offsets"],
        ["play", "some-run"],
        ["tune"],
        ["study", "--dry-run"],
    ],
    ids=lambda a: a[0],
)
def test_a_yaml_syntax_error_in_conf_is_one_line_naming_file_line_and_column(
    tmp: Path, broken_conf: Path, args: list[str]
) -> None:
    n_lines = len((broken_conf / "tracking" / "default.yaml").read_text().splitlines())
    proc = run(tmp, *args, CNFCTL_CONF=str(broken_conf))
    one_line_error(proc, "conf/tracking/default.yaml, line ")
    assert f"line {n_lines + 1}, column 1: YAML syntax error" in proc.stderr
    assert not (tmp / "runs").exists()  # nothing written


def test_help_renders_with_a_broken_conf(tmp: Path, broken_conf: Path) -> None:
    """The help reads its defaults from conf/; a damaged file there does not break it."""
    proc = run(tmp, "demo", "pointmass", "--help", CNFCTL_CONF=str(broken_conf))
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert "conf/pointmass.yaml" in proc.stdout


def test_a_value_with_spaces_hydra_cannot_read_says_how_to_quote_it(tmp: Path) -> None:
    proc = run(tmp, "train", "train.out=my runs (old)")
    one_line_error(proc, "quote the value inside the argument: \"train.out='my runs (old)'\"")
    assert not (tmp / "my runs (old)").exists() and not (tmp / "runs").exists()


def test_a_value_with_an_equals_sign_says_how_to_quote_it_past_the_shell(tmp: Path) -> None:
    proc = run(tmp, "train", "train.out=x:y=z")
    one_line_error(proc, "quote the value inside the argument: \"train.out='x:y=z'\"")
    assert not (tmp / "runs").exists()


def test_output_folders_follow_the_umask(tmp: Path) -> None:
    """A demo's output folder gets the mode a plain mkdir would (umask 027: rwxr-x---), not a
    forced 0o755."""
    out = tmp / "demo"
    proc = subprocess.run(
        [CNFCTL, "demo", "pointmass", "--steps", "20",
         "--instances", "1", "--out", str(out)],
        cwd=tmp, env=env_of(tmp), capture_output=True, text=True, timeout=300,
        preexec_fn=lambda: os.umask(0o027),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert out.stat().st_mode & 0o777 == 0o750


def test_a_signal_during_tune_exits_128_plus_its_number(tmp: Path) -> None:
    """SIGTERM during `tune` exits 143, as `train` and `eval-offsets` do; the trial and the
    study's parent end KILLED. (Ctrl-C goes through the same stop handler, cnfctl/learners/stop.py,
    to 128 + its number: tests/test_train_cli.py and test_slurm.py check 130 for SIGINT.)"""
    sig = signal.SIGTERM
    proc = start(tmp, *TUNE)
    try:
        wait_for("train/*/*/checkpoints/epoch_0001/state.json", tmp, proc)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + sig, err
    assert "Traceback" not in err, err
    parent = [r for r in all_runs(tmp / "mlflow.db") if r.data.tags.get("cnfctl.role") == "tune"]
    assert [r.info.status for r in parent] == ["KILLED"]
    # the stopped trial's settings are tried again by the rerun, which completes the study
    rerun = run(tmp, *TUNE, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    import optuna

    study = optuna.load_study(study_name="cnf_ti", storage=f"sqlite:///{tmp}/tune/optuna.db")
    first, *rest = study.trials
    assert first.state.name == "FAIL"
    (retry,) = [t for t in rest if t.user_attrs.get("cnfctl.retry_of") == first.number]
    assert retry.state.name == "COMPLETE" and retry.params == first.params


#: A tiny study of three 400-step trials in ``tmp`` (train writes a checkpoint every epoch).
TUNE = [
    "tune", "tune.trials=3", "tune.budget=400", "tune.out=tune", "tune.write_to=tuned.yaml",
    "train.out=train", "train.checkpoint_every=1",
    *[a for a in TINY if not a.startswith("train.progress")],
]  # fmt: skip


# ----------------------------------------------------------------------------- disk full


def test_a_full_disk_fails_the_run_in_one_line_and_resume_leaves_no_partial_checkpoint(
    tmp: Path, small_disk
) -> None:
    small_disk = small_disk("full", "160k")
    args = ["train", f"train.out={small_disk}", "train.epochs=6", "train.gif=false", *TINY]
    proc = run(tmp, *args)
    assert proc.returncode == 1 and "Traceback" not in proc.stdout + proc.stderr, proc.stderr
    notes = [ln for ln in proc.stdout.splitlines() if "FAILED —" in ln]
    assert len(notes) == 1 and "no space left on device" in notes[0], proc.stdout
    statuses = {r.data.tags.get("cnfctl.role"): r.info.status for r in all_runs(tmp / "mlflow.db")}
    assert statuses == {"run": "FAILED", "sweep": "FAILED"}
    (folder,) = (small_disk / "train").iterdir()
    error = folder / "error.txt"
    assert not error.exists() or error.stat().st_size > 0  # whole or absent, never empty
    assert not list(folder.glob("checkpoints/.tmp-*"))  # no partial checkpoint

    # room again; a partial checkpoint left by a process killed while writing one
    subprocess.run(["mount", "-o", "remount,size=64m", str(small_disk)], check=True)
    (folder / "checkpoints" / ".tmp-epoch_0009-1").mkdir()
    (folder / "checkpoints" / ".tmp-epoch_0009-1" / "model.zip").write_bytes(b"partial")
    proc = run(tmp, "train", "--resume", folder.name)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((folder / "final.json").read_text())["epochs"] == 6
    assert not list(folder.glob("checkpoints/.tmp-*"))
