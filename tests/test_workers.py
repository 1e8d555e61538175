"""``train.workers``: one run's envs stepped in worker processes (cnfctl/envs/workers.py).

A run with two workers equals the run with one in every non-timing column of metrics.csv and in
final.json (ARS, CMA-ES, PPO), also when it is stopped by SIGTERM and resumed; the workers' calls
equal the same calls in this process; an error in a worker is raised in the run; the workers
ignore the signals the run handles and end with the run, also when it is killed (no orphans).
"""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from conftest import LEARNER_RUNS, QUICK_END, run_cli, stopped_run
from test_resume import deterministic, folder_of

from cnfctl.envs import factory, workers

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow

COMMON = [
    "policy=cnf_ti",
    "env.horizon=20",
    "train.epochs=3",
    "train.eval_every=2",
    "train.eval_episodes=3",
    "train.checkpoint_every=1",
    "train.progress=false",
    *QUICK_END,
]
#: PPO with 4 envs, so that two workers hold two each.
BUDGETS = {
    **LEARNER_RUNS,
    "ppo": ["algo=ppo", "train.episodes_per_epoch=4", "train.n_envs=4"],
}
MAKE = functools.partial(factory.make_env, {"horizon": 15})


def alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def processes_with(mark: str) -> list[int]:
    """Pids of the live processes whose environment holds ``mark``."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and mark.encode() in (proc / "environ").read_bytes():
                found.append(int(proc.name))
        except OSError:
            continue
    return [pid for pid in found if alive(pid)]


def wait_gone(mark: str, timeout: float = 20) -> list[int]:
    """The processes marked ``mark`` still alive after waiting up to ``timeout`` s for them."""
    end = time.monotonic() + timeout
    while (left := processes_with(mark)) and time.monotonic() < end:
        time.sleep(0.2)
    return left


@pytest.mark.parametrize("algo", sorted(BUDGETS))
def test_two_workers_train_the_run_of_one(tmp, algo):
    budget = [*COMMON, *BUDGETS[algo]]
    for w in (1, 2):
        res = run_cli(tmp, "train", *budget, f"train.workers={w}", f"experiment=w{w}", timeout=600)
        assert res.returncode == 0, res.stderr
    one, two = deterministic(folder_of(tmp, "w1")), deterministic(folder_of(tmp, "w2"))
    assert len(one[0]) == 3
    assert one == two


def test_a_stopped_run_with_workers_resumes_bit_identical_and_leaves_none(tmp, monkeypatch):
    mark = f"CNFCTL_TEST_WORKERS={uuid.uuid4().hex}"
    monkeypatch.setenv(*mark.split("="))
    budget = [*COMMON, *BUDGETS["ars"], "train.epochs=5", "train.workers=2"]
    ref = run_cli(tmp, "train", *budget, "experiment=ref", timeout=600)
    assert ref.returncode == 0, ref.stderr
    folder = stopped_run(tmp, *budget, experiment="cut")
    assert not (folder / "final.json").exists(), "the run finished before it was stopped"
    assert wait_gone(mark) == [], "worker processes outlived the stopped run"
    res = run_cli(tmp, "train", "--resume", folder.name, timeout=600)
    assert res.returncode == 0, res.stderr
    assert deterministic(folder) == deterministic(folder_of(tmp, "ref"))
    assert wait_gone(mark) == []


def test_calls_in_workers_equal_the_calls_here():
    here = [MAKE() for _ in range(5)]
    mixed = workers.make_envs(MAKE, 5, 2)
    try:
        assert [isinstance(e, workers.RemoteEnv) for e in mixed] == [0, 1, 0, 1, 0]
        assert mixed[1].observation_space == here[0].observation_space
        seeds = [(s,) for s in (3, 1, 4, 1, 5)]
        a = workers.each(here, workers.reset_from, seeds)
        b = workers.each(mixed, workers.reset_from, seeds)
        rng = np.random.default_rng(0)
        for _ in range(15):
            actions = [(rng.uniform(-1, 1, 6).astype(np.float32),) for _ in range(5)]
            a += workers.each(here, "step", actions)
            b += workers.each(mixed, "step", actions)
        assert len(a) == len(b) == 80
        for x, y in zip(a, b, strict=True):
            assert all(np.array_equal(u, v) for u, v in zip(x[:-1], y[:-1], strict=True))
            assert x[-1].keys() == y[-1].keys()
        assert mixed[3].step(np.zeros(6, np.float32))[0].shape == (12,)  # one call
    finally:
        workers.close(mixed)
        for env in here:
            env.close()
    assert not any(e.worker.process.is_alive() for e in mixed[1::2])


def test_an_error_in_a_worker_is_raised_here_and_the_workers_still_answer():
    envs = workers.make_envs(MAKE, 4, 2)
    try:
        with pytest.raises(AttributeError, match="no_such_call"):
            workers.each(envs, "no_such_call", [()] * 4)
        obs = workers.each(envs, workers.reset_from, [(0,), (1,), (2,), (3,)])
        assert len(obs) == 4
    finally:
        workers.close(envs)


def test_workers_ignore_the_run_s_signals_and_end_when_closed():
    envs = workers.make_envs(MAKE, 2, 2)
    worker = envs[1].worker
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGUSR2):
        os.kill(worker.process.pid, sig)
    time.sleep(0.5)
    assert worker.process.is_alive()
    assert envs[1].reset(seed=0)[0].shape == (12,)
    workers.close(envs)
    assert worker.process.exitcode == 0


KILLED_PARENT = """
import functools, sys, time
from cnfctl.envs import factory, workers
envs = workers.make_envs(functools.partial(factory.make_env, {"horizon": 15}), 3, 3)
print(envs[1].worker.process.pid, envs[2].worker.process.pid, flush=True)
time.sleep(600)
"""


def test_workers_of_a_killed_run_end():
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_PARENT], stdout=subprocess.PIPE, text=True, env=os.environ
    )
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2
    proc.kill()
    proc.wait()
    end = time.monotonic() + 20
    while time.monotonic() < end and any(alive(p) for p in pids):
        time.sleep(0.2)
    assert not any(alive(p) for p in pids), "orphaned worker processes"
