"""``cnfctl`` commands of the suite as processes forked from a warm one.

A CLI test runs ``cnfctl ARGS`` as a process of its own, and a fresh interpreter spends ~5
CPU-seconds importing torch, MLflow, Stable-Baselines3 and matplotlib before the command does
anything; the suite runs some hundreds. :func:`run_command` gives the same result as
``subprocess.run(cmd, capture_output=True, text=True, ...)`` for a ``cnfctl`` command (the
console script or ``python -m cnfctl.cli``), but the process is forked from a server (one per
pytest process, this file run as a script) that has imported those third-party libraries once
and nothing of cnfctl. The forked child takes the command's working directory, environment,
``sys.argv`` and ``__main__``, its own stdin (/dev/null), stdout and stderr, re-seeds the random
generators, then imports cnfctl and runs the real entry point; it exits as the command does
(atexit handlers included), and its exit code, stdout and stderr are the result. A timeout
kills it (SIGALRM) and raises :class:`subprocess.TimeoutExpired`.

What a fork cannot give is a fresh interpreter: tests that signal a process, read what it
imports or time its start use ``subprocess`` directly. ``CNFCTL_TEST_FORK=0`` makes
:func:`run_command` plain ``subprocess.run`` (to compare, or where fork is not available).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

#: The installed ``cnfctl`` entry point of this interpreter's environment.
CNFCTL = str(Path(sys.executable).with_name("cnfctl"))
#: What the server imports before it forks: the third-party libraries a command spends its start
#: on. Nothing of cnfctl (it reads its environment when imported) and nothing that prints.
WARM = (
    "torch",
    "torch._dynamo",
    "numpy",
    "pandas",
    "matplotlib",
    "matplotlib.pyplot",
    "gymnasium",
    "stable_baselines3",
    "mlflow",
    "mlflow.tracking",
    "mlflow.store.tracking.sqlalchemy_store",
    "hydra",
    "omegaconf",
    "typer",
    "numba",
    "optuna",
)


def entry(cmd: list[str]) -> list[str] | None:
    """The cnfctl arguments of ``cmd`` (``[CNFCTL, *args]`` or ``[python, "-m", "cnfctl.cli",
    *args]``), with its form first: ``["script", *args]`` / ``["module", *args]``; None if
    ``cmd`` is not a cnfctl command."""
    if cmd and cmd[0] == CNFCTL:
        return ["script", *cmd[1:]]
    if cmd[:3] == [sys.executable, "-m", "cnfctl.cli"]:
        return ["module", *cmd[3:]]
    return None


class _Server:
    """The warm process of this pytest process, started on first use."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None
        self.lock = threading.Lock()

    def start(self) -> subprocess.Popen:
        if self.proc is None or self.proc.poll() is not None:
            env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}
            self.proc = subprocess.Popen(
                [sys.executable, __file__],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,  # the imports' log lines; a child has its own
                text=True,
                env=env,
            )
            if self.proc.stdout.readline().strip() != "ready":
                raise RuntimeError("the forked-CLI server did not start (tests/forked_cli.py)")
        return self.proc

    def call(self, request: dict[str, Any]) -> int:
        with self.lock:
            proc = self.start()
            proc.stdin.write(json.dumps(request) + "\n")
            proc.stdin.flush()
            reply = proc.stdout.readline()
        if not reply:
            raise RuntimeError("the forked-CLI server died (tests/forked_cli.py)")
        return int(json.loads(reply)["returncode"])


_SERVER = _Server()


