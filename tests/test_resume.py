"""`cnfctl train --resume` of every learner through the real entry point: a run stopped by
SIGTERM after a checkpoint and resumed equals the uninterrupted run in every non-timing column
of metrics.csv and in final.json."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import CNFCTL, QUICK_END, cli_env, run_cli

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow

#: Per learner, a budget of 6 epochs with a checkpoint every 2 (episodes of 40 steps).
BUDGETS = {
    "ppo": ["algo=ppo", "train.episodes_per_epoch=2", "train.n_envs=1"],
    "ars": ["algo=ars", "algo.n_delta=4", "algo.n_top=2", "train.episodes_per_epoch=8"],
    "cma": ["algo=cma", "algo.n_delta=2", "train.episodes_per_epoch=8"],
}
COMMON = [
    "env.horizon=40",
    "train.epochs=6",
    "train.checkpoint_every=2",
    "train.eval_every=2",
    "train.eval_episodes=2",
    "train.progress=false",
    *QUICK_END,
]
TIMING = {"env_steps_per_s", "wall_clock_s", "rollout_s", "update_s"}
#: final.json keys that name the run or measure the machine
FINAL_OWN = {"run_id", "wall_clock_s", "env_steps_per_s"}


def deterministic(folder: Path) -> tuple[list[dict], dict]:
    """The non-timing cells of metrics.csv and the non-timing keys of final.json."""
    from cnfctl.runs import read_metrics_csv

    rows = [
        {k: v for k, v in r.items() if k not in TIMING}
        for r in read_metrics_csv(folder / "metrics.csv")
    ]
    final = json.loads((folder / "final.json").read_text())
    return rows, {k: v for k, v in final.items() if k not in FINAL_OWN}


def folder_of(tmp: Path, experiment: str) -> Path:
    (folder,) = (p.parent for p in (tmp / "runs" / "train" / experiment).glob("*/config.yaml"))
    return folder


def wait_for(tmp: Path, pattern: str, proc: subprocess.Popen, timeout: float = 300) -> Path:
    t0 = time.time()
    while time.time() - t0 < timeout:
        hits = sorted(tmp.glob(pattern))
        if hits:
            return hits[0]
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    raise AssertionError(f"{pattern} did not appear")


@pytest.mark.parametrize("algo", sorted(BUDGETS))
def test_a_run_stopped_by_sigterm_resumes_bit_identical(tmp, algo):
    budget = [*COMMON, *BUDGETS[algo]]
    ref = run_cli(tmp, "train", *budget, "experiment=ref", timeout=600)
    assert ref.returncode == 0, ref.stderr
    proc = subprocess.Popen(
        [CNFCTL, "train", *budget, "experiment=cut"],
        cwd=tmp,
        env=cli_env(tmp),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    ckpt = wait_for(tmp, "runs/train/cut/*/checkpoints/epoch_0002/state.json", proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    folder = ckpt.parents[2]
    assert not (folder / "final.json").exists(), "the run finished before it was stopped"
    res = run_cli(tmp, "train", "--resume", folder.name, timeout=600)
    assert res.returncode == 0, res.stderr
    assert deterministic(folder) == deterministic(folder_of(tmp, "ref"))
