"""`cnfctl tune`: a tiny study through the real entry point (serial, then a rerun with
the local launcher), the tuned config it writes, and search spaces refused before any trial."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest
from conftest import CNFCTL, QUICK_END, run_command

from cnfctl import tracking

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow

CONF = Path(__file__).resolve().parent.parent / "conf"
#: One epoch of 2 episodes x 20 steps per trial: tune.budget = 40 env steps.
TINY = [
    "env.horizon=20",
    "train.episodes_per_epoch=2",
    "train.n_envs=2",
    "train.eval_episodes=2",
    "tune.budget=40",
    *QUICK_END,
]


def tune(tmp: Path, *args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    outputs = [
        f"tracking.uri=sqlite:///{tmp}/mlflow.db",
        f"tracking.artifact_root={tmp}/mlartifacts",
        f"train.out={tmp}/train",
        f"tune.out={tmp}/tune",
        f"tune.write_to={tmp}/tuned/cnf_ti.yaml",
    ]
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return run_command([CNFCTL, "tune", *outputs, *args], tmp, env, timeout)


def trial_runs(tmp: Path) -> tuple[list, set[str]]:
    """The study's MLflow trial runs and the ids of their parents."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{tmp}/mlflow.db")
    exp = client.get_experiment_by_name("tune")
    kids = client.search_runs([exp.experiment_id], "tags.`cnfctl.role` = 'trial'")
    return kids, {r.data.tags["mlflow.parentRunId"] for r in kids}


