"""What the tests share: the CLI they run, the tiny training budget, the environment of a CLI
subprocess and a fresh tracking store per test.

Test modules import the constants and helpers (``from conftest import CNFCTL, TINY, cli_env,
run_cli``); the fixtures ``template_db`` and ``tmp`` are found by pytest. A blocking ``cnfctl``
command runs through :func:`run_command` (``subprocess.run`` with the output captured, the
process forked from a warm one: tests/forked_cli.py); a test that signals the process, or looks
at what a fresh interpreter imports, starts it with ``subprocess`` itself.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from forked_cli import CNFCTL, run_command  # noqa: F401 (the test modules import them here)

#: The end of a tiny run, for tests that do not look at it: a held-out evaluation of 2 episodes
#: (not conf/train's 100) and no rollout.gif (learning_curve.png is always written). A test of
#: those artifacts sets them back (tests/test_learners.py, tests/test_ui.py).
QUICK_END = ["train.heldout_episodes=2", "train.gif=false"]
#: The smallest PPO training run (``algo=ppo``: PPO at its defaults, the paper's setting, not the
#: policy's default preset): one env, two episodes of 20 steps per epoch, two evaluation episodes,
#: no progress bar, :data:`QUICK_END`.
TINY = [
    "algo=ppo",
    "train.episodes_per_epoch=2",
    "env.horizon=20",
    "train.n_envs=1",
    "train.eval_episodes=2",
    "train.progress=false",
    *QUICK_END,
]


def pytest_configure(config: pytest.Config) -> None:
    """For the whole suite on pytest-xdist workers (``make test``), before they start: compile
    the numba kernels the suite uses into numba's cache (tests/compile_kernels.py, in parallel
    processes), so that no worker or CLI subprocess compiles one again. Only speed depends on it;
    a run of chosen test files skips it."""
    parallel = getattr(config.option, "numprocesses", None)
    whole = config.args_source == pytest.Config.ArgsSource.TESTPATHS
    if hasattr(config, "workerinput") or not parallel or not whole:
        return
    if os.environ.get("CNFCTL_KERNELS", "numba") != "numba":
        return
    subprocess.run([sys.executable, str(Path(__file__).with_name("compile_kernels.py"))])


def cli_env(tmp: Path, **extra: str) -> dict[str, str]:
    """The environment of a ``cnfctl`` subprocess run in ``tmp``: its store ``tmp/mlflow.db``,
    no Python warnings on stderr (the tests read stderr), plus ``extra``."""
    return {
        **os.environ,
        "MLFLOW_TRACKING_URI": f"sqlite:///{tmp}/mlflow.db",
        "PYTHONWARNINGS": "ignore",
        **extra,
    }


def run_cli(tmp: Path, *args: str, timeout: float = 300, **env: str) -> subprocess.CompletedProcess:
    """``cnfctl ARGS...`` run in ``tmp`` (:func:`cli_env`, plus ``env``), its output captured
    (a process forked from a warm one: tests/forked_cli.py)."""
    return run_command([CNFCTL, *args], cwd=tmp, env=cli_env(tmp, **env), timeout=timeout)


@pytest.fixture(scope="session")
def template_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An empty, migrated store (creating one takes seconds; tests copy it)."""
    from mlflow.tracking import MlflowClient

    path = tmp_path_factory.mktemp("mlflow-template") / "mlflow.db"
    MlflowClient(tracking_uri=f"sqlite:///{path}").search_experiments()
    return path


@pytest.fixture
def tmp(tmp_path: Path, template_db: Path) -> Path:
    """A test's folder holding a copy of the empty store (``mlflow.db``)."""
    shutil.copy(template_db, tmp_path / "mlflow.db")
    return tmp_path


def shared_store(tmp_path_factory: pytest.TempPathFactory, template_db: Path, name: str) -> Path:
    """A new session folder ``name`` holding a copy of the empty store (``mlflow.db``)."""
    root = tmp_path_factory.mktemp(name)
    shutil.copy(template_db, root / "mlflow.db")
    return root


#: One finished tiny run of each learner: 3 epochs of a few 20-step episodes, evaluated every
#: epoch on 4 episodes, with its rollout.gif. tests/test_verify.py retrains and verifies them,
#: tests/test_learners.py plays and evaluates them (both modules are in the xdist group
#: ``learner_runs``, so that one worker trains them once).
LEARNER_RUNS = {
    "ppo": ["algo=ppo", "train.episodes_per_epoch=2", "train.n_envs=1"],
    "ars": ["algo=ars", "algo.n_delta=4", "algo.n_top=2", "train.episodes_per_epoch=8"],
    "cma": ["algo=cma", "algo.n_delta=2", "train.episodes_per_epoch=8"],
}
LEARNER_COMMON = [
    "policy=cnf_ti",
    "env.horizon=20",
    "train.epochs=3",
    "train.eval_every=1",
    "train.eval_episodes=4",
    "train.progress=false",
    *QUICK_END,
    "train.gif=true",
]


