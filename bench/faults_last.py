"""The last fault cases of `bench/faults.py` (kept apart so that each file stays small): a YAML
syntax error in conf/, an override value Hydra cannot read, the umask of output folders, SIGTERM
during `tune`, a disk that fills up during a run (a 160 KiB tmpfs; needs root), a model.zip
carrying a pickle that would run a shell command, values a run could not take, demos that cannot
fit, unwritable output folders, ./mlruns, two resumes started together, a store that is not a
database, hints that must name something that works, a tracking server killed mid-run, and ARS
and CMA-ES runs resumed after SIGTERM.

`bench/faults.py` adds :data:`CASES` to its own; run them with
``.venv/bin/python bench/faults.py --only yaml_syntax_error_in_conf,disk_full_during_a_run``.
"""

from __future__ import annotations

import base64
import json
import os
import pickle
import shlex
import shutil
import signal
import subprocess
import zipfile
from pathlib import Path

from faultkit import (
    CNFCTL,
    TINY,
    UNPRIVILEGED,
    Outcome,
    case,
    cli,
    describe,
    env_of,
    files,
    new_store,
    one_line_error,
    refused,
    runs_in,
    start,
    wait_for,
)

CONF = Path(__file__).resolve().parent.parent / "conf"


def _run(tmp: Path, *args: str, umask: int | None = None, **env: str):
    return subprocess.run(
        [CNFCTL, *args], cwd=tmp, env={**env_of(tmp), **env}, capture_output=True, text=True,
        timeout=600, preexec_fn=None if umask is None else (lambda: os.umask(umask)),
    )  # fmt: skip


@case
def yaml_syntax_error_in_conf(tmp: Path) -> Outcome:
    """conf/tracking/default.yaml (composed by every command) with an unclosed list: train and
    ui say the file, line and column in one line, exit 2, and write nothing."""
    out, conf = Outcome(), tmp / "conf"
    shutil.copytree(CONF, conf)
    path = conf / "tracking" / "default.yaml"
    path.write_text(path.read_text() + "broken: [1, 2\n")
    before = files(tmp)
    for args in (["train", *TINY, "train.epochs=1"], ["ui", "--dry-run"]):
        proc = _run(tmp, *args, CNFCTL_CONF=str(conf))
        one_line_error(out, proc, "conf/tracking/default.yaml, line ")
    out.left = describe(tmp, before)
    out.expect(files(tmp) == before, "files were created")
    return out


@case
def unquoted_space_in_an_override(tmp: Path) -> Outcome:
    return refused(tmp, ["train", "train.out=my runs (old)"], "quote the value inside the argument")


@case
def output_folder_under_umask_027(tmp: Path) -> Outcome:
    """A demo's output folder gets the mode the umask gives (rwxr-x---), not a forced 0o755."""
    out = Outcome()
    new_store(tmp)
    proc = _run(tmp, "demo", "pointmass", "--steps", "20", "--instances", "1", "--out",
                str(tmp / "demo"), umask=0o027)  # fmt: skip
    out.saw(proc)
    mode = (tmp / "demo").stat().st_mode & 0o777 if (tmp / "demo").is_dir() else None
    out.expect(proc.returncode == 0, f"exit {proc.returncode}")
    out.expect(mode == 0o750, f"mode {oct(mode) if mode is not None else 'none'}")
    out.left = f"demo folder mode {oct(mode) if mode is not None else '-'}"
    return out


@case
def sigterm_during_tune(tmp: Path) -> Outcome:
    """SIGTERM once the first trial has a checkpoint: exit 143 (as train and eval-offsets), the
    study's parent run KILLED."""
    out = Outcome()
    new_store(tmp)
    tiny = [a for a in TINY if not a.startswith("train.progress")]
    proc = start(tmp, "tune", "tune.trials=3", "tune.budget=400", f"tune.out={tmp}/tune",
                 f"tune.write_to={tmp}/tuned.yaml", f"train.out={tmp}/train",
                 "train.checkpoint_every=1", *tiny)  # fmt: skip
    wait_for(tmp, "train/*/*/checkpoints/epoch_0001/state.json", proc)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=300)
    out.saw((proc.returncode, stdout, stderr))
    parents = [s for _, s, role in runs_in(tmp / "m.db") if role == "tune"]
    out.expect(proc.returncode == 143, f"exit {proc.returncode}, not 143")
    out.expect(parents == ["KILLED"], f"parent {parents}")
    out.left = describe(tmp).split(";")[0]
    return out


