"""Every registered learner's model, through the real entry point: a tiny `cnfctl train` run of
each (its folder holds model.zip, learning_curve.png and rollout.gif; the session's learner
runs, tests/conftest.py, which tests/test_verify.py verifies too), played by `cnfctl play` and
evaluated by `cnfctl eval-offsets` (docs/learning.md, "Adding a learner")."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path
from typing import Any

import pytest
from conftest import LEARNER_RUNS, run_cli

from cnfctl.learners import registry

# the runs are shared with tests/test_verify.py: one worker trains them once
pytestmark = pytest.mark.xdist_group("learner_runs")


def cnfctl(tmp: Path, *args: str) -> subprocess.CompletedProcess:
    return run_cli(tmp, *args, timeout=600)


def test_every_registered_learner_is_played_here() -> None:
    assert set(LEARNER_RUNS) == set(registry.ALGOS)


def test_every_registered_learner_has_a_settings_schema() -> None:
    """registry.ALGOS is the one list of learners; the typed config has the schema of each
    one's ``algo.*`` (cnfctl/schema/learners.py), and of no other."""
    from cnfctl.schema import ALGO_SCHEMAS

    assert set(ALGO_SCHEMAS) == set(registry.ALGOS)


@pytest.mark.parametrize("name", sorted(registry.ALGOS))
def test_a_model_of_every_learner_plays_and_is_evaluated(
    tmp: Path, learner_runs: tuple[Path, dict[str, Path]], name: str
) -> None:
    root, folders = learner_runs  # trained by `cnfctl train` (tests/conftest.py)
    folder = folders[name]
    assert json.loads((folder / "final.json").read_text())["algo"] == name
    for artifact in ("model.zip", "learning_curve.png", "rollout.gif"):
        assert (folder / artifact).stat().st_size > 0, artifact

    played = cnfctl(tmp, "play", str(folder), "episodes=1", "env.horizon=20", "out=played")
    assert played.returncode == 0, played.stderr
    with (tmp / "played" / "episodes.csv").open() as f:
        (episode,) = list(csv.DictReader(f))
    assert float(episode["final_distance"]) > 0 and episode["is_success"] in ("True", "False")

    table = cnfctl(
        tmp,
        "eval-offsets",
        f"runs_dir={root}/runs/train",
        f"runs={folder.name}",
        "offsets=[0.05]",
        "directions=[1]",
        "trials=1",
        "env.horizon=20",
        "out=table",
    )
    assert table.returncode == 0, table.stderr
    with (tmp / "table" / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1 and rows[0]["is_success"] in ("True", "False")
    assert float(rows[0]["final_distance"]) > 0 and float(rows[0]["start_dz_peg"]) > 0.04


@pytest.mark.parametrize("name", sorted(registry.ALGOS))
def test_the_rollout_gif_from_memory_is_that_of_the_saved_model(
    tmp: Path, learner_runs: tuple[Path, dict[str, Path]], name: str
) -> None:
    """The job draws rollout.gif from the final model in memory
    (cnfctl/experiments/launch/artifacts.py); drawn again from the model.zip it saved, with the
    same seed, it is the same GIF, byte for byte."""
    import torch

    from cnfctl.experiments.launch.artifacts import rollout_gif
    from cnfctl.runs import RunFolder
    from cnfctl.schema import parse

    run = RunFolder(learner_runs[1][name])
    cfg = parse(run.read_config())
    threads = torch.get_num_threads()
    torch.set_num_threads(int(cfg["train"]["torch_threads"]))  # as in the job
    try:
        again = rollout_gif(cfg, registry.load_policy(run.model, name, cfg), tmp / "again.gif")
    finally:
        torch.set_num_threads(threads)
    assert again.read_bytes() == run.gif.read_bytes()


def _one_gif_job(tmp: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Any, Any]:
    """One tiny training job with ``train.gif=true`` created in a store under ``tmp``, and a
    client of that store."""
    from conftest import TINY
    from mlflow.tracking import MlflowClient

    from cnfctl import tracking
    from cnfctl.experiments.launch.sweep import create_runs, prepare

    monkeypatch.chdir(tmp)
    points = prepare(["train.epochs=1", *TINY, "train.gif=true", "train.gif_frames=3"])
    cfg = points[0][1]
    cfg["tracking"]["uri"] = f"sqlite:///{tmp}/mlflow.db"
    tracking.configure(cfg["tracking"]["uri"])
    _, (job,) = create_runs(points, [], "test")
    return job, MlflowClient(cfg["tracking"]["uri"])


def test_the_rollout_gif_is_drawn_without_reading_the_model_back(tmp, monkeypatch) -> None:
    """A finished run's rollout.gif comes from the model the loop hands over in memory
    (cnfctl/learners/events.py, ``Finished.model``): with every way of loading a model.zip
    broken, the job still draws and logs it."""
    from cnfctl.experiments.launch.job import train_one
    from cnfctl.runs import RunFolder

    def no_loading(*args, **kwargs):
        raise AssertionError("a model.zip was read back")

    job, client = _one_gif_job(tmp, monkeypatch)
    monkeypatch.setattr(registry, "load_policy", no_loading)
    monkeypatch.setattr(type(registry.get(job.cfg["algo"]["name"])), "load", no_loading)
    assert train_one(job.cfg, job.run_id).status == "FINISHED"
    run = RunFolder(Path(client.get_run(job.run_id).data.tags["cnfctl.run_dir"]))
    assert run.gif.stat().st_size > 0
    assert run.gif.name in {a.path for a in client.list_artifacts(job.run_id)}


def test_a_rollout_gif_that_cannot_be_drawn_leaves_the_run_finished(tmp, monkeypatch, capsys):
    """The run is trained and saved before its GIF is drawn: a GIF that fails is one warning line
    naming the run, the run stays FINISHED with its model and final.json, and no GIF is logged."""
    from cnfctl.experiments.launch import artifacts
    from cnfctl.experiments.launch.job import train_one
    from cnfctl.runs import RunFolder

    def broken(*args, **kwargs):
        raise OSError("no space left on device")

    job, client = _one_gif_job(tmp, monkeypatch)
    monkeypatch.setattr(artifacts, "rollout_gif", broken)
    assert train_one(job.cfg, job.run_id).status == "FINISHED"
    assert client.get_run(job.run_id).info.status == "FINISHED"
    run = RunFolder(Path(client.get_run(job.run_id).data.tags["cnfctl.run_dir"]))
    assert run.model.exists() and run.final.exists() and not run.gif.exists()
    assert f"warning: run {job.run_id}: rollout.gif not drawn (" in capsys.readouterr().out
    assert run.gif.name not in {a.path for a in client.list_artifacts(job.run_id)}
