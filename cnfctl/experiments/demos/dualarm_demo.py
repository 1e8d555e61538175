"""`cnfctl demo dualarm`: rollouts of a hand-written controller on the dual-arm task.

The environment is docs/environment.md; the controllers (:mod:`cnfctl.envs.scripted`) are its
two-phase scripted inserter and linear consensus. :func:`run_demo` takes the composed
``conf/dualarm.yaml`` (with its ``env`` group) and writes into one output folder (default
``runs/demo/dualarm-<demo_controller>-<timestamp>/``):

- ``dualarm.gif``: the first episode, one frame every ``gif_every`` steps (TinyRenderer camera);
- ``distances.csv``: one row per episode and step (``episode, seed, step, time_s, distance,
  reward, is_success, p_s_x .. p_p_z``; step 0 is the start state);
- ``config.yaml``: the resolved config.

Files are written into a temporary folder that is renamed at the end, so an interrupted demo
leaves no half-written folder. With ``mlflow=true`` the run is also tracked (params,
``success_rate``, ``mean_final_distance``, the files as artifacts).

>>> from cnfctl.config import compose
>>> import tempfile
>>> out = f"out={tempfile.gettempdir()}/cnfctl-doc/demo"
>>> cfg = compose("dualarm", ["env.horizon=20", "gif_every=10", out])
>>> result = run_demo(cfg)                                       # doctest: +SKIP
>>> result.gif.name, result.episodes                             # doctest: +SKIP
('dualarm.gif', 1)
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from cnfctl import runs, tracking
from cnfctl.config import to_flat_dict
from cnfctl.envs.factory import make_env
from cnfctl.envs.scripted import LinearConsensus, ScriptedInserter
from cnfctl.outputs import atomic_folder, check_output, default_out, write_gif
from cnfctl.schema import as_dict, command_config
from cnfctl.schema.commands import DualArmDemoConfig


@dataclass
class DualArmDemoResult:
    """What :func:`run_demo` wrote and measured."""

    out: Path
    gif: Path
    distances: Path
    episodes: int
    successes: int
    final_distances: list[float] = field(default_factory=list)
    run_id: str | None = None


def _controller(cfg: DualArmDemoConfig, time_step: float, force_limit: float) -> Any:
    if cfg.demo_controller == "linear":
        return LinearConsensus(k=cfg.linear["k"], c=cfg.linear["c"], force_limit=force_limit)
    return ScriptedInserter(**cfg.scripted, time_step=time_step, force_limit=force_limit)


def run_demo(cfg: DualArmDemoConfig | DictConfig) -> DualArmDemoResult:
    """Run ``cfg.episodes`` episodes of ``cfg.demo_controller``; write GIF, distances and config.

    Episode ``i`` uses seed ``cfg.seed + i``; the GIF shows episode 0. ``cfg``: the typed config
    (:class:`~cnfctl.schema.commands.DualArmDemoConfig`, which checks each key), or the composed
    one, typed here.
    """
    cfg = cfg if isinstance(cfg, DualArmDemoConfig) else command_config(cfg)
    name = f"dualarm-{cfg.demo_controller}-"
    out = Path(cfg.out) if cfg.out else default_out(Path("runs/demo"), name)
    check_output(out, "--out")
    env = make_env(cfg.env, render=True)
    try:
        controller = _controller(cfg, env.time_step, env.force_limit)
        rows, frames, finals, successes = [], [], [], 0
        for episode in range(cfg.episodes):
            seed = cfg.seed + episode
            obs, info = env.reset(seed=seed)
            controller.reset()
            rows.append(_row(episode, seed, 0, env.time_step, obs, info, 0.0))
            if episode == 0:
                frames.append(env.render())
            step, done = 0, False
            while not done:
                obs, reward, terminated, truncated, info = env.step(controller(obs))
                step += 1
                done = terminated or truncated
                rows.append(_row(episode, seed, step, env.time_step, obs, info, reward))
                if episode == 0 and (step % cfg.gif_every == 0 or done):
                    frames.append(env.render())
            finals.append(float(info["distance"]))
            successes += bool(info["is_success"])
    finally:
        env.close()

    with atomic_folder(out) as tmp:
        write_gif(tmp / "dualarm.gif", frames, cfg.gif_fps)
        with (tmp / "distances.csv").open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        OmegaConf.save(OmegaConf.create(as_dict(cfg)), tmp / runs.CONFIG)
    result = DualArmDemoResult(
        out, out / "dualarm.gif", out / "distances.csv", cfg.episodes, successes, finals
    )
    if cfg.mlflow:
        result.run_id = _log(cfg, result)
    return result


def _row(
    episode: int,
    seed: int,
    step: int,
    dt: float,
    obs: np.ndarray,
    info: dict[str, Any],
    reward: float,
) -> dict[str, Any]:
    row: dict[str, Any] = {
        "episode": episode,
        "seed": seed,
        "step": step,
        "time_s": round(step * dt, 6),
        "distance": float(info["distance"]),
        "reward": float(reward),
        "is_success": bool(info["is_success"]),
    }
    for name, offset in (("p_s", 0), ("p_p", 6)):
        for k, axis in enumerate("xyz"):
            row[f"{name}_{axis}"] = float(obs[offset + k])
    return row


def _log(cfg: DualArmDemoConfig, result: DualArmDemoResult) -> str:
    """The demo as a tracked run: the config as params, success rate, distances, the files."""
    tracking.configure(cfg.tracking.uri, cfg.tracking.artifact_root)
    params = {k: v for k, v in to_flat_dict(as_dict(cfg)).items() if not k.startswith("tracking.")}
    tags = tracking.provenance_tags(runs.command_line(), "cnfctl demo dualarm")
    metrics = {
        "success_rate": result.successes / result.episodes,
        "mean_final_distance": float(np.mean(result.final_distances)),
    }
    with tracking.started_run(cfg.experiment, result.out.name, tags, params) as run_id:
        tracking.log_metrics(run_id, metrics)
        tracking.log_artifact(run_id, result.out)
    return run_id