def run_command(
    cmd: list[str],
    cwd: str | Path | None = None,
    env: dict[str, str] | None = None,
    timeout: float | None = None,
) -> subprocess.CompletedProcess:
    """``subprocess.run(cmd, cwd=cwd, env=env, timeout=timeout, capture_output=True,
    text=True)``, forked from the warm server when ``cmd`` is a cnfctl command."""
    args = entry(list(map(str, cmd)))
    if args is None or os.environ.get("CNFCTL_TEST_FORK", "1") == "0" or os.name != "posix":
        return subprocess.run(
            cmd, cwd=cwd, env=env, timeout=timeout, capture_output=True, text=True
        )
    with tempfile.TemporaryDirectory(prefix="cnfctl-fork-") as box:
        out, err = Path(box, "stdout"), Path(box, "stderr")
        request = {
            "args": args,
            "cwd": str(cwd or os.getcwd()),
            "env": dict(os.environ if env is None else env),
            "timeout": timeout,
            "stdout": str(out),
            "stderr": str(err),
        }
        code = _SERVER.call(request)
        stdout, stderr = out.read_text(errors="replace"), err.read_text(errors="replace")
    if timeout is not None and code == -signal.SIGALRM:  # the child's alarm: the timeout
        raise subprocess.TimeoutExpired(cmd, timeout, output=stdout, stderr=stderr)
    return subprocess.CompletedProcess(cmd, code, stdout, stderr)


# --- the server (this file run as a script) ---------------------------------------------------


def _child(request: dict[str, Any], filters: list) -> None:
    """In the forked child: become the command, run it and exit with its code (never returns)."""
    import io
    import random
    import warnings

    os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
    for fd, name in ((1, "stdout"), (2, "stderr")):
        os.dup2(os.open(request[name], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), fd)
    encoding = sys.stdout.encoding
    sys.stdin = sys.__stdin__ = open(0, encoding=encoding, closefd=False)  # noqa: SIM115
    sys.stdout = sys.__stdout__ = io.TextIOWrapper(open(1, "wb", closefd=False), encoding)  # noqa: SIM115
    sys.stderr = sys.__stderr__ = io.TextIOWrapper(
        open(2, "wb", closefd=False),  # noqa: SIM115
        encoding,
        errors="backslashreplace",
        line_buffering=True,
    )
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    warnings.filters[:] = filters
    options = os.environ.get("PYTHONWARNINGS", "")
    warnings._processoptions([o for o in options.split(",") if o])  # type: ignore[attr-defined]
    random.seed()
    import numpy as np
    import torch

    np.random.seed()
    torch.seed()
    if request["timeout"] is not None:
        signal.alarm(max(1, math.ceil(float(request["timeout"]))))
    os._exit(_exit_code(request["args"]))


def _exit_code(command: list[str]) -> int:
    """Run the command as its process's main program; its exit code, after the interpreter's
    exit work a real process does too (atexit handlers, flushed output). The rest of a real
    interpreter's teardown is left out: it would touch every object the server imported."""
    import atexit
    import runpy
    import traceback
    import types

    form, *args = command
    try:
        if form == "script":
            main = types.ModuleType("__main__")
            main.__file__ = CNFCTL
            sys.modules["__main__"] = main
            sys.argv = [CNFCTL, *args]
            from cnfctl.cli import app

            app()
        else:
            sys.argv = ["-m", *args]
            runpy.run_module("cnfctl.cli", run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as stop:
        code = _code_of(stop)
    except BaseException:  # noqa: BLE001 - what the interpreter does with an uncaught one
        traceback.print_exc()
        code = 1
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    return code


def _code_of(stop: SystemExit) -> int:
    """The exit code of ``sys.exit(stop.code)``, as the interpreter computes it."""
    if stop.code is None:
        return 0
    if isinstance(stop.code, int):
        return stop.code
    print(stop.code, file=sys.stderr)
    return 1


def serve() -> None:
    """Import :data:`WARM`, then fork a child per request line and reply its exit code."""
    import gc
    import importlib
    import warnings

    replies = os.fdopen(os.dup(1), "w")  # fd 1 itself goes to /dev/null (C-level prints)
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
    for name in WARM:
        importlib.import_module(name)
    gc.freeze()  # a child's collections then leave the server's objects (and pages) alone
    filters = list(warnings.filters)
    replies.write("ready\n")
    replies.flush()
    for line in sys.stdin:
        request = json.loads(line)
        pid = os.fork()
        if pid == 0:
            replies.close()
            _child(request, filters)
        _, status = os.waitpid(pid, 0)
        replies.write(json.dumps({"returncode": os.waitstatus_to_exitcode(status)}) + "\n")
        replies.flush()


if __name__ == "__main__":
    serve()
