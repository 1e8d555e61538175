"""`cnfctl train --resume` of every learner through the real entry point: a run stopped by
SIGTERM after a checkpoint and resumed equals the uninterrupted run in every non-timing column
of metrics.csv and in final.json."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from conftest import CNFCTL, LEARNER_RUNS, QUICK_END, cli_env, run_cli, stopped_run

from cnfctl.tracking.aggregates import TRAIN_SUCCESS  # the training success's MLflow name

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow

#: Per learner, the tiny runs' learner settings (conftest.LEARNER_RUNS) at 6 epochs of 40-step
#: episodes with a checkpoint every 2.
BUDGETS = LEARNER_RUNS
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


@pytest.mark.parametrize("algo", sorted(BUDGETS))
def test_a_run_stopped_by_sigterm_resumes_bit_identical(tmp, algo):
    budget = [*COMMON, *BUDGETS[algo]]
    ref = run_cli(tmp, "train", *budget, "experiment=ref", timeout=600)
    assert ref.returncode == 0, ref.stderr
    folder = stopped_run(tmp, *budget, experiment="cut")
    assert not (folder / "final.json").exists(), "the run finished before it was stopped"
    res = run_cli(tmp, "train", "--resume", folder.name, timeout=600)
    assert res.returncode == 0, res.stderr
    assert deterministic(folder) == deterministic(folder_of(tmp, "ref"))


def test_two_resumes_of_one_run_started_together_train_it_once(tmp):
    """The second of two `--resume` of the same run refuses in one line (the run folder's lock,
    or the run already RUNNING); the tracked run gets each epoch's metrics once."""
    import mlflow

    budget = [*COMMON, *BUDGETS["ppo"], "train.epochs=8"]
    run_id = stopped_run(tmp, *budget, experiment="cut").name
    resumes = [
        subprocess.Popen(
            [CNFCTL, "train", "--resume", run_id],
            cwd=tmp,
            env=cli_env(tmp),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    outs = [(p, *p.communicate(timeout=600)) for p in resumes]
    codes = sorted(p.returncode for p, _, _ in outs)
    assert codes == [0, 2], [err for _, _, err in outs]
    (refusal,) = [err.strip() for p, _, err in outs if p.returncode == 2]
    assert "\n" not in refusal and "Traceback" not in refusal, refusal
    assert "being resumed by another process" in refusal or "is still RUNNING" in refusal
    client = mlflow.MlflowClient(f"sqlite:///{tmp}/mlflow.db")
    steps = [m.step for m in client.get_metric_history(run_id, TRAIN_SUCCESS)]
    assert len(steps) == len(set(steps)) == 8, steps