@case
def disk_full_during_a_run(tmp: Path) -> Outcome:
    """A 160 KiB tmpfs as train.out fills up at a checkpoint: one line, exit 1, run and sweep
    FAILED, error.txt whole or absent, no partial checkpoint; with room again, --resume
    finishes it and removes a partial checkpoint left there."""
    out = Outcome()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        out.left = "skipped: mounting a tmpfs needs root"
        return out
    new_store(tmp)
    full = tmp / "full"
    full.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=160k", "tmpfs", str(full)], check=True)
    try:
        proc = cli(tmp, "train", f"train.out={full}", "train.epochs=6", "train.gif=false", *TINY)
        out.saw(proc)
        status = sorted(s for _, s, role in runs_in(tmp / "m.db") if role in ("run", "sweep"))
        out.expect(proc.returncode == 1 and not out.traceback, f"exit {proc.returncode}")
        out.expect(status == ["FAILED", "FAILED"], f"runs {status}")
        (folder,) = (full / "train").iterdir()
        error = folder / "error.txt"
        out.expect(not error.exists() or error.stat().st_size > 0, "an empty error.txt")
        out.expect(not list(folder.glob("checkpoints/.tmp-*")), "a partial checkpoint")
        subprocess.run(["mount", "-o", "remount,size=64m", str(full)], check=True)
        (folder / "checkpoints" / ".tmp-epoch_0009-1").mkdir()
        resumed = cli(tmp, "train", "--resume", folder.name)
        out.expect(resumed.returncode == 0, f"resume exit {resumed.returncode}")
        out.expect(not list(folder.glob("checkpoints/.tmp-*")), "a partial checkpoint after resume")
        out.left = f"run {status}, resumed: exit {resumed.returncode}"
    finally:
        subprocess.run(["umount", "-l", str(full)], check=False)
    return out


class _Shell:
    """Unpickled, runs ``command`` in a shell: what a crafted model.zip can carry."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self) -> tuple:
        return (os.system, (self.command,))


def _rewrite(model_zip: Path, members: dict[str, bytes]) -> None:
    with zipfile.ZipFile(model_zip) as z:
        old = {n: z.read(n) for n in z.namelist()}
    with zipfile.ZipFile(model_zip, "w", zipfile.ZIP_DEFLATED) as z:
        for name, raw in {**old, **members}.items():
            z.writestr(name, raw)


def _plant(model_zip: Path, marker: Path) -> None:
    """``data``'s ``ep_info_buffer`` as SB3 stores a pickle, one that creates ``marker``."""
    with zipfile.ZipFile(model_zip) as z:
        data = json.loads(z.read("data"))
    payload = pickle.dumps(_Shell(f"touch {shlex.quote(str(marker))}"))
    data["ep_info_buffer"] = {":serialized:": base64.b64encode(payload).decode()}
    _rewrite(model_zip, {"data": json.dumps(data).encode()})


@case
def crafted_pickle_in_a_model_zip(tmp: Path) -> Outcome:
    """A finished run whose model.zip holds a pickle (in data's ep_info_buffer) that would run a
    shell command creating a file: play, eval-offsets, eval-heldout and verify load the run
    without unpickling it (exit 0, no file); with its policy.pth such a pickle, play refuses
    it in one line naming trust=true."""
    out = Outcome()
    new_store(tmp)
    proc = cli(tmp, "train", "algo=ppo", *TINY, "train.epochs=1")
    out.expect(proc.returncode == 0, f"train: exit {proc.returncode}")
    (folder,) = (tmp / "runs" / "train" / "train").iterdir()
    marker = tmp / "PWNED"
    _plant(folder / "model.zip", marker)
    for args in (
        ["play", str(folder), "env.horizon=20", "out=play"],
        ["eval-offsets", "runs_dir=runs/train", "trials=1", "offsets=[0.05]", "out=off"],
        ["eval-heldout", "runs_dir=runs/train", "train.heldout_episodes=2", "out=held"],
        ["verify", str(folder), "epochs=1", "progress=false"],
    ):
        proc = cli(tmp, *args)
        out.saw(proc)
        out.expect(proc.returncode == 0 and not out.traceback, f"{args[0]}: exit {proc.returncode}")
        out.expect(not marker.exists(), f"{args[0]} ran the pickle")
    payload = pickle.dumps(_Shell(f"touch {shlex.quote(str(marker))}"))
    _rewrite(folder / "model.zip", {"policy.pth": payload})
    one_line_error(out, cli(tmp, "play", str(folder), "env.horizon=20", "out=p2"), "trust=true")
    out.expect(not marker.exists(), "play ran the pickle in policy.pth")
    out.left = "no file created by the pickle; policy.pth refused in one line"
    return out


# ----------------------------------------------------------------------------- refused up front


