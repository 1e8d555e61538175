"""`cnfctl train` through the real entry point (subprocess), with tiny budgets: runs, sweeps,
launchers, kill + resume, determinism and bad input."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
from pathlib import Path

import pytest
from conftest import CNFCTL, cli_env, run_cli, shared_store
from conftest import TINY as BASE_TINY
from conftest import wait_for_file as _wait_for

from cnfctl import tracking

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow

#: The shared tiny budget (a held-out evaluation of 2 episodes at the end, no rollout.gif).
TINY = BASE_TINY
TIMING = {"env_steps_per_s", "wall_clock_s", "rollout_s", "update_s", "wall_clock_total_s"}


def cnfctl(tmp: Path, *args: str, timeout: float = 240, **env: str) -> subprocess.CompletedProcess:
    return run_cli(tmp, "train", *args, timeout=timeout, **env)


def client(tmp: Path):
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=f"sqlite:///{tmp}/mlflow.db")


def children(tmp: Path, parent_id: str) -> list:
    """The training runs of a sweep (its aggregate runs left out)."""
    c = client(tmp)
    exp = c.get_run(parent_id).info.experiment_id
    kids = c.search_runs([exp], f"tags.mlflow.parentRunId = '{parent_id}'")
    return [r for r in kids if r.data.tags.get("cnfctl.role") != tracking.AGGREGATE_ROLE]


def parent_id(proc: subprocess.CompletedProcess) -> str:
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("parent run:")][-1]
    return line.split(":", 1)[1].strip()


def history(tmp: Path, run_id: str, key: str) -> list[tuple[int, float]]:
    return sorted((m.step, m.value) for m in client(tmp).get_metric_history(run_id, key))


def deterministic_rows(run_dir: Path) -> list[dict]:
    from cnfctl.runs import read_metrics_csv

    return [
        {k: v for k, v in r.items() if k not in TIMING}
        for r in read_metrics_csv(run_dir / "metrics.csv")
    ]


PER_EPOCH = [
    "epoch",
    "return_mean",
    "success_rate",
    "final_distance",
    "reward_distance",
    "reward_velocity",
    "reward_force",
    "reward_terminal",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clip_fraction",
    "std",
    "env_steps_per_s",
]


def test_each_policy_trains_to_a_finished_run_with_metrics_and_artifacts(tmp):
    system_tmp = tmp / "system_tmp"
    system_tmp.mkdir()
    proc = cnfctl(tmp, "policy=cnf_n,cnf_ti,nn", "train.epochs=2", *TINY, TMPDIR=str(system_tmp))
    assert proc.returncode == 0, proc.stderr
    assert not list(system_tmp.glob("SB3-*")), "a run left SB3 logger folders in the temp dir"
    kids = children(tmp, parent_id(proc))
    assert sorted(r.data.tags["policy"] for r in kids) == ["cnf_n", "cnf_ti", "nn"]
    assert client(tmp).get_run(parent_id(proc)).info.status == "FINISHED"
    from stable_baselines3 import PPO

    from cnfctl.envs.dual_arm import DualArmPegInHoleEnv

    env = DualArmPegInHoleEnv(horizon=20)
    obs, _ = env.reset(seed=3)
    for run in kids:
        rid = run.info.run_id
        assert run.info.status == "FINISHED"
        for key in PER_EPOCH:  # under their MLflow names (metrics.csv keeps its own)
            key = tracking.MLFLOW_NAMES.get(key, key)
            assert [s for s, _ in history(tmp, rid, key)] == [40, 80], key
        for key in (tracking.SUCCESS, tracking.RETURN):
            assert [s for s, _ in history(tmp, rid, key)] == [80], key  # training ends with one
        assert run.data.params["train.epochs"] == "2" and run.data.params["env.horizon"] == "20"
        assert run.data.params["policy.name"] == run.data.tags["policy"]
        assert run.data.tags["seed"] == "0" and "cnfctl train" in run.data.tags["cnfctl.command"]
        assert "torch=" in run.data.tags["cnfctl.versions"] and run.data.tags["cnfctl.git_commit"]
        arts = {a.path for a in client(tmp).list_artifacts(rid)}
        assert {
            "config.yaml",
            "command.txt",
            "metrics.csv",
            "final.json",
            "model.zip",
            "checkpoints",
        } <= arts
        folder = Path(run.data.tags["cnfctl.run_dir"])
        assert folder.parent == tmp / "runs" / "train" / "train"
        final = json.loads((folder / "final.json").read_text())
        assert final["env_steps"] == 80 and final["policy"] == run.data.tags["policy"]
        # the precise final evaluation on the held-out starts, with its Wilson interval
        assert final["heldout_episodes"] == 2 and final["heldout_success_rate"] in (0.0, 0.5, 1.0)
        lo, hi = final["heldout_ci95"]
        assert 0.0 <= lo <= final["heldout_success_rate"] <= hi <= 1.0
        assert [s for s, _ in history(tmp, rid, tracking.HELDOUT)] == [80]
        # the final evaluation is reproduced by model.zip on the same starts (2 episodes)
        from cnfctl.learners.ppo.ppo import evaluate

        again = evaluate(PPO.load(folder / "model.zip", device="cpu"), [env], 2, 1_000_000)
        assert final["eval_success_rate"] == again["eval_success_rate"] in (0.0, 0.5, 1.0)
        assert final["eval_return"] == pytest.approx(again["eval_return"], rel=1e-6)
        assert (folder / "checkpoints" / "epoch_0002" / "model.zip").is_file()
        assert len(deterministic_rows(folder)) == 2
        model = PPO.load(folder / "model.zip", device="cpu")
        action, _ = model.predict(obs, deterministic=True)
        assert action.shape == (6,) and abs(action).max() <= 10.0
        downloaded = client(tmp).download_artifacts(rid, "model.zip", str(tmp))
        again, _ = PPO.load(downloaded, device="cpu").predict(obs, deterministic=True)
        assert (again == action).all()
    assert "policy" in proc.stdout and "FINISHED" in proc.stdout  # the summary table


def test_serial_and_local_launchers_give_the_same_four_runs(tmp):
    sweep = ["seed=0..1", "policy=cnf_n,cnf_ti", "train.epochs=1", *TINY]
    serial = cnfctl(tmp, *sweep)
    assert serial.returncode == 0, serial.stderr
    local = cnfctl(tmp, *sweep, "launcher=local", "launcher.jobs=2")
    assert local.returncode == 0, local.stderr

    def runs_of(proc):
        kids = children(tmp, parent_id(proc))
        assert len(kids) == 4 and all(r.info.status == "FINISHED" for r in kids)
        out = {}
        for r in kids:
            params = {
                k: v
                for k, v in r.data.params.items()
                if not k.startswith("launcher.") and k != "group.launcher"
            }
            metrics = {k: v for k, v in r.data.metrics.items() if k not in TIMING}
            out[(r.data.tags["policy"], r.data.tags["seed"])] = (params, metrics)
        return out

    a, b = runs_of(serial), runs_of(local)
    assert (
        sorted(a) == sorted(b) == sorted((p, str(s)) for s in range(2) for p in ("cnf_n", "cnf_ti"))
    )
    for key in a:
        assert a[key] == b[key], key  # same params, same first-epoch metrics (determinism)
    assert len({json.dumps(m, sort_keys=True) for _, m in a.values()}) == 4  # seeds/policies differ


def test_slurm_launcher_runs_through_submitits_local_executor(tmp):
    proc = cnfctl(
        tmp, "seed=0..1", "train.epochs=1", *TINY, "launcher=slurm", "launcher.cluster=local"
    )
    assert proc.returncode == 0, proc.stderr
    kids = children(tmp, parent_id(proc))
    assert len(kids) == 2 and all(r.info.status == "FINISHED" for r in kids)
    assert all(tracking.SUCCESS in r.data.metrics for r in kids)
    logs = list((tmp / "runs" / "submitit").rglob("*_log.out"))
    assert len(logs) == 2  # the jobs ran as submitit jobs (one log each)


#: The budget of the interrupted runs: 8 epochs of 2 x 40 steps (slower epochs than TINY's: time
#: to interrupt), a checkpoint every epoch.
INTERRUPTED = ["train.epochs=8", "train.checkpoint_every=1", "train.eval_every=2", *TINY]
INTERRUPTED[INTERRUPTED.index("env.horizon=20")] = "env.horizon=40"


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory, template_db: Path) -> list[dict]:
    """The deterministic rows of the uninterrupted run of :data:`INTERRUPTED` (seed 1) through
    the CLI, which each interrupted and resumed run must equal."""
    ref_tmp = shared_store(tmp_path_factory, template_db, "uninterrupted")
    ref = cnfctl(ref_tmp, "seed=1", *INTERRUPTED, "experiment=reference")
    assert ref.returncode == 0, ref.stderr
    (ref_run,) = children(ref_tmp, parent_id(ref))
    return deterministic_rows(Path(ref_run.data.tags["cnfctl.run_dir"]))


@pytest.mark.xdist_group("uninterrupted")  # one worker: the reference run is trained once
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_interrupted_run_resumes_to_exactly_the_configured_budget(tmp, uninterrupted, sig):
    budget, ref_rows = INTERRUPTED, uninterrupted
    proc = subprocess.Popen(
        [CNFCTL, "train", "seed=1", *budget],
        cwd=tmp,
        env=cli_env(tmp),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    first = _wait_for("runs/train/train/*/checkpoints/epoch_0001/state.json", tmp, proc)
    os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=60)
    run_id = first.parents[2].name
    folder = first.parents[2]
    assert not (folder / "final.json").exists(), "the run finished before it was interrupted"
    status = client(tmp).get_run(run_id).info.status
    if sig == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL and status == "RUNNING"
    else:
        assert proc.returncode == 128 + signal.SIGTERM, err
        assert status == "KILLED" and "Traceback" not in err
        logged = [s for s, _ in history(tmp, run_id, "epoch")]
        from cnfctl.runs import last_checkpoint

        done = int(last_checkpoint(folder / "checkpoints").name.split("_")[1])
        assert logged == [80 * e for e in range(1, done + 1)]  # flushed up to its checkpoint

    if sig == signal.SIGKILL:  # as if started by an older cnfctl: keys added since are missing
        import yaml

        saved = yaml.safe_load((folder / "config.yaml").read_text())
        for key in ("sde_features", "sde_feature_scale", "sde_white_std", "policy_warmup_epochs"):
            del saved["algo"][key]
        (folder / "config.yaml").write_text(yaml.safe_dump(saved))
    res = cnfctl(tmp, "--resume", run_id)
    assert res.returncode == 0, res.stderr
    run = client(tmp).get_run(run_id)
    assert run.info.status == "FINISHED"
    steps = [s for s, _ in history(tmp, run_id, "epoch")]
    assert steps == [80 * e for e in range(1, 9)]  # every epoch once, 8 x 2 x 40 env steps
    assert json.loads((folder / "final.json").read_text())["env_steps"] == 640
    assert deterministic_rows(folder) == ref_rows  # as if it had never been interrupted
    assert [v for _, v in history(tmp, run_id, tracking.TRAIN_RETURN)] == [
        r["return_mean"] for r in ref_rows
    ]
    parent = client(tmp).get_run(run.data.tags["mlflow.parentRunId"])
    assert parent.info.status == "FINISHED"
    assert "# resumed: cnfctl train --resume" in (folder / "command.txt").read_text()


@pytest.mark.slow
def test_ctrl_c_stops_a_parallel_sweep_cleanly_and_the_sweep_resumes(tmp):
    """SIGINT to the launcher process only: it tells its workers to stop; running runs
    checkpoint and end KILLED, the run that never started ends KILLED, nothing stays RUNNING.
    `--resume PARENT` then completes every run of the sweep."""
    proc = subprocess.Popen(
        [
            CNFCTL,
            "train",
            "seed=0..2",
            "train.epochs=30",
            "train.checkpoint_every=1",
            *TINY,
            "launcher=local",
            "launcher.jobs=2",
        ],
        cwd=tmp,
        env=cli_env(tmp),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    _wait_for("runs/train/train/*/checkpoints/epoch_0001/state.json", tmp, proc)
    os.kill(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    kids = children(tmp, parent_id(subprocess.CompletedProcess([], 0, out, err)))
    assert len(kids) == 3 and {r.info.status for r in kids} == {"KILLED"}
    started = [r for r in kids if "cnfctl.pid" in r.data.tags]
    assert len(started) == 2  # two workers were busy, the third run never started
    logged = []
    for run in started:  # each stopped at an epoch boundary, checkpointed what it had done
        folder = Path(run.data.tags["cnfctl.run_dir"])
        epochs = [s for s, _ in history(tmp, run.info.run_id, "epoch")]
        assert epochs == [40 * e for e in range(1, len(epochs) + 1)]
        if epochs:
            assert (folder / "checkpoints" / f"epoch_{len(epochs):04d}" / "state.json").is_file()
        logged.append(len(epochs))
    assert max(logged) >= 1
    parent_run = kids[0].data.tags["mlflow.parentRunId"]
    assert client(tmp).get_run(parent_run).info.status == "KILLED"

    res = cnfctl(tmp, "--resume", parent_run, "launcher=local", "launcher.jobs=2")
    assert res.returncode == 0, res.stderr
    assert client(tmp).get_run(parent_run).info.status == "FINISHED"
    for run in children(tmp, parent_run):
        assert run.info.status == "FINISHED"
        assert [s for s, _ in history(tmp, run.info.run_id, "epoch")] == [
            40 * e for e in range(1, 31)
        ]


def _no_runs(tmp: Path) -> bool:
    db = tmp / "mlflow.db"
    if not db.exists():
        return True
    with sqlite3.connect(db) as con:
        return con.execute("select count(*) from runs").fetchone()[0] == 0


@pytest.mark.parametrize(
    "args,needle",
    [
        (["policy=cnf_tii"], "did you mean 'cnf_ti'? (choose from: cnf_n, cnf_ti, nn)"),
        (["seed=9..0"], "is empty"),
        (["seed=a..b"], "needs integers"),
        (["train.epoch=3"], "unknown config key 'train.epoch'"),
        (["train.epochs=0"], "train.epochs=0 must be a positive integer"),
        (["train.episodes_per_epoch=-2"], "train.episodes_per_epoch=-2"),
        (["train.n_envs=0"], "train.n_envs=0"),
        (["env.horizon=0"], "env.horizon=0"),
        (["launcher=local", "launcher.jobs=0"], "launcher.jobs=0 must be a positive integer"),
        (["train.workers=0"], "train.workers=0 must be a positive integer or auto"),
        (["train.workers=many"], "train.workers='many' must be a positive integer or auto"),
        (["env.offset=5"], "offset=5 m is unreachable"),  # found by the env itself
        (["exploration=gain"], "unknown exploration 'gain'"),
        (["policy=nn", "exploration=gains"], "algo.sde_features='relative' needs a CNF policy"),
        (["algo.sde_white_std=-1"], "algo.sde_white_std=-1.0 must be a force std >= 0"),
        (["algo.sde_features=relative"], "they need algo.use_sde=true"),
        (["algo.policy_warmup_epochs=1.5"], "algo.policy_warmup_epochs=1.5 must be an integer"),
        (["tracking.uri=http://127.0.0.1:9"], "tracking URI 'http://127.0.0.1:9' is unreachable"),
        (["--resume", "0123456789abcdef"], "no run '0123456789abcdef'"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_leaves_no_run(tmp, args, needle):
    proc = cnfctl(tmp, *args) if args[0] == "--resume" else cnfctl(tmp, *TINY, *args)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], proc.stderr
    assert _no_runs(tmp)
    assert not (tmp / "runs" / "train").exists()