@pytest.fixture(scope="session")
def learner_runs(
    tmp_path_factory: pytest.TempPathFactory, template_db: Path
) -> tuple[Path, dict[str, Path]]:
    """:data:`LEARNER_RUNS` trained by the CLI (experiment = the learner's name): ``(working
    folder, {learner: run folder})``; the folder's ``mlflow.db`` is their store."""
    cwd = shared_store(tmp_path_factory, template_db, "learner_runs")
    folders = {}
    for algo, tiny in LEARNER_RUNS.items():
        proc = run_cli(cwd, "train", *LEARNER_COMMON, *tiny, f"experiment={algo}", timeout=600)
        assert proc.returncode == 0, proc.stderr
        (folder,) = (p.parent for p in (cwd / "runs" / "train" / algo).glob("*/final.json"))
        folders[algo] = folder
    return cwd, folders


def wait_for_file(pattern: str, root: Path, proc: subprocess.Popen, timeout: float = 300) -> Path:
    """The first file below ``root`` matching ``pattern`` once it appears (the command ``proc``
    still running: else an AssertionError with its output)."""
    import time

    t0 = time.time()
    while time.time() - t0 < timeout:
        hits = sorted(root.glob(pattern))
        if hits:
            return hits[0]
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    raise AssertionError(f"{pattern} did not appear within {timeout} s")


#: The budget of the tiny sweep behind tests/test_ui.py and tests/test_ui_browser.py: 2 epochs
#: of 2 episodes of 20 steps, evaluated every epoch (rollout.gif stays: test_ui checks the
#: artifact view).
UI_TINY = [
    "algo=ppo",
    "train.epochs=2",
    "train.episodes_per_epoch=2",
    "env.horizon=20",
    "train.n_envs=1",
    "train.eval_episodes=2",
    "train.eval_every=1",
    "train.heldout_episodes=2",
]


@pytest.fixture(scope="session")
def ui_sweep(tmp_path_factory: pytest.TempPathFactory, template_db: Path) -> dict:
    """A sweep of two tiny runs through the CLI (exploration=gains, seeds 0 and 1,
    :data:`UI_TINY`, progress bar on, 200 columns): ``{"tmp": its folder and store, "parent":
    the sweep's run id, "stderr": its progress}``. tests/test_ui.py reads it; test_ui_browser.py
    copies its store (both modules are in the xdist group ``ui``: one worker runs it once)."""
    tmp = shared_store(tmp_path_factory, template_db, "uistore")
    args = ["train", "exploration=gains", "seed=0,1", *UI_TINY, "train.progress=true"]
    proc = run_cli(tmp, *args, timeout=400, COLUMNS="200")
    assert proc.returncode == 0, proc.stderr
    parent = proc.stdout.strip().splitlines()[-1].split(":", 1)[1].strip()
    return {"tmp": tmp, "parent": parent, "stderr": proc.stderr}


def stopped_run(tmp: Path, *args: str, experiment: str = "train", epoch: int = 2) -> Path:
    """The run folder of ``cnfctl train ARGS experiment=EXPERIMENT`` in ``tmp``, stopped by
    SIGTERM once its checkpoint of epoch ``epoch`` is written (exit 143 checked)."""
    import signal

    proc = subprocess.Popen(
        [CNFCTL, "train", *args, f"experiment={experiment}"],
        cwd=tmp,
        env=cli_env(tmp),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    pattern = f"runs/train/{experiment}/*/checkpoints/epoch_{epoch:04d}/state.json"
    ckpt = wait_for_file(pattern, tmp, proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    return ckpt.parents[2]


@pytest.fixture
def small_disk(tmp: Path):
    """``mount(name, size)``: a tmpfs of ``size`` (e.g. ``"64k"``) at ``tmp/name`` (root only;
    unmounted afterwards)."""
    import shutil

    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root and mount(8)")
    mounted: list[Path] = []

    def mount(name: str, size: str) -> Path:
        where = tmp / name
        where.mkdir()
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
            capture_output=True,
        )
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
        mounted.append(where)
        return where

    try:
        yield mount
    finally:
        for where in mounted:
            subprocess.run(["umount", "-l", str(where)], check=False)
