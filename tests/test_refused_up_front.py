"""Bad input refused before any work or run exists, through the real entry point
(subprocesses): values the libraries would reject only inside a run (a seed beyond numpy's
range, a horizon or a demo that cannot fit in memory, an infinite mass), output folders that
cannot be written (read-only, or full), no stray ``./mlruns`` or ``.lock``, and hints that say
what works."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from test_faults import TINY, UNPRIVILEGED, all_runs, one_line_error, run

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow

ROOT = Path(__file__).resolve().parent.parent
#: A committed finished run (play and report read it; nothing is written into it).
RUN = ROOT / "results" / "runs" / "cnf_ti_fixed_kz150_ars" / "seed0"


def left(tmp: Path) -> set[str]:
    """What a command left in its working folder, besides the test's own store."""
    return {p.name for p in tmp.iterdir()} - {"mlflow.db"}


@pytest.mark.parametrize(
    ("value", "needle"),
    [
        ("seed=4294967296", "seed=4294967296 must be an integer in [0, 4294967295]"),
        ("env.horizon=10000000000000", "env.horizon=10000000000000 must be an integer in [1,"),
        ("train.episodes_per_epoch=200", "env steps per epoch; at most 10,000,000"),
    ],
)
def test_a_training_value_a_run_could_not_take_is_refused_before_any_run(tmp, value, needle):
    extra = ["env.horizon=100000"] if value.startswith("train.episodes") else []
    proc = run(tmp, "train", *TINY, *extra, value)
    one_line_error(proc, needle)
    assert not (tmp / "runs").exists()
    assert not (tmp / "mlflow.db").exists() or all_runs(tmp / "mlflow.db") == []


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--n", "100000"], "n=100000 is not allowed: need 2 <= n <= 1000 agents"),
        (["--mass", "inf"], "mass=inf is not allowed: need a finite positive value"),
        (["--n", "500", "--steps", "100000"], "values per trajectory; at most 50,000,000"),
    ],
)
def test_a_demo_that_cannot_run_is_refused_in_one_line(tmp, args, needle):
    proc = run(tmp, "demo", "pointmass", *args)
    one_line_error(proc, needle)
    assert left(tmp) == set()


def read_only(tmp: Path) -> Path:
    folder = tmp / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    return folder


@pytest.mark.parametrize(
    "command",
    [
        ["demo", "pointmass", "--steps", "20", "--instances", "1", "--out", "ro/x"],
        ["report", str(RUN), "--no-mlflow", "--out", "ro/x"],
        ["play", str(RUN), "--out", "ro/x"],
        ["eval-offsets", f"runs_dir={RUN.parent}", "out=ro/x"],
        ["eval-heldout", f"runs_dir={RUN.parent}", "out=ro/x"],
    ],
    ids=lambda c: c[0],
)
def test_an_unwritable_output_folder_is_one_line_before_the_work(tmp, command):
    if not UNPRIVILEGED and os.geteuid() == 0:
        pytest.skip("root without setpriv writes into read-only folders")
    read_only(tmp)
    proc = run(tmp, *command, prefix=UNPRIVILEGED, timeout=120)
    one_line_error(proc, "=ro/x is not writable (Permission denied")
    assert left(tmp) == {"ro"} and list((tmp / "ro").iterdir()) == []


def test_a_full_output_folder_is_one_line_and_leaves_nothing_half_written(tmp, small_disk):
    small_disk = small_disk("full", "64k")
    proc = run(tmp, "play", str(RUN), "--out", f"{small_disk}/play", "env.horizon=60")
    one_line_error(proc, f"cannot write the output folder {small_disk}/play (No space left")
    assert list(small_disk.iterdir()) == []


def test_train_and_demo_leave_no_mlruns_folder_in_the_working_folder(tmp):
    train = run(tmp, "train", *TINY, "train.epochs=1", "tracking.uri=sqlite:///store/m.db")
    assert train.returncode == 0, train.stderr
    demo = run(tmp, "demo", "pointmass", "--steps", "20", "--instances", "1")
    assert demo.returncode == 0, demo.stderr
    assert not (tmp / "mlruns").exists()
    assert (tmp / "store" / "mlartifacts").is_dir()


def test_a_store_that_is_not_a_database_leaves_no_lock_beside_it(tmp):
    (tmp / "junk.db").write_text("not a database\n")
    proc = run(tmp, "train", *TINY, "tracking.uri=sqlite:///junk.db")
    one_line_error(proc, "junk.db cannot be opened: (sqlite3.DatabaseError) file is not a database")
    assert left(tmp) == {"junk.db"}


@pytest.mark.parametrize(
    ("override", "needle", "wrong"),
    [
        ("seed=0..-3", "range 'seed=0..-3' is empty", "seed=-3..0"),
        ("seed=5..2", "(e.g. seed=2..5)", None),
        ("train.out=x:y=z", """quote the value inside the argument: "train.out='x:y=z'\"""", None),
    ],
)
def test_a_hint_names_something_that_works(tmp, override, needle, wrong):
    proc = run(tmp, "train", *TINY, override)
    one_line_error(proc, needle)
    assert wrong is None or wrong not in proc.stderr


def test_verify_of_an_unfinished_folder_names_every_missing_file(tmp):
    folder = tmp / "half"
    folder.mkdir()
    shutil.copy(RUN / "config.yaml", folder)
    shutil.copy(RUN / "metrics.csv", folder)
    proc = run(tmp, "verify", str(folder))
    one_line_error(proc, "half has no command.txt, final.json, model.zip: not a finished run")
