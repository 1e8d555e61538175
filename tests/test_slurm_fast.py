"""cnfctl.experiments.launch.slurm without a cluster (stub Slurm commands on PATH): the batch
script, the squeue watcher, submitit's warnings, the error lines of dead jobs. tests/test_slurm.py
runs the real thing."""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import pytest

from cnfctl.experiments.launch import slurm


@pytest.fixture
def stub_slurm(tmp_path, monkeypatch):
    """sbatch, srun, sacct (accounting disabled) and squeue (prints $SQUEUE_OUT) on PATH."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    scripts = {
        "sbatch": "exit 0",
        "srun": "exit 0",
        "sacct": 'echo "Slurm accounting storage is disabled" >&2; exit 1',
        "squeue": 'printf "%b" "$SQUEUE_OUT"',
    }
    for tool, body in scripts.items():
        (bin_dir / tool).write_text(f"#!/bin/sh\n{body}\n")
        (bin_dir / tool).chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}:{os.environ['PATH']}")
    monkeypatch.chdir(tmp_path)
    slurm.sacct_works.cache_clear()
    yield tmp_path
    slurm.sacct_works.cache_clear()


def launcher(**kw):
    base = {
        "name": "slurm",
        "cluster": "slurm",
        "jobs": 16,
        "partition": None,
        "time": 240,
        "cpus": 1,
        "mem_gb": 4,
        "folder": "runs/submitit",
        "signal_delay_s": 90,
        "max_timeouts": 3,
    }
    from cnfctl.experiments.launch.launchers import launcher_settings

    return launcher_settings({**base, **kw})


def test_python_is_the_batch_script_and_gets_usr2_before_the_time_limit(stub_slurm):
    ex = slurm.executor(launcher())
    text = ex._executor._make_submission_file_text(ex._executor._submitit_command_str, "uid")
    assert f"\nexec {sys.executable} -u -m submitit.core._submit " in text
    assert "#SBATCH --signal=B:USR2@90" in text
    assert "trap '' USR2" in text  # a USR2 before python has its handler is not fatal
    assert "srun" not in text
    short = slurm.executor(launcher(time=1))
    text = short._executor._make_submission_file_text("python", "uid")
    assert "#SBATCH --signal=B:USR2@15" in text  # at most a quarter of the time limit
    assert ex._executor.max_num_timeout == 3


def test_without_sacct_the_watcher_reads_squeue_and_ends_jobs_it_no_longer_lists(
    stub_slurm, monkeypatch
):
    monkeypatch.setenv("SQUEUE_OUT", "7_0|RUNNING|vm\\n7_1|COMPLETED|vm\\n7_2|PENDING|\\n")
    watcher = slurm.SlurmWatcher(delay_s=1)
    for job in ("7_0", "7_1", "7_2", "7_3", "8"):
        watcher.register_job(job)
    watcher.update()
    assert watcher.squeue is True
    assert watcher.get_state("7_0", mode="cache") == "RUNNING"
    done = {j: watcher.is_done(j, mode="cache") for j in ("7_0", "7_1", "7_2", "7_3", "8")}
    # finished, and gone from the queue (a job that died without a result): done, no endless wait
    assert done == {"7_0": False, "7_1": True, "7_2": False, "7_3": True, "8": True}
    cmd = watcher._make_command()
    assert cmd[0] == "squeue" and "--states=all" in cmd and cmd[-1] == "--jobs=7"


def test_each_submitit_warning_is_printed_once_and_only_on_stderr():
    slurm.quiet_submitit_logging()
    slurm.quiet_submitit_logging()  # idempotent: no second filter
    log = logging.getLogger("submitit")
    handlers = {h.get_name(): h for h in log.handlers}

    def record(msg: str, level: int = logging.WARNING) -> logging.LogRecord:
        return log.makeRecord("submitit", level, __file__, 1, msg, (), None)

    passed = [
        log.filter(record(f"Call #{n} - Bypassing sacct error, status may be inaccurate."))
        for n in (1, 2, 3)
    ]
    assert passed == [True, False, False]  # once, whatever the call number
    assert log.filter(record("another warning"))
    assert not handlers["submitit_out"].filter(record("x"))  # warnings: not on stdout
    assert handlers["submitit_err"].filter(record("x"))  # but on stderr
    assert handlers["submitit_out"].filter(record("info", logging.INFO))  # infos as before


def test_the_error_line_of_a_dead_job():
    failed = (
        "Job (task=0) failed during processing with trace:\n----------------------\n"
        "Traceback (most recent call last):\n  File x\nValueError: boom\n"
        "----------------------\nYou can check full logs with 'job.stderr(0)' and "
        "'job.stdout(0)'or at paths:\n  - /a/1_0_log.err\n  - /a/1_0_log.out"
    )
    assert slurm.job_error(Exception(failed)) == "ValueError: boom"
    gone = (
        "Job 5_0 (task: 0) with path /a/5_0_0_result.pkl\nhas not produced any output "
        "(state: FAILED)\nError stream produced:\n----\nslurmstepd: error: *** JOB 5 ***"
    )
    assert slurm.job_error(Exception(gone)) == "the job ended without a result (state: FAILED)"


def test_refused_settings_are_one_line_before_anything_is_created(stub_slurm):
    from cnfctl.errors import ConfigError

    (stub_slurm / "bin" / "sbatch").write_text(
        "#!/bin/sh\necho 'sbatch: error: invalid partition specified: nope' >&2\nexit 1\n"
    )
    slurm._check_submission.cache_clear()
    with pytest.raises(ConfigError, match="launcher.partition=nope .*invalid partition"):
        slurm.check_submission(launcher(partition="nope"))
    slurm._check_submission.cache_clear()
    assert not Path("runs").exists()