def test_study_runs_three_trials_then_a_rerun_runs_exactly_one_more(tmp_path, monkeypatch):
    base = [*TINY, "algo.sde_full_std=false"]  # a command-line setting of every trial
    proc = tune(tmp_path, "policy=cnf_ti", "tune.trials=3", *base)
    assert proc.returncode == 0, proc.stderr
    kids, parents = trial_runs(tmp_path)
    assert len(kids) == 3 and len(parents) == 1
    assert all(r.data.tags["tune.state"] == "COMPLETE" for r in kids)
    assert all("algo.learning_rate" in r.data.params for r in kids)
    assert all({tracking.TRAIN_SUCCESS, "objective"} <= set(r.data.metrics) for r in kids)
    summary = (tmp_path / "tune" / "cnf_ti" / "summary.md").read_text()
    assert "Best value" in summary and "## Top 5 trials" in summary
    # fANOVA importances of every searched key (normalized: they sum to 1), and their plot
    import yaml

    space = yaml.safe_load((CONF / "tune" / "cnf_ti.yaml").read_text())["params"]
    section = summary.split("## Parameter importances", 1)[1].splitlines()
    shares = {
        ln.split("`")[1]: float(ln.rsplit(":", 1)[1]) for ln in section if ln.startswith("- `")
    }
    assert set(shares) == set(space) and sum(shares.values()) == pytest.approx(1, abs=0.01)
    png = (tmp_path / "tune" / "cnf_ti" / "importance.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 10_000

    proc = tune(tmp_path, "policy=cnf_ti", "tune.trials=4", *base, "launcher=local")
    assert proc.returncode == 0, proc.stderr
    assert "3/4 trials done" in proc.stderr
    assert proc.stderr.count("trial 3: COMPLETE") == 1 and "trial 4:" not in proc.stderr
    kids, parents = trial_runs(tmp_path)
    assert len(kids) == 4 and parents == {next(iter(parents))}

    # The tuned config composes as `cnfctl train tuned=cnf_ti` would see it.
    import optuna

    conf = tmp_path / "conf"
    shutil.copytree(Path(__file__).resolve().parent.parent / "conf", conf)
    shutil.copy(tmp_path / "tuned" / "cnf_ti.yaml", conf / "tuned" / "cnf_ti.yaml")
    from cnfctl import config

    monkeypatch.setattr(config, "CONF_DIR", conf)
    cfg = config.compose("train", ["policy=nn", "tuned=cnf_ti", "seed=3"])
    study = optuna.load_study(study_name="cnf_ti", storage=f"sqlite:///{tmp_path}/tune/optuna.db")
    best = study.best_trial.params
    assert cfg.policy.name == "nn"  # the command line wins ...
    cfg = config.compose("train", ["tuned=cnf_ti", "seed=3"])
    assert cfg.policy.name == "cnf_ti" and cfg.seed == 3  # ... else the tuned file picks it
    assert cfg.algo.learning_rate == pytest.approx(best["algo.learning_rate"])
    assert cfg.flow.layers == best["flow.layers"]
    assert cfg.controller.damping_kind == best["controller.damping_kind"]
    assert cfg.algo.sde_full_std is False  # the trials' command-line settings are kept too


BAD_SPACES = {
    "unknown key": ("algo.learnin_rate: {low: 1.0e-5, high: 1.0e-3}", "did you mean"),
    "empty choices": ("algo.n_epochs: {choices: []}", "no choices"),
    "empty range": ("algo.clip_range: {low: 0.1, high: 0.1}", "empty range"),
    "low > high": ("algo.clip_range: {low: 0.3, high: 0.1}", "low=0.3 > high=0.1"),
    "log with low 0": ("algo.ent_coef: {low: 0.0, high: 0.1, log: true}", "log-uniform"),
    "the task": ("env.horizon: {low: 10, high: 20, type: int}", "cannot be tuned"),
    "invalid value": ("algo.clip_range: {low: -0.1, high: 0.1}", "must be > 0"),
}


@pytest.mark.parametrize("name", list(BAD_SPACES))
def test_a_bad_search_space_is_refused_in_one_line(tmp_path, name):
    from cnfctl.config import ConfigError
    from cnfctl.experiments.tune.tune import prepare

    line, expected = BAD_SPACES[name]
    path = tmp_path / "space.yaml"
    path.write_text(f"params:\n  {line}\n")
    with pytest.raises(ConfigError, match=expected) as info:
        prepare([f"tune.space={path}"], env_check=False)
    assert "\n" not in str(info.value)


def test_the_cli_refuses_a_bad_space_before_any_trial(tmp_path):
    (tmp_path / "space.yaml").write_text("params:\n  algo.clip_range: {low: 0.3, high: 0.1}\n")
    proc = tune(tmp_path, f"tune.space={tmp_path}/space.yaml", *TINY, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: ") and proc.stderr.count("\n") == 1, proc.stderr
    assert not (tmp_path / "tune").exists() and not (tmp_path / "mlflow.db").exists()


def test_shipped_search_spaces_are_valid_and_tune_composes_like_train():
    from omegaconf import OmegaConf

    from cnfctl.config import CONF_DIR
    from cnfctl.experiments.tune.tune import prepare

    for policy in ("cnf_n", "cnf_ti", "nn"):
        setup = prepare([f"policy={policy}"], env_check=False)
        assert setup.epochs == 20  # 10^5 env steps of 5000 per epoch
        # the job draws a finished run's rollout.gif: a trial draws none unless asked
        assert setup.cfg["train"]["gif"] is False
    groups = [OmegaConf.load(CONF_DIR / f"{n}.yaml").defaults for n in ("train", "tune")]
    # each names its own schema first (train_schema, tune_schema); the groups are the same
    train, tune_ = (
        [d for d in g if "tuned" not in d and not str(d).endswith("_schema")] for g in groups
    )
    assert list(train) == list(tune_)
    assert groups[0][0] == "train_schema" and groups[1][0] == "tune_schema"


def test_trials_left_running_by_a_killed_process_fail_and_do_not_count(tmp_path):
    import optuna
    from optuna.trial import TrialState

    from cnfctl.experiments.tune.tune import counted, recover

    url = f"sqlite:///{tmp_path}/o.db"
    study = optuna.create_study(storage=url, study_name="s")
    study.tell(study.ask(), 1.0)
    study.tell(study.ask(), state=TrialState.PRUNED)
    study.ask().set_user_attr("mlflow_run_id", "abc")  # RUNNING: its process was killed
    assert counted(study) == 2
    assert recover(study, url) == ["abc"] and counted(study) == 2
    assert [t.state for t in study.get_trials()][-1] == TrialState.FAIL
