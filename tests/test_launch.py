"""Sweep preparation and summaries of `cnfctl train` (in-process; the end-to-end paths through the
real entry point are in test_train_cli.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cnfctl.config import ConfigError
from cnfctl.experiments.launch.launchers import validate_launcher
from cnfctl.experiments.launch.summary import summary_table
from cnfctl.experiments.launch.sweep import SweepResult, prepare, resume
from cnfctl.learners.epochs import epoch_seed, steps_per_epoch
from cnfctl.learners.loop import RunResult
from cnfctl.runs import last_checkpoint, read_metrics_csv, write_metrics_csv


@pytest.fixture(autouse=True)
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path}/mlflow.db")
    return tmp_path


def test_sweep_is_the_cross_product_and_creates_nothing(in_tmp):
    points = prepare(["seed=0..2", "policy=cnf_n,cnf_ti"])
    assert [(c["policy"]["name"], c["seed"]) for _, c in points] == [
        (p, s) for s in range(3) for p in ("cnf_n", "cnf_ti")
    ]
    assert points[0][0] == ["seed=0", "policy=cnf_n"]
    assert list(in_tmp.iterdir()) == []  # validation writes nothing
    cfg = points[0][1]
    assert cfg["tracking"]["uri"] == f"sqlite:///{in_tmp}/mlflow.db"
    assert (
        Path(cfg["train"]["out"]).is_absolute()
        and Path(cfg["train"]["out"]).parent == in_tmp / "runs"
    )


def test_defaults_are_the_published_budget_and_reference_values():
    ((_, cfg),) = prepare(["+experiment=paper"])
    assert cfg["policy"]["name"] == "cnf_ti" and cfg["seed"] == 0
    assert (cfg["train"]["epochs"], cfg["train"]["episodes_per_epoch"], cfg["env"]["horizon"]) == (
        200,
        20,
        250,
    )
    assert steps_per_epoch(cfg) * cfg["train"]["epochs"] == 10**6
    assert (cfg["flow"]["layers"], cfg["flow"]["hidden"]) == (2, 16)
    a = cfg["algo"]
    assert (a["gamma"], a["gae_lambda"], a["clip_range"], a["n_epochs"], a["batch_size"]) == (
        0.99,
        0.95,
        0.1,
        10,
        128,
    )
    assert a["value_net"] == [32, 32] and a["normalize_advantage"] is False
    ((_, n),) = prepare(["policy=cnf_n"])
    assert (n["flow"]["layers"], n["flow"]["hidden"]) == (1, 16)
    ((_, nn),) = prepare(["policy=nn"])
    assert nn["policy"]["net_arch"] == [32, 32] and nn["policy"]["kind"] == "mlp"


@pytest.mark.parametrize(
    "overrides,needle",
    [
        (
            ["algo=ppo", "train.episodes_per_epoch=6", "train.n_envs=4"],
            "multiple of train.n_envs=4",
        ),
        (["train.epochs=0"], "train.epochs=0"),
        (["env.horizon=-5"], "env.horizon=-5"),
        (["seed=-1"], "seed=-1"),
        (["controller.damping_kind=wobbly"], "controller.damping_kind='wobbly'"),
        (["flow.init=zeros"], "flow.init='zeros'"),
        (["flow.order=xxz"], "flow.order='xxz' is invalid; it must be a permutation of 'xyz'"),
        (["launcher=local", "launcher.jobs=0"], "launcher.jobs=0"),
        (["launcher=local", "launcher.start_method=fork"], "launcher.start_method='fork'"),
        (["launcher=local", "launcher.jobs=1,2"], "'launcher' cannot vary"),
    ],
)
def test_bad_values_are_one_line_errors(overrides, needle):
    with pytest.raises(ConfigError) as err:
        prepare(overrides)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_slurm_without_sbatch_says_how_to_run_locally(monkeypatch):
    monkeypatch.setenv("PATH", "/nonexistent")
    with pytest.raises(ConfigError, match="launcher.cluster=local"):
        validate_launcher(
            {"name": "slurm", "jobs": 2, "cluster": "slurm", "time": 10, "cpus": 1, "mem_gb": 1}
        )


def test_resume_accepts_only_tracking_launcher_and_trust_overrides():
    with pytest.raises(ConfigError, match="only tracking.., launcher.. and trust= overrides"):
        resume("abc", ["train.epochs=5"])


def test_summary_table_and_exit_codes():
    ok = RunResult(
        "r1",
        "cnf_ti",
        0,
        "FINISHED",
        epochs=4,
        eval_success_rate=0.5,
        eval_return=-12.345,
        wall_clock_s=61.2,
    )
    killed = RunResult("r2", "nn", 1, "KILLED", epochs=2, message="stopped by SIGTERM at epoch 2")
    table = summary_table([ok, killed])
    lines = table.splitlines()
    assert lines[0].split()[:5] == ["policy", "learner", "seed", "run", "id"]
    assert lines[2].split()[1] == "-"  # no run folder with a config.yaml: learner unknown
    assert (
        "cnf_ti" in lines[2] and "0.50" in lines[2] and "-12.3" in lines[2] and "61 s" in lines[2]
    )
    assert "KILLED" in lines[3] and lines[-1] == "r2: KILLED — stopped by SIGTERM at epoch 2"
    assert SweepResult("p", [ok]).exit_code == 0
    assert SweepResult("p", [ok, killed], signum=15).exit_code == 143
    assert SweepResult("p", [ok, killed], signum=2).exit_code == 130
    assert SweepResult("p", [ok, RunResult("r3", "nn", 0, "FAILED")]).exit_code == 1


def test_epoch_seeds_differ_between_envs_epochs_and_seeds():
    seeds = {epoch_seed(s, i, e) for s in range(3) for i in range(4) for e in range(1, 50)}
    assert len(seeds) == 3 * 4 * 49
    # a function of (seed * 1000 + env, epoch) alone: the same in another process (a resumed
    # run, a worker), whatever was drawn before
    np.random.seed(123)
    here = epoch_seed(2, 1, 7)
    code = "from cnfctl.learners.epochs import epoch_seed; print(epoch_seed(2, 1, 7))"
    there = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert here == int(there.stdout) == np.random.SeedSequence([2001, 7]).generate_state(1)[0]


def test_metrics_csv_round_trip_and_checkpoint_discovery(in_tmp):
    rows = [
        {"epoch": 1, "env_steps": 40, "return_mean": -3.5},
        {"epoch": 2, "env_steps": 80, "return_mean": -2.0, "eval_success_rate": 0.5},
    ]
    write_metrics_csv(in_tmp / "m.csv", rows)
    assert read_metrics_csv(in_tmp / "m.csv") == rows
    ck = in_tmp / "checkpoints"
    assert last_checkpoint(ck) is None
    for e in (2, 10):
        (ck / f"epoch_{e:04d}").mkdir(parents=True)
        (ck / f"epoch_{e:04d}" / "state.json").write_text("{}")
    (ck / "epoch_0011").mkdir()  # incomplete (no state.json): never picked
    os.makedirs(ck / ".tmp-epoch_0012-1")
    assert last_checkpoint(ck).name == "epoch_0010"


def test_slurm_submission_carries_partition_time_cpus_and_parallelism(in_tmp, monkeypatch):
    """The sbatch script submitit would submit (stub srun/sbatch on PATH; no cluster needed)."""
    from cnfctl.experiments.launch.launchers import submitit_executor

    bin_dir = in_tmp / "bin"
    bin_dir.mkdir()
    for tool in ("srun", "sbatch"):
        (bin_dir / tool).write_text("#!/bin/sh\nexit 0\n")
        (bin_dir / tool).chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}:{os.environ['PATH']}")
    ((_, cfg),) = prepare(
        [
            "launcher=slurm",
            "launcher.partition=gpu-short",
            "launcher.time=30",
            "launcher.cpus=2",
            "launcher.jobs=3",
            "launcher.mem_gb=6",
        ]
    )
    executor = submitit_executor(cfg["launcher"])
    assert type(executor._executor).__name__ == "SlurmExecutor"
    script = executor._executor._make_submission_file_text("python -m x", "uid")
    for line in (
        "#SBATCH --partition=gpu-short",
        "#SBATCH --time=30",
        "#SBATCH --cpus-per-task=2",
        "#SBATCH --mem=6GB",
        "#SBATCH --job-name=cnfctl-train",
    ):
        assert line in script, (line, script)
    executor._executor.parameters["map_count"] = 5  # what map_array sets for 5 jobs
    array = executor._executor._make_submission_file_text("python -m x", "uid")
    assert "#SBATCH --array=0-4%3" in array  # at most launcher.jobs=3 at once
    assert str(executor.folder).startswith(str(in_tmp / "runs" / "submitit"))


@pytest.mark.parametrize(
    "launcher",
    [
        {"name": "serial", "jobs": 1},
        {"name": "local", "jobs": 2, "start_method": "spawn"},
    ],
    ids=["serial", "local"],
)
def test_map_calls_in_order_and_raises(launcher: dict) -> None:
    import operator

    from cnfctl.experiments.launch.launchers import map_calls

    calls = [(i, 10 * i) for i in range(5)]
    assert map_calls(operator.add, calls, launcher) == [11 * i for i in range(5)]
    assert map_calls(operator.add, [], launcher) == []
    with pytest.raises(ZeroDivisionError):
        map_calls(operator.truediv, [(1, 1), (1, 0)], launcher)
    with pytest.raises(ConfigError, match="launcher.jobs=0"):
        map_calls(operator.add, calls, {**launcher, "jobs": 0})


def test_summary_table_names_the_learner(tmp_path: Path) -> None:
    """An ARS sweep's table says ars (from each run folder's config.yaml), a PPO one ppo."""
    for name, algo in (("a", "ars"), ("b", "ppo")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.yaml").write_text(f"algo: {{name: {algo}}}\nseed: 0\n")
    results = [RunResult(n, "cnf_ti", 0, "FINISHED", run_dir=str(tmp_path / n)) for n in ("a", "b")]
    rows = [line.split() for line in summary_table(results).splitlines()[2:4]]
    assert [(r[0], r[1]) for r in rows] == [("cnf_ti", "ars"), ("cnf_ti", "ppo")]
