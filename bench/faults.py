"""Fault injection: replay every known fault against `cnfctl` and say what each left behind.

    .venv/bin/python bench/faults.py [--only NAME,NAME] [--keep]

Each case runs the real command line (subprocesses, tiny budgets) in a fresh folder with its own
SQLite store, injects its fault (processes started together, SIGKILL, unwritable or deleted
files, corrupt files, a diverged simulation, a huge sweep, ...), and reports per case: the exit
code, how many lines the command printed, whether a Python traceback was among them, and what
was left behind (runs by status, runs left RUNNING, folders and files created, processes still
alive). A case is *clean* when its expectation holds: a one-line error that leaves nothing
behind, or a correct result. The last line says whether every case was clean (exit code 0).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from faultkit import (  # noqa: E402 - bench/ is not a package
    CASES,
    TINY,
    UNPRIVILEGED,
    Outcome,
    alive,
    case,
    cli,
    descendants,
    describe,
    files,
    finished_run,
    new_store,
    one_line_error,
    refused,
    runs_in,
    start,
    tiny,
    wait_for,
)

# ----------------------------------------------------------------------------- 1. concurrency


@case
def four_trains_on_a_new_store(tmp: Path) -> Outcome:
    out, store = Outcome(), tmp / "new" / "m.db"
    args = [*TINY, "train.epochs=1", f"tracking.uri=sqlite:///{store}", f"train.out={tmp}/t"]
    procs = [start(tmp, "train", *args, f"seed={s}") for s in range(4)]
    results = [(p, *p.communicate(timeout=900)) for p in procs]
    codes = [p.returncode for p, _, _ in results]
    out.saw((max(codes), "".join(o for _, o, _ in results), "".join(e for _, _, e in results)))
    out.code = ",".join(map(str, codes))
    out.expect(codes == [0] * 4, f"exit codes {codes}")
    out.expect(not out.traceback, "a traceback")
    status = Counter(s for _, s, _ in runs_in(store))
    out.expect(status == {"FINISHED": 8}, f"runs {dict(status)}")
    with sqlite3.connect(store) as con:
        tmp_tables = con.execute(
            "select count(*) from sqlite_master where name like '_alembic_tmp%'"
        ).fetchone()[0]
        versions = con.execute("select count(*) from alembic_version").fetchone()[0]
    out.expect(tmp_tables == 0 and versions == 1, "the store's schema is broken")
    out.left = (
        describe(tmp, db=store) + f"; schema: {versions} version row, {tmp_tables} tmp tables"
    )
    return out


# ----------------------------------------------------------------------------- 2. killed sweeps


@case
def sigkill_local_sweep_then_resume(tmp: Path) -> Outcome:
    out = Outcome()
    new_store(tmp)
    sweep = ["seed=0..2", "train.epochs=6", "train.checkpoint_every=1", *TINY, "launcher=local"]
    proc = start(tmp, "train", *sweep, "launcher.jobs=2")
    wait_for(tmp, "runs/train/train/*/checkpoints/epoch_0001/state.json", proc)
    workers = descendants(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)
    try:
        proc.communicate(timeout=60)  # ends when every worker sharing its pipes has exited
    except subprocess.TimeoutExpired:
        out.problems.append("the launcher's pipes stayed open (orphan workers)")
    time.sleep(1)
    orphans = [p for p in workers if alive(p)]
    out.expect(not orphans, f"orphan workers {orphans}")
    parent = [r for r, _, role in runs_in(tmp / "m.db") if role == "sweep"][0]
    res = cli(tmp, "train", "--resume", parent, "launcher.jobs=2")
    out.saw(res)
    out.expect(res.returncode == 0 and not out.traceback, f"resume: exit {res.returncode}")
    out.expect({s for _, s, _ in runs_in(tmp / "m.db")} == {"FINISHED"}, "runs not FINISHED")
    out.left = f"{len(workers)} worker(s), {len(orphans)} alive after the kill; after --resume: "
    out.left += describe(tmp).split(";")[0]
    return out


@case
def parent_left_running_then_resume(tmp: Path) -> Outcome:
    """A launcher killed right after its (only) child finished leaves the parent RUNNING."""
    out = Outcome()
    new_store(tmp)
    finished_run(tmp)
    parent = [r for r, _, role in runs_in(tmp / "m.db") if role == "sweep"][0]
    with sqlite3.connect(tmp / "m.db") as con:  # what the SIGKILL leaves behind
        con.execute(
            "update runs set status = 'RUNNING', end_time = null where run_uuid = ?", (parent,)
        )
    res = cli(tmp, "train", "--resume", parent)
    out.saw(res)
    out.expect(res.returncode == 0 and not out.traceback, f"exit {res.returncode}")
    out.expect("is now FINISHED" in res.stderr, "the repair is not named")
    out.expect({s for _, s, _ in runs_in(tmp / "m.db")} == {"FINISHED"}, "a run is not FINISHED")
    out.left = describe(tmp).split(";")[0]
    return out


# ----------------------------------------------------------------------------- 3. outputs


@case
def train_out_is_a_file(tmp: Path) -> Outcome:
    new_store(tmp)
    (tmp / "notes.txt").write_text("a file\n")
    return refused(tmp, ["train", *TINY, f"train.out={tmp}/notes.txt"], "is a file, not a folder")


@case
def train_out_in_a_read_only_folder(tmp: Path) -> Outcome:
    new_store(tmp)
    (tmp / "ro").mkdir(mode=0o555)
    args = ["train", *TINY, f"train.out={tmp}/ro/out"]
    return refused(tmp, args, "is not writable", prefix=UNPRIVILEGED)


@case
def artifact_root_in_proc(tmp: Path) -> Outcome:
    new_store(tmp)
    return refused(tmp, ["train", *TINY, "tracking.artifact_root=/proc/x"], "is not writable")


# ----------------------------------------------------------------------------- 4. the store


@case
def read_only_store(tmp: Path) -> Outcome:
    new_store(tmp)
    (tmp / "m.db").chmod(0o444)
    return refused(tmp, ["train", *TINY], "is read-only", prefix=UNPRIVILEGED)


@case
def store_deleted_mid_run(tmp: Path) -> Outcome:
    out = Outcome()
    new_store(tmp)
    proc = start(tmp, "train", *TINY, "seed=0..1", "train.epochs=500", "train.checkpoint_every=1")
    ckpt = wait_for(tmp, "runs/train/train/*/checkpoints/epoch_0002/state.json", proc)
    (tmp / "m.db").unlink()
    stdout, stderr = proc.communicate(timeout=120)
    out.saw((proc.returncode, stdout, stderr))
    errors = [ln for ln in stderr.splitlines() if ln.startswith("error: ")]
    out.expect(proc.returncode == 2 and not out.traceback, f"exit {proc.returncode}")
    out.expect(len(errors) == 1 and "was deleted" in errors[0], f"{len(errors)} error lines")
    folder = ckpt.parents[2]
    kept = sorted(p.name for p in (folder / "checkpoints").iterdir())
    out.expect(len(kept) >= 2 and (folder / "error.txt").is_file(), "the run folder is not kept")
    out.left = f"run folder kept: {len(kept)} checkpoint(s), error.txt, metrics.csv"
    return out


# ----------------------------------------------------------------------------- 5. corrupt files


def _damaged(tmp: Path, name: str, command: list[str]) -> Outcome:
    new_store(tmp)
    folder = finished_run(tmp)
    if name == "model.zip":
        data = (folder / name).read_bytes()
        (folder / name).write_bytes(data[: len(data) // 2])
    else:
        (folder / name).write_text('{"policy": "cnf_ti", "seed": 0, "eval_succ')
    before, n = files(tmp), len(runs_in(tmp / "m.db"))
    out = Outcome()
    proc = cli(tmp, *[str(folder) if a == "RUN" else a for a in command], timeout=300)
    one_line_error(out, proc, f"{name} is damaged")
    out.expect(len(runs_in(tmp / "m.db")) == n, "a run was created")
    out.expect(files(tmp) - before <= {"m.db.lock"}, "files were created")
    out.left = describe(tmp, before)
    return out


@case
def truncated_model_play(tmp: Path) -> Outcome:
    return _damaged(tmp, "model.zip", ["play", "RUN", "env.horizon=20"])


@case
def truncated_model_eval_offsets(tmp: Path) -> Outcome:
    return _damaged(tmp, "model.zip", ["eval-offsets", "trials=1", "offsets=[0.05]"])


@case
def corrupt_final_json_play(tmp: Path) -> Outcome:
    return _damaged(tmp, "final.json", ["play", "RUN", "env.horizon=20"])


@case
def corrupt_final_json_eval_offsets(tmp: Path) -> Outcome:
    return _damaged(tmp, "final.json", ["eval-offsets", "trials=1", "offsets=[0.05]"])


@case
def corrupt_final_json_report(tmp: Path) -> Outcome:
    return _damaged(tmp, "final.json", ["report", "runs/train", "--no-mlflow", "--out", "rep"])


@case
def damaged_last_checkpoint_resume(tmp: Path) -> Outcome:
    out = Outcome()
    new_store(tmp)
    budget = ["train.epochs=8", "train.checkpoint_every=1", *tiny(horizon=40)]
    proc = start(tmp, "train", *budget)
    first = wait_for(tmp, "runs/train/train/*/checkpoints/epoch_0002/state.json", proc)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    folder = first.parents[2]
    last = max((folder / "checkpoints").glob("epoch_*"))
    data = (last / "model.zip").read_bytes()
    (last / "model.zip").write_bytes(data[: len(data) // 2])
    res = cli(tmp, "train", "--resume", folder.name)
    out.saw(res)
    out.expect(res.returncode == 0 and not out.traceback, f"exit {res.returncode}")
    out.expect("resuming from epoch_" in res.stderr, "the fallback is not named")
    final = (
        json.loads((folder / "final.json").read_text()) if (folder / "final.json").is_file() else {}
    )
    out.expect(final.get("env_steps") == 640, "the run did not complete its budget")
    out.left = describe(tmp).split(";")[0] + f"; fell back from {last.name}"
    return out


# ----------------------------------------------------------------------------- 6. divergence


@case
def diverged_point_mass(tmp: Path) -> Outcome:
    new_store(tmp)
    out = refused(tmp, ["demo", "pointmass", "--dt", "0.5", "--steps", "200"], "dt=0.5")
    out.expect(not [s for _, s, _ in runs_in(tmp / "m.db") if s == "FINISHED"], "a FINISHED run")
    return out


@case
def physics_blowup_in_training(tmp: Path) -> Outcome:
    out = Outcome()
    new_store(tmp)
    proc = cli(tmp, "train", *TINY, "train.epochs=2", "env.blowup_limit=0.45")
    out.saw(proc)
    out.expect(proc.returncode == 0 and not out.traceback, f"exit {proc.returncode}")
    (folder,) = (tmp / "runs" / "train" / "train").iterdir()
    final = json.loads((folder / "final.json").read_text())
    out.expect(final.get("blowups", 0) > 0, "the blow-ups are not counted")
    out.expect("the physics blew up" in proc.stderr, "the blow-ups are not named")
    out.left = describe(tmp).split(";")[0] + f"; {final.get('blowups')} blow-ups counted"
    return out


# ----------------------------------------------------------------------------- 7. huge sweeps


@case
def huge_sweep(tmp: Path) -> Outcome:
    new_store(tmp)
    t0 = time.time()
    out = refused(tmp, ["train", *TINY, "seed=0..1000000"], "more than launcher.max_runs=1000")
    out.expect(time.time() - t0 < 60, "slow to refuse")
    out.left += f"; refused in {time.time() - t0:.0f} s"
    return out


# ----------------------------------------------------------------------------- 8. smaller ones


@case
def empty_experiment(tmp: Path) -> Outcome:
    new_store(tmp)
    return refused(tmp, ["train", *TINY, "experiment="], "experiment='' must be a name")


@case
def resume_unknown_id_without_store(tmp: Path) -> Outcome:
    out = refused(tmp, ["train", "--resume", "0123456789abcdef"], "does not exist")
    out.expect(not (tmp / "m.db").exists(), "an empty store was created")
    return out


@case
def report_unknown_experiment_without_store(tmp: Path) -> Outcome:
    out = refused(tmp, ["report", "--experiment", "nope"], "does not exist")
    out.expect(not (tmp / "m.db").exists(), "an empty store was created")
    return out


@case
def artifacts_follow_the_store(tmp: Path) -> Outcome:
    out, store = Outcome(), tmp / "elsewhere" / "m.db"
    proc = cli(tmp, "train", *TINY, "train.epochs=1", f"tracking.uri=sqlite:///{store}")
    out.saw(proc)
    beside = list((store.parent / "mlartifacts").rglob("model.zip"))
    out.expect(proc.returncode == 0 and beside, "no artifacts beside the store")
    out.expect(not (tmp / "runs" / "mlartifacts").exists(), "artifacts in ./runs/mlartifacts")
    out.left = f"artifacts in {store.parent.name}/mlartifacts: {len(beside)} model.zip"
    return out


@case
def restored_rows_keep_integers(tmp: Path) -> Outcome:
    """SIGTERM (checkpoint, KILLED), then --resume: the restored rows keep ``2``, not ``2.0``."""
    out = Outcome()
    new_store(tmp)
    budget = ["train.epochs=10", "train.checkpoint_every=1", *tiny(horizon=40)]
    proc = start(tmp, "train", *budget)
    first = wait_for(tmp, "runs/train/train/*/checkpoints/epoch_0002/state.json", proc)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=120)
    folder = first.parents[2]
    res = cli(tmp, "train", "--resume", folder.name)
    out.saw(res)
    import csv

    with (folder / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    ints = all(r["episodes"] == "2" and r["epoch"].isdigit() for r in rows)
    out.expect(res.returncode == 0 and len(rows) == 10 and ints, "integers written as floats")
    out.left = describe(tmp).split(";")[0] + f"; metrics.csv: {len(rows)} rows, integers kept"
    return out


@case
def no_pybullet_banner(tmp: Path) -> Outcome:
    new_store(tmp)
    out = refused(tmp, ["demo", "dualarm", "--offset", "5"], "offset=5 m is unreachable")
    code = "import gymnasium, cnfctl.envs; gymnasium.make(cnfctl.envs.ENV_ID, offset=5).reset()"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp)
    out.expect("pybullet build time" not in proc.stderr, "the banner through gymnasium.make")
    return out


# ----------------------------------------------------------------------------- failure isolation


@case
def run_crashing_mid_training(tmp: Path) -> Outcome:
    out = Outcome()
    new_store(tmp)
    sweep = [*TINY, "train.epochs=3", "train.checkpoint_every=1", "algo.learning_rate=1e30,3e-4"]
    proc = cli(tmp, "train", *sweep)
    out.saw(proc)
    status = Counter(s for _, s, role in runs_in(tmp / "m.db") if role == "run")
    out.expect(proc.returncode == 1 and not out.traceback, f"exit {proc.returncode}")
    out.expect(status == {"FAILED": 1, "FINISHED": 1}, f"runs {dict(status)}")
    errors = list((tmp / "runs" / "train" / "train").glob("*/error.txt"))
    out.expect(len(errors) == 1, "no error.txt")
    out.left = describe(tmp).split(";")[0] + f"; {len(errors)} error.txt"
    return out


# ----------------------------------------------------------------------------- main


def main(argv: Sequence[str] | None = None) -> int:
    import faults_last  # noqa: F401 - registers the last cases (YAML in conf/, quoting, ...)

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="", help="comma-separated case names")
    parser.add_argument("--keep", action="store_true", help="keep the case folders")
    args = parser.parse_args(argv)
    names = [n for n in args.only.split(",") if n] or list(CASES)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        parser.error(f"unknown case(s) {unknown}; choose from {', '.join(CASES)}")
    base = Path(tempfile.mkdtemp(prefix="cnfctl-faults-"))
    print(f"{'case':40} {'exit':>7} {'lines':>5} {'tb':>3}  left behind / verdict", flush=True)
    dirty = 0
    for name in names:
        tmp = base / name
        tmp.mkdir()
        t0 = time.time()
        try:
            out = CASES[name](tmp)
        except Exception as exc:  # noqa: BLE001 - a case that cannot even run is not clean
            out = Outcome(problems=[f"the case failed: {type(exc).__name__}: {exc}"])
        verdict = "clean" if not out.problems else "NOT CLEAN: " + "; ".join(out.problems)
        dirty += bool(out.problems)
        tb = "yes" if out.traceback else "no"
        print(f"{name:40} {out.code!s:>7} {out.lines:>5} {tb:>3}  {out.left}", flush=True)
        print(
            f"{'':40} {'':>7} {'':>5} {'':>3}  -> {verdict} ({time.time() - t0:.0f} s)", flush=True
        )
        for p in tmp.rglob("*"):  # read-only folders of the cases, so that they can be removed
            if p.is_dir():
                p.chmod(0o755)
    if not args.keep:
        shutil.rmtree(base, ignore_errors=True)
    print(f"{len(names) - dirty}/{len(names)} cases clean" + ("" if dirty else ": all clean"))
    return 1 if dirty else 0


if __name__ == "__main__":
    sys.exit(main())
