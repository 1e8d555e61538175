"""`cnfctl play`: deterministic rollouts of a trained policy, a GIF, per-episode outcomes.

:func:`play` takes the composed ``conf/play.yaml``: the run (a run folder holding ``model.zip``,
or a run id below ``runs_dir``) is rolled out with mean actions for ``episodes`` episodes from
``reset(seed=seed + i, options={"offset": offset})`` (:func:`cnfctl.learners.heldout.rollout`),
and ``play.gif`` (the first episode), ``episodes.csv`` (the columns of eval-offsets' episodes)
and ``config.yaml`` are written into ``out`` (default ``runs/play/<run id>/<timestamp>/``).
The GIF is rendered at ``env.render_width`` x ``env.render_height`` (640 x 480 by default) by a
camera beside the socket that sees the peg enter the hole, and each frame says the step, the
distance and whether the peg is in (:class:`~cnfctl.experiments.drawing.overlay.Overlay`).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from cnfctl import runs, trust
from cnfctl.envs.factory import make_env
from cnfctl.errors import ConfigError, require
from cnfctl.experiments.drawing.overlay import Overlay
from cnfctl.experiments.evaluation.evaluate import EPISODE_COLUMNS, episode_row, finished_runs
from cnfctl.learners.heldout import rollout
from cnfctl.learners.registry import algo_of, load_policy
from cnfctl.outputs import EPISODES, atomic_folder, check_output, default_out, write_gif
from cnfctl.runs import RunFolder, RunRecord, record_id
from cnfctl.schema import as_dict, command_config
from cnfctl.schema.commands import PlayConfig

#: What play writes into its output folder.
PLAY_FILES = ("play.gif", EPISODES, runs.CONFIG)


@dataclass
class PlayResult:
    """What :func:`play` wrote and measured."""

    gif: Path
    run_id: str
    episodes: list[dict[str, Any]]

    @property
    def final_distances(self) -> list[float]:
        return [e["distance"] for e in self.episodes]

    @property
    def successes(self) -> list[bool]:
        return [e["success"] for e in self.episodes]

    @property
    def returns(self) -> list[float]:
        return [e["return"] for e in self.episodes]


def find_run(ref: str, runs_dir: Path) -> RunRecord:
    """A run folder given as a path (holding ``model.zip``) or a run id below ``runs_dir``
    (:meth:`RunFolder.resolve`)."""
    path = Path(ref)
    if not path.is_dir():
        require(
            not ref.startswith("run="),
            f"'{ref}': give the run as the first argument, without run= (cnfctl play {ref[4:]})",
        )
        require(
            path.exists() or runs_dir.is_dir(),
            f"no run '{ref}': not a folder, and there is no {runs_dir} to look its id up in",
        )
    folder = RunFolder.resolve(ref, runs_dir)
    if folder is not None and path.is_dir():
        require(
            folder.has_model(),
            f"{path} holds no {folder.model.name} (not a finished training run folder)",
        )
    elif folder is None or not (folder.finished() and folder.has_model()):
        finished_runs(runs_dir)  # none at all: says so (run `cnfctl train` first)
        raise ConfigError(
            f"no finished run '{ref}' in {runs_dir} — give a run folder or a run id "
            "(see runs/train/<experiment>/)"
        )
    return folder.record()


def play(cfg: PlayConfig | DictConfig) -> PlayResult:
    """Deterministic rollouts of a trained run; a GIF of the first episode (``cfg.out``). The
    settings (typed and checked by their schema, :class:`~cnfctl.schema.commands.PlayConfig`)
    and the run are checked before torch is imported."""
    cfg = cfg if isinstance(cfg, PlayConfig) else command_config(cfg)
    require(cfg.run is not None, "run=null: name a run folder or a run id (cnfctl play RUN)")
    trust.apply(cfg.trust)
    rec = find_run(str(cfg.run), Path(cfg.runs_dir))
    rid = record_id(rec)
    out = Path(cfg.out) if cfg.out else default_out(Path("runs/play") / rid)
    check_output(out, "--out", PLAY_FILES)  # before any work
    runs.check_zip(rec.folder.model)  # a damaged model: one line, before any work
    import torch

    torch.set_num_threads(cfg.torch_threads)
    model = load_policy(rec.folder.model, algo_of(rec.path))
    env = Overlay(make_env(cfg.env, render=True))
    frames: list[np.ndarray] = []
    episodes = []
    seed, offset = cfg.seed, cfg.offset
    try:
        for i in range(cfg.episodes):
            first = frames if i == 0 else None
            episodes.append(rollout(model, env, seed + i, offset, first, cfg.gif_every))
    finally:
        env.close()
    with atomic_folder(out, replaces=PLAY_FILES) as tmp:
        write_gif(tmp / "play.gif", frames, cfg.gif_fps)
        with (tmp / EPISODES).open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(EPISODE_COLUMNS)
            for i, ep in enumerate(episodes):
                w.writerow(episode_row(rec.policy, rid, 1, offset, i, seed + i, ep))
        OmegaConf.save(OmegaConf.create(as_dict(cfg)), tmp / runs.CONFIG)
    return PlayResult(out / "play.gif", rid, episodes)
