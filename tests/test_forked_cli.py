"""The suite's forked ``cnfctl`` commands (tests/forked_cli.py) give what a fresh process gives."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import CNFCTL, cli_env, run_command

COMMANDS = [
    [CNFCTL, "--help"],
    [CNFCTL, "train", "seed=x"],  # a one-line error, exit code 2
    [CNFCTL, "report", "."],  # reads the working directory: nothing there
    [sys.executable, "-m", "cnfctl.cli", "train", "policy=cnn"],
]


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: " ".join(c[1:]))
def test_a_forked_command_gives_the_exit_code_and_output_of_a_fresh_process(cmd, tmp_path):
    env = cli_env(tmp_path, COLUMNS="120")
    fresh = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    forked = run_command(cmd, tmp_path, env, 120)
    assert (forked.returncode, forked.stdout, forked.stderr) == (
        fresh.returncode,
        fresh.stdout,
        fresh.stderr,
    )
    assert forked.args == cmd


def test_a_forked_command_past_its_timeout_is_stopped(tmp_path):
    cmd = [CNFCTL, "demo", "pointmass", "--steps", "100000", "--out", str(tmp_path / "demo")]
    with pytest.raises(subprocess.TimeoutExpired):
        run_command(cmd, tmp_path, cli_env(tmp_path), timeout=1)
