"""What the tests share: the CLI they run, the tiny training budget, the environment of a CLI
subprocess and a fresh tracking store per test.

Test modules import the constants and helpers (``from conftest import CNFCTL, TINY, cli_env,
run_cli``); the fixtures
``template_db`` and ``tmp`` are found by pytest.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

#: The installed ``cnfctl`` entry point of this interpreter's environment.
CNFCTL = str(Path(sys.executable).with_name("cnfctl"))
#: The end of a tiny run, for tests that do not look at it: a held-out evaluation of 2 episodes
#: (not conf/train's 100) and no rollout.gif (learning_curve.png is always written). A test of
#: those artifacts sets them back (tests/test_learners.py, tests/test_ui.py).
QUICK_END = ["train.heldout_episodes=2", "train.gif=false"]
#: The smallest PPO training run: one env, two episodes of 20 steps per epoch, two evaluation
#: episodes, no progress bar, :data:`QUICK_END`.
TINY = [
    "train.episodes_per_epoch=2",
    "env.horizon=20",
    "train.n_envs=1",
    "train.eval_episodes=2",
    "train.progress=false",
    *QUICK_END,
]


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
    """``cnfctl ARGS...`` run in ``tmp`` (:func:`cli_env`, plus ``env``), its output captured."""
    return subprocess.run(
        [CNFCTL, *args],
        cwd=tmp,
        env=cli_env(tmp, **env),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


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
