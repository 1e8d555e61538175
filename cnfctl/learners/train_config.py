"""A resolved training config, checked before any run exists: :func:`validate` (one-line
:class:`~cnfctl.errors.ConfigError` at the first problem).

Each group is checked by its owner, in this order: ``seed``, ``experiment`` and ``train.*`` here
(the held-out keys by :mod:`cnfctl.learners.heldout`), ``env.*`` by the environment
(:func:`cnfctl.envs.factory.validate`), ``policy.*``, ``flow.*`` and ``controller.*`` by
:mod:`cnfctl.learners.policies.config`, ``algo.*`` by the config module of the learner of
``algo.name`` (:func:`cnfctl.learners.registry.validate`). None of them imports torch or
Stable-Baselines3, so a bad input is refused in the time it takes to compose the config; the
training loop (:mod:`cnfctl.learners.loop`) imports them only when a run is built.
"""

from __future__ import annotations

from typing import Any

from cnfctl.envs import factory
from cnfctl.errors import is_int, is_number, require
from cnfctl.learners import heldout, registry
from cnfctl.learners.base import Config
from cnfctl.learners.policies import config as policy_config

__all__ = ["POSITIVE_TRAIN_KEYS", "heldout_train", "validate"]

#: Largest seed numpy's and torch's global seeding take (2**32 - 1).
MAX_SEED = 2**32 - 1
#: Most env steps one epoch may collect (PPO's rollout buffer holds them all).
MAX_EPOCH_STEPS = 10_000_000

#: ``train.*`` keys that must be positive integers.
POSITIVE_TRAIN_KEYS = (
    "epochs",
    "episodes_per_epoch",
    "checkpoint_every",
    "eval_every",
    "eval_episodes",
    "torch_threads",
    "gif_frames",
)


def validate(cfg: Config) -> None:
    """Check a resolved training config; a one-line ConfigError at the first problem (the
    groups in the order of the module doc)."""
    seed = cfg["seed"]
    require(
        is_int(seed) and 0 <= seed <= MAX_SEED,
        f"seed={seed!r} must be an integer in [0, {MAX_SEED}] (numpy's and torch's seed range; "
        "sweep: seed=0..9)",
    )
    exp = cfg["experiment"]
    require(
        isinstance(exp, str) and exp.strip() != "",
        f"experiment={exp!r} must be a name (the MLflow experiment; run folders go to "
        "<train.out>/<experiment>/), e.g. experiment=train",
    )
    t = cfg["train"]
    for key in POSITIVE_TRAIN_KEYS:
        require(is_int(t[key]) and t[key] > 0, f"train.{key}={t[key]!r} must be a positive integer")
    require(
        is_int(t["eval_seed"]) and t["eval_seed"] >= 0,
        f"train.eval_seed={t['eval_seed']!r} must be a non-negative integer",
    )
    require(isinstance(t["gif"], bool), f"train.gif={t['gif']!r} must be true or false")
    workers = t.get("workers", 1)
    require(
        workers == "auto" or (is_int(workers) and workers > 0),
        f"train.workers={workers!r} must be a positive integer or auto (processes that step "
        "the run's envs)",
    )
    timeout = cfg.get("tracking", {}).get("timeout")
    require(
        timeout is None or (is_number(timeout) and timeout > 0),
        f"tracking.timeout={timeout!r} must be a positive number of seconds",
    )
    heldout.validate_heldout(heldout_train(t))
    factory.validate(cfg["env"])
    steps = t["episodes_per_epoch"] * cfg["env"]["horizon"]
    require(
        steps <= MAX_EPOCH_STEPS,
        f"train.episodes_per_epoch={t['episodes_per_epoch']} x env.horizon={cfg['env']['horizon']}"
        f" = {steps:,} env steps per epoch; at most {MAX_EPOCH_STEPS:,} (the rollout buffer "
        "must fit in memory)",
    )
    policy_config.validate(cfg)
    registry.validate(cfg)


def heldout_train(train: dict[str, Any]) -> dict[str, Any]:
    """``train`` with the ``heldout_*`` keys of ``conf/train/default.yaml`` where it has none
    (a run configured before they existed)."""
    from omegaconf import OmegaConf

    from cnfctl.config import CONF_DIR

    defaults = OmegaConf.load(CONF_DIR / "train" / "default.yaml")
    return {**{k: defaults[k] for k in ("heldout_episodes", "heldout_seed")}, **train}
