"""`cnfctl report` over run folders: curves, table and export."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import QUICK_END, run_command

from cnfctl.experiments.inspection import report
from cnfctl.runs import load_runs

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")  # SQLAlchemy in mlflow


def fake_run(folder: Path, policy: str, seed: int, success: list[float]) -> None:
    folder.mkdir(parents=True)
    rows = ["epoch,env_steps,return_mean,success_rate"]
    rows += [f"{i + 1},{(i + 1) * 5000},{-40 + 10 * s},{s}" for i, s in enumerate(success)]
    (folder / "metrics.csv").write_text("\n".join(rows) + "\n")
    (folder / "config.yaml").write_text(f"seed: {seed}\n")
    (folder / "command.txt").write_text(f"cnfctl train policy={policy} seed={seed}\n")
    final = {
        "policy": policy,
        "seed": seed,
        "eval_success_rate": success[-1],
        "env_steps": 5000 * len(success),
        "env_steps_per_s": 1000.0,
    }
    (folder / "final.json").write_text(json.dumps(final))


def test_report_exports_and_summarises(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    fake_run(runs / "a", "cnf_ti", 0, [0.0, 0.5, 1.0])
    fake_run(runs / "b", "cnf_ti", 1, [0.0, 0.0, 0.5])
    fake_run(runs / "c", "nn", 0, [0.0, 0.0, 0.0])
    fake_run(runs / "d", "cnf_ti", 2, [0.0, 1.0, 1.0])
    export = tmp_path / "results"
    res = run_command(
        [sys.executable, "-m", "cnfctl.cli", "report", str(runs), "--export", str(export)],
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    assert (export / "cnf_ti" / "seed1" / "metrics.csv").is_file()
    assert (export / "learning_curves.png").stat().st_size > 10_000
    text = (export / "README.md").read_text()
    assert "| cnf_ti | 0 | 0.50 | - | 1.00 |" in text  # late training, best and final eval
    assert "| nn | 0 | 0.00 | - | 0.00 |" in text
    # the four commands: what they share once, what each added
    assert "cnfctl train …" in text and "`policy=nn seed=0`" in text
    assert "cnfctl train policy=nn seed=0\n" not in text
    # per policy: final eval success mean ± std, seeds ≥ 90 %, median steps to 90 % (the
    # fake runs have no evaluations; training: 15000, never, 10000 env steps -> median 15000)
    assert (
        "| cnf_ti | 3 | 0.83 ± 0.24 | 2 | not reached | 1.5e+04 (2 of 3 seeds reach it) |" in text
    )
    assert "| nn | 1 | 0.00 ± 0.00 | 0 | not reached | not reached |" in text
    recs = load_runs(export)
    labels = report.plot_learning_curves(recs, tmp_path / "curves.png")
    # one curve per configuration (the fake folders' config.yaml has no policy: its name)
    assert labels == ["cnf_ti: mean ± 1 std of 3 seeds", "nn: seed 0"]
    assert [(r.policy, r.seed) for r in recs] == [
        ("cnf_ti", 0),
        ("cnf_ti", 1),
        ("cnf_ti", 2),
        ("nn", 0),
    ]
    np.testing.assert_allclose(recs[0].column("success_rate"), [0.0, 0.5, 1.0])


def test_an_exported_config_keeps_what_reproduces_the_run(tmp_path: Path) -> None:
    """export_run drops the machine's keys (tracking store, launcher, run-folder root, progress
    bar) from config.yaml and keeps everything else."""
    fake_run(tmp_path / "run", "cnf_ti", 3, [0.0, 1.0])
    (tmp_path / "run" / "config.yaml").write_text(
        "seed: 3\ntrain: {epochs: 2, out: " + str(tmp_path) + ", progress: true}\n"
        "tracking: {uri: 'sqlite:///" + str(tmp_path) + "/m.db'}\nlauncher: {name: local}\n"
    )
    dest = report.export_run(tmp_path / "run", tmp_path / "results")
    assert dest == tmp_path / "results" / "cnf_ti" / "seed3"
    assert (dest / "config.yaml").read_text() == "seed: 3\ntrain:\n  epochs: 2\n"
    assert (dest / "metrics.csv").read_bytes() == (tmp_path / "run" / "metrics.csv").read_bytes()


def test_report_on_empty_folder_is_one_line_error(tmp_path: Path) -> None:
    res = run_command(
        [sys.executable, "-m", "cnfctl.cli", "report", str(tmp_path)],
        cwd=tmp_path,
    )
    assert res.returncode == 2
    assert res.stderr.strip().startswith("error: no finished training runs")
    assert len(res.stderr.strip().splitlines()) == 1


# ----------------------------------------------------------------------------- from the store


def _cli(cwd: Path, db: Path, *args: str) -> subprocess.CompletedProcess:
    import os

    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{db}", "PYTHONWARNINGS": "ignore"}
    return run_command(
        [sys.executable, "-m", "cnfctl.cli", *args],
        cwd=cwd,
        env=env,
        timeout=240,
    )


#: The tests of the store below: one worker runs them all, so it is trained once (`make test`:
#: --dist loadgroup).
ON_STORE = pytest.mark.xdist_group("report_store")


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One tiny finished training run (cnf_ti) in experiment x of a fresh SQLite store."""
    tmp = tmp_path_factory.mktemp("reportstore")
    db = tmp / "mlflow.db"
    proc = _cli(
        tmp, db, "train", "policy=cnf_ti", "algo=ppo", "train.epochs=1",
        "train.episodes_per_epoch=2", "env.horizon=20", "train.n_envs=1", "train.eval_episodes=2",
        "train.progress=false",
        "experiment=x", *QUICK_END,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    (final,) = list((tmp / "runs/train/x").rglob("final.json"))
    return {"tmp": tmp, "db": db, "run_id": json.loads(final.read_text())["run_id"]}


@ON_STORE
def test_report_from_experiment_finished_runs_only(trained: dict, tmp_path: Path) -> None:
    from mlflow.tracking import MlflowClient

    tmp, db = trained["tmp"], trained["db"]
    res = _cli(tmp, db, "report", "--experiment", "x", "--out", str(tmp_path / "r1"))
    assert res.returncode == 0, res.stderr
    text = (tmp_path / "r1" / "README.md").read_text()
    assert text.startswith("# Training runs: experiment x")
    # named as in the figure; one seed, none above 90 %
    assert "| CNF-TI (PPO) | 0 |" in text and "| CNF-TI (PPO) | 1 | " in text
    assert re.search(r"\| CNF-TI \(PPO\) \| 1 \| \d\.\d\d ± 0\.00 \| 0 \|", text)
    assert (tmp_path / "r1" / "learning_curves.png").stat().st_size > 10_000
    assert "Table I" not in text  # no eval-offsets table in this working directory

    # a RUNNING and a FINISHED child run with fake folders: only the finished one is reported
    client = MlflowClient(tracking_uri=f"sqlite:///{db}")
    exp = client.get_experiment_by_name("x").experiment_id
    for policy, status in (("nn_running", "RUNNING"), ("nn_done", "FINISHED")):
        folder = tmp_path / "fake" / policy
        fake_run(folder, policy, 0, [0.0, 1.0])
        run = client.create_run(exp, tags={"cnfctl.role": "run", "cnfctl.run_dir": str(folder)})
        if status == "FINISHED":
            client.set_terminated(run.info.run_id, status)
    res = _cli(tmp, db, "report", "--experiment", "x", "--out", str(tmp_path / "r2"))
    assert res.returncode == 0, res.stderr
    text = (tmp_path / "r2" / "README.md").read_text()
    assert "| nn_done | 0 |" in text and "| CNF-TI (PPO) | 0 |" in text
    assert "nn_running" not in text


@ON_STORE
@pytest.mark.parametrize("experiment", ["nope", "no-training-runs"])
def test_report_experiment_without_runs_one_line(trained: dict, experiment: str) -> None:
    tmp, db = trained["tmp"], trained["db"]
    if experiment != "nope":  # an experiment that exists but holds no training run
        from mlflow.tracking import MlflowClient

        client = MlflowClient(tracking_uri=f"sqlite:///{db}")
        if client.get_experiment_by_name(experiment) is None:
            exp = client.create_experiment(experiment)
            client.set_terminated(client.create_run(exp).info.run_id, "FINISHED")
    res = _cli(tmp, db, "report", "--experiment", experiment)
    assert res.returncode == 2
    assert res.stderr == (
        f"error: no finished training runs in sqlite:///{db} (experiment {experiment}) — "
        "run `cnfctl train` first\n"
    )


def test_report_empty_store_one_line(tmp_path: Path) -> None:
    db = tmp_path / "empty.db"
    res = _cli(tmp_path, db, "report", "--experiment", "x")
    assert res.returncode == 2
    assert res.stderr.startswith(f"error: no finished training runs in sqlite:///{db} ")
    assert res.stderr.count("\n") == 1
    res = _cli(tmp_path, db, "report", str(tmp_path), "--experiment", "x")
    assert res.returncode == 2 and res.stderr == (
        "error: give a RUNS folder or --experiment NAME, not both\n"
    )


# ----------------------------------------------------------------------------- Table I


TABLE = (
    "# Generalization to untrained start positions (paper Table I)\n\n"
    "| policy | run | direction | 0.05 m |\n| --- | --- | --- | --- |\n"
    "| cnf_ti | {rid} | -z | {cell} |\n"
)


@ON_STORE
def test_report_includes_latest_offsets_table(trained: dict, tmp_path: Path) -> None:
    import os

    db, rid = trained["db"], trained["run_id"]
    base = tmp_path / "runs" / "eval_offsets"
    for name, cell, mtime in (("20260101-000000", "1/5", 2_000_000_000), ("old", "4/5", 1e9)):
        (base / name).mkdir(parents=True)
        (base / name / "table.md").write_text(TABLE.format(rid=rid, cell=cell))
        os.utime(base / name / "table.md", (mtime, mtime))
    res = _cli(tmp_path, db, "report", "--experiment", "x", "--out", "r")
    assert res.returncode == 0, res.stderr
    text = (tmp_path / "r" / "README.md").read_text()
    heading = "## Generalization to untrained offsets (Table I)"
    assert text.count(heading) == 1 and text.index(heading) < text.index("## How this was made")
    section = text[text.index(heading) : text.index("## How this was made")]
    assert f"| cnf_ti | {rid} | -z | 1/5 |" in section  # the newest table, not the old one
    assert "4/5" not in text and "# Generalization to untrained start" not in text
    assert "runs/eval_offsets/20260101-000000/table.md" in section

    other = tmp_path / "mine.md"
    other.write_text(TABLE.format(rid=rid, cell="3/5"))
    res = _cli(tmp_path, db, "report", "--experiment", "x", "--out", "r2", "--offsets-table",
               str(other))  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert f"| cnf_ti | {rid} | -z | 3/5 |" in (tmp_path / "r2" / "README.md").read_text()
    res = _cli(tmp_path, db, "report", "--experiment", "x", "--offsets-table", "missing.md")
    assert res.returncode == 2
    assert res.stderr == "error: --offsets-table missing.md: no such file\n"


def test_report_is_logged_to_mlflow(tmp_path: Path) -> None:
    runs = tmp_path / "runs_in"
    fake_run(runs / "a", "cnf_ti", 0, [0.0, 1.0])
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{tmp_path}/mlflow.db"}
    res = run_command(
        [sys.executable, "-m", "cnfctl.cli", "report", str(runs), "--out", str(tmp_path / "rep")],
        cwd=tmp_path,
        env=env,
    )
    assert res.returncode == 0, res.stderr
    import mlflow

    mlflow.set_tracking_uri(env["MLFLOW_TRACKING_URI"])
    found = mlflow.search_runs(experiment_names=["reports"], output_format="list")
    assert len(found) == 1 and found[0].data.tags["cnfctl.role"] == "report"
    assert found[0].info.run_name == report.report_names(runs)[0]  # the folder's path
    names = {a.path for a in mlflow.MlflowClient().list_artifacts(found[0].info.run_id)}
    assert {"README.md", "learning_curves.png"} <= names


def test_summaries_count_a_final_of_exactly_the_threshold_and_skip_validation_epochs(
    tmp_path: Path,
) -> None:
    """A seed ending at 0.90 counts as >= 90 % (as the study's targets); the late training success
    is over the epochs that trained (``algo.select=best`` ends with validation epochs: no value)."""
    folder = tmp_path / "runs" / "a"
    fake_run(folder, "cnf_ti", 0, [0.2, 0.4, 0.6, 0.9])
    rows = (folder / "metrics.csv").read_text().splitlines()
    rows += ["5,25000,,", "6,30000,,"]  # two validation epochs: no training episodes
    (folder / "metrics.csv").write_text("\n".join(rows) + "\n")
    recs = load_runs(tmp_path / "runs")
    assert "| cnf_ti | 0 | 0.75 | - | 0.90 |" in report.summary_markdown(recs, last=2)
    assert (
        "| cnf_ti | 1 | 0.90 ± 0.00 | 1 | not reached | 2e+04 (1 of 1 seeds reach it) |"
        in report.policy_summary_markdown(recs, threshold=0.9)
    )


def test_report_of_a_results_tree_names_it_and_finds_its_table_i(tmp_path: Path) -> None:
    """`cnfctl report res/runs` beside a study.json: titled as the study's runs, written to
    runs/reports/res-runs, Table I from res/offsets/table.md; the steps to 90 % are the
    deterministic evaluations' (here 2 of 2 seeds reach 0.9 there, never in training)."""
    for seed in (0, 1):
        folder = tmp_path / "res" / "runs" / "cnf_ti_ars" / f"seed{seed}"
        fake_run(folder, "cnf_ti_ars", seed, [0.2, 0.3])
        rows = ["epoch,env_steps,return_mean,success_rate,eval_success_rate"]
        rows += ["1,5000,-40,0.2,", f"2,10000,-39,0.3,{0.9 + 0.05 * seed}"]
        (folder / "metrics.csv").write_text("\n".join(rows) + "\n")
        (folder / "config.yaml").write_text(
            f"seed: {seed}\npolicy: {{name: cnf_ti, kind: cnf_ti}}\nalgo: {{name: ars}}\n"
            "flow: {layers: 2, axis_scale: false}\n"
        )
    (tmp_path / "res" / "study.json").write_text("{}")
    (tmp_path / "res" / "offsets").mkdir()
    table = TABLE.format(rid="abc", cell="4/5").replace("| cnf_ti |", "| cnf_ti_ars |")
    (tmp_path / "res" / "offsets" / "table.md").write_text(table)
    res = run_command(
        [sys.executable, "-m", "cnfctl.cli", "report", "res/runs", "--no-mlflow"],
        cwd=tmp_path,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    text = (tmp_path / "runs" / "reports" / "res-runs" / "README.md").read_text()
    assert text.startswith("# The study's training runs (res/runs)\n")
    assert "| CNF-TI (ARS) | 0 |" in text  # reader names, as the figure's legend
    assert "| abc | -z | 4/5 |" in text and "From `res/offsets/table.md`" in text
    assert "Policies: `cnf_ti_ars` = CNF-TI (ARS)." in text  # Table I's names explained
    assert "first evaluation ≥ 90%" in text and "| 1e+04 (2 of 2 seeds reach it) |" in text
