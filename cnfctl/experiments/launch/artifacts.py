"""What a finished training run shows at a glance: its learning curve and a short rollout GIF.

Into the run folder, and logged to its MLflow run:

- ``learning_curve.png`` (:func:`write_run_artifacts`, in the launching process after each run
  that FINISHED, :func:`cnfctl.experiments.launch.sweep.after_run`): return (top) and success
  rate (bottom) of the training episodes per epoch and of the deterministic evaluations against
  env steps (:func:`cnfctl.experiments.drawing.figures.plot_run`), titled by
  :func:`~cnfctl.experiments.drawing.figures.run_label` and the seed over what else sets the
  run apart;
- ``rollout.gif`` (``train.gif: true``, the default; :func:`rollout_gif`, in the job that trained
  the run, :func:`cnfctl.experiments.launch.job.train_one`): one deterministic episode of the
  final model as the training left it in memory (what ``model.zip`` holds; the zip is not read
  back) from ``reset(seed=train.eval_seed)`` -- the first evaluation episode -- in
  ``train.gif_frames`` frames at the env's render size, each annotated with the step, the
  distance and whether the peg is in (:class:`cnfctl.experiments.drawing.overlay.Overlay`).

Training imports this module: it draws with :mod:`cnfctl.experiments.drawing` and reaches
neither Table I (:mod:`cnfctl.experiments.evaluation`) nor ``cnfctl play`` and the rest of
:mod:`cnfctl.experiments.inspection` (tests/test_structure.py checks it).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from cnfctl import tracking
from cnfctl.envs.factory import make_env
from cnfctl.experiments.drawing.figures import plot_run, run_label
from cnfctl.experiments.drawing.overlay import Overlay
from cnfctl.learners.heldout import rollout
from cnfctl.outputs import write_gif
from cnfctl.runs import RunFolder
from cnfctl.schema import TrainConfig

#: Frame rate of ``rollout.gif`` [frames/s].
GIF_FPS = 4


def distinguishing(run_name: str, cfg: TrainConfig) -> str:
    """The words of a run's MLflow name (:func:`cnfctl.experiments.launch.sweep.run_name`) that the
    figure's title does not already say: the policy, the learner and the seed left out.

    >>> from cnfctl.experiments.launch.naming import example
    >>> distinguishing("cnf_ti ppo s0 train.epochs=3 env.horizon=50", example())
    'train.epochs=3  env.horizon=50'
    """
    known = {cfg.policy.name, cfg.algo.name, f"s{cfg.seed}"}
    return "  ".join(w for w in run_name.split() if w not in known)


def learning_curve(cfg: TrainConfig, folder: Path, run_name: str = "") -> Path:
    """``learning_curve.png`` of the run folder ``folder`` (which holds ``metrics.csv``)."""
    run = RunFolder(folder)
    rec, path = run.record(), run.curve
    plot_run(rec, run_label(cfg), path, distinguishing(run_name, cfg) if run_name else "")
    return path


def rollout_gif(cfg: TrainConfig, model: Any, path: Path) -> Path:
    """``rollout.gif`` at ``path``: ``model``'s first evaluation episode in ``train.gif_frames``
    annotated frames (the start, evenly spaced steps, the end). ``model`` is anything with
    ``predict(obs, deterministic=True)``: the final model in memory, or the same model loaded
    from its ``model.zip`` (the same GIF, byte for byte)."""
    env = Overlay(make_env(cfg.env, render=True))
    every = math.ceil(cfg.env.horizon / max(1, cfg.train.gif_frames - 1))
    frames: list[np.ndarray] = []
    try:
        rollout(model, env, cfg.train.eval_seed, 0.0, frames, every)
    finally:
        env.close()
    return write_gif(path, frames, GIF_FPS)


def write_run_artifacts(cfg: TrainConfig, run_id: str, folder: Path) -> list[Path]:
    """The learning curve of a finished run, written into its folder and logged as an artifact
    of ``run_id``; returns the files written (its ``rollout.gif`` the job has drawn already)."""
    run = tracking.get_run(run_id)
    title = run.info.run_name if run is not None else ""
    written = [learning_curve(cfg, folder, title)]
    for path in written:
        tracking.log_artifact(run_id, path)
    return written