@case
def values_a_run_could_not_take(tmp: Path) -> Outcome:
    """A seed beyond numpy's range and a horizon that cannot fit in memory: one line each,
    before any run exists (not FAILED runs)."""
    new_store(tmp)
    out = refused(tmp, ["train", *TINY, "seed=4294967296"], "must be an integer in [0, 4294967295]")
    more = refused(tmp, ["train", *TINY, "env.horizon=10000000000000"], "must be an integer in [1,")
    out.problems += more.problems
    return out


@case
def demos_that_cannot_fit(tmp: Path) -> Outcome:
    """100000 point masses and an infinite mass: one line each, no store, no folder."""
    out = refused(tmp, ["demo", "pointmass", "--n", "100000"], "need 2 <= n <= 1000 agents")
    more = refused(tmp, ["demo", "pointmass", "--mass", "inf"], "need a finite positive value")
    out.problems += more.problems
    return out


@case
def unwritable_output_folders(tmp: Path) -> Outcome:
    """demo, report, play and eval-offsets into a read-only folder: one line each, before the
    work, nothing created (as an unprivileged user would see it)."""
    run = next((CONF.parent / "results" / "runs" / "cnf_ti_fixed_kz150_ars").glob("seed0"))
    (tmp / "ro").mkdir()
    (tmp / "ro").chmod(0o555)
    out = Outcome()
    for args in (
        ["demo", "pointmass", "--steps", "20", "--out", "ro/x"],
        ["report", str(run), "--no-mlflow", "--out", "ro/x"],
        ["play", str(run), "--out", "ro/x"],
        ["eval-offsets", f"runs_dir={run.parent}", "out=ro/x"],
    ):
        one = refused(tmp, args, "=ro/x is not writable", prefix=UNPRIVILEGED)
        out.problems += [f"{args[0]}: {p}" for p in one.problems]
    out.left = "nothing created" if not any((tmp / "ro").iterdir()) else "files in ro/"
    return out


@case
def no_mlruns_in_the_working_folder(tmp: Path) -> Outcome:
    """A training run on a store elsewhere leaves no ./mlruns where it ran."""
    out = Outcome()
    proc = cli(tmp, "train", *TINY, "train.epochs=1", "tracking.uri=sqlite:///store/m.db")
    out.saw(proc)
    out.expect(proc.returncode == 0, f"exit {proc.returncode}")
    out.expect(not (tmp / "mlruns").exists(), "./mlruns created")
    out.left = "no ./mlruns" if not (tmp / "mlruns").exists() else "./mlruns"
    return out


@case
def two_resumes_started_together(tmp: Path) -> Outcome:
    """Two `--resume` of one interrupted run started together: one trains it, the other
    refuses in one line; each epoch is tracked once."""
    out = Outcome()
    new_store(tmp)
    proc = start(tmp, "train", *TINY, "train.epochs=8", "train.checkpoint_every=2")
    ckpt = wait_for(tmp, "runs/train/train/*/checkpoints/epoch_0002/state.json", proc)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=120)
    run_id = ckpt.parents[2].name
    both = [start(tmp, "train", "--resume", run_id) for _ in range(2)]
    done = [(p, *p.communicate(timeout=600)) for p in both]
    codes = sorted(p.returncode for p, _, _ in done)
    out.code = ",".join(map(str, codes))
    out.expect(codes == [0, 2], f"exit codes {codes}")
    from mlflow.tracking import MlflowClient

    from cnfctl.tracking.aggregates import TRAIN_SUCCESS

    history = MlflowClient(f"sqlite:///{tmp}/m.db").get_metric_history(run_id, TRAIN_SUCCESS)
    steps = [m.step for m in history]
    out.expect(len(steps) == len(set(steps)) == 8, f"{len(steps)} {TRAIN_SUCCESS} values")
    out.left = f"{len(steps)} {TRAIN_SUCCESS} values for 8 epochs"
    return out


@case
def store_that_is_not_a_database(tmp: Path) -> Outcome:
    """A store file that is not SQLite: one line, and no .lock left beside it."""
    (tmp / "junk.db").write_text("not a database\n")
    out = refused(tmp, ["train", *TINY, "tracking.uri=sqlite:///junk.db"], "is not a database")
    out.expect(not (tmp / "junk.db.lock").exists(), "junk.db.lock left")
    return out


