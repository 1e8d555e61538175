"""What an epoch of training is: its size in env steps and the seeds of its episodes.

One epoch holds ``train.episodes_per_epoch`` whole episodes of ``env.horizon`` steps, whatever
the learner (PPO: one rollout and update; ARS: whole updates). The environments are reset at the
start of epoch ``e`` from seeds derived from ``(seed * 1000 + i, e)`` (env ``i``), so an epoch
depends only on the model, the RNG state and its number: a resumed run continues exactly as the
uninterrupted one would.

>>> from cnfctl.config import compose
>>> from cnfctl.schema import parse
>>> steps_per_epoch(parse(compose("train", ["algo=ppo", "env.horizon=250"])))
5000
>>> epoch_seed(0, 1, 3) == epoch_seed(0, 1, 3) != epoch_seed(0, 1, 4)
True
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from cnfctl.schema import TrainConfig, parse

__all__ = ["epoch_seed", "steps_per_epoch"]


def steps_per_epoch(cfg: TrainConfig | Mapping[str, Any]) -> int:
    """Env steps of one epoch: ``train.episodes_per_epoch * env.horizon`` (a config handed as a
    mapping, as the tune's and the benchmarks' still are, is typed first)."""
    t = parse(cfg)
    return t.train.episodes_per_epoch * t.env.horizon


def epoch_seed(seed: int, env_index: int, epoch: int) -> int:
    """Reset seed of env ``env_index`` at the start of ``epoch`` (base seed ``seed*1000 + i``)."""
    return int(np.random.SeedSequence([seed * 1000 + env_index, epoch]).generate_state(1)[0])