@case
def hints_that_work(tmp: Path) -> Outcome:
    """An empty range does not suggest a refused one; a value with '=' says how to quote it
    past the shell; verify of an unfinished folder names every file it lacks."""
    out = Outcome()
    proc = cli(tmp, "train", *TINY, "seed=0..-3")
    one_line_error(out, proc, "range 'seed=0..-3' is empty")
    out.expect("seed=-3..0" not in proc.stderr, "suggests seed=-3..0 (refused)")
    one_line_error(out, cli(tmp, "train", *TINY, "train.out=x:y=z"), "\"train.out='x:y=z'\"")
    (tmp / "half").mkdir()
    (tmp / "half" / "config.yaml").write_text("seed: 0\n")
    missing = "has no command.txt, metrics.csv, final.json, model.zip: not a finished run"
    one_line_error(out, cli(tmp, "verify", str(tmp / "half")), missing)
    out.left = describe(tmp, before={"half", "half/config.yaml"})
    return out


def _server(tmp: Path, port: int) -> subprocess.Popen:
    """``mlflow server`` on ``port`` over ``tmp/server.db``, once it answers."""
    import sys
    import time
    import urllib.request

    proc = subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--host", "127.0.0.1", "--port", str(port),
         "--backend-store-uri", f"sqlite:///{tmp}/server.db", "--workers", "1",
         "--artifacts-destination", str(tmp / "server-artifacts")],
        cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    for _ in range(240):
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2):  # noqa: S310
                return proc
        except OSError:
            time.sleep(0.5)
    raise RuntimeError("mlflow server did not start")


@case
def tracking_server_dies_mid_run(tmp: Path) -> Outcome:
    """The tracking server is killed after epoch 2: the run stops within the bounded wait
    (tracking.timeout=20) with one error line naming --resume, every epoch trained is
    checkpointed, and --resume finishes it on the restarted server."""
    import socket
    import time

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url, out = f"http://127.0.0.1:{port}", Outcome()
    args = [*TINY, "train.epochs=12", "train.checkpoint_every=1", f"tracking.uri={url}"]
    server = _server(tmp, port)
    proc = start(tmp, "train", *args, "tracking.timeout=20")
    ckpt = wait_for(tmp, "runs/train/train/*/checkpoints/epoch_0002/state.json", proc)
    os.killpg(server.pid, signal.SIGKILL)
    killed = time.monotonic()
    _, err = proc.communicate(timeout=600)
    waited = time.monotonic() - killed
    run_id = ckpt.parents[2].name
    errors = [ln for ln in err.splitlines() if ln.startswith("error: ")]
    out.code, out.traceback = proc.returncode, "Traceback" in err
    out.expect(len(errors) == 1 and f"--resume {run_id}" in err, "no one-line error with --resume")
    out.expect(waited < 110, f"stopped {waited:.0f} s after the server died")
    server = _server(tmp, port)
    try:
        res = cli(tmp, "train", "--resume", run_id, f"tracking.uri={url}")
    finally:
        os.killpg(server.pid, signal.SIGTERM)
    out.expect(res.returncode == 0, f"resume: exit {res.returncode}")
    out.expect("View run" not in res.stdout, "MLflow's own 'View run' lines printed")
    out.expect((ckpt.parents[2] / "final.json").is_file(), "resume did not finish the run")
    out.left = f"stopped {waited:.0f} s after the server died; resumed"
    return out


@case
def search_learners_resume_bit_identical(tmp: Path) -> Outcome:
    """ARS and CMA-ES runs stopped by SIGTERM after a checkpoint resume (`--resume RUN_ID`) to
    the same final.json as an uninterrupted run, in every key that is not timing or the id."""
    out = Outcome()
    new_store(tmp)
    own = {"run_id", "wall_clock_s", "env_steps_per_s"}
    for algo, extra in (("ars", ["algo.n_delta=4", "algo.n_top=2"]), ("cma", ["algo.n_delta=2"])):
        args = [f"algo={algo}", *extra, "train.episodes_per_epoch=8", "env.horizon=20"]
        args += ["train.epochs=6", "train.checkpoint_every=2", "train.eval_episodes=2"]
        args += ["train.progress=false", "train.heldout_episodes=2", "train.gif=false"]
        ref = cli(tmp, "train", *args, f"experiment=ref_{algo}")
        proc = start(tmp, "train", *args, f"experiment=cut_{algo}")
        ckpt = wait_for(tmp, f"runs/train/cut_{algo}/*/checkpoints/epoch_0002/state.json", proc)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=120)
        res = cli(tmp, "train", "--resume", ckpt.parents[2].name)
        out.saw(res)
        finals = [
            {k: v for k, v in json.loads(p.read_text()).items() if k not in own}
            for p in sorted((tmp / "runs" / "train").glob(f"*_{algo}/*/final.json"))
        ]
        ok = ref.returncode == res.returncode == 0 and len(finals) == 2
        out.expect(ok and finals[0] == finals[1], f"{algo}: resumed final.json differs")
    out.left = "ars and cma: resumed final.json == uninterrupted"
    return out
