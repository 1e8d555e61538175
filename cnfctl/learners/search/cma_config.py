"""The configuration of CMA-ES (``algo=cma``, :mod:`cnfctl.learners.search.cma`), checked: its own
``algo.*`` keys, then those it shares with ARS (:func:`cnfctl.learners.search.config.
validate_search`); a one-line :class:`~cnfctl.errors.ConfigError` at the first problem.

Plain Python (no torch, no Stable-Baselines3): the registry
(:data:`cnfctl.learners.registry.ALGOS`) reaches :func:`validate` without importing the learner.
"""

from __future__ import annotations

from cnfctl.errors import require
from cnfctl.learners.base import Config
from cnfctl.learners.search.config import check_own_keys, validate_search

__all__ = ["validate"]


def validate(cfg: Config) -> None:
    """Check ``algo.*`` of a CMA-ES config (one-line ConfigError)."""
    check_own_keys(cfg)
    require(
        isinstance(cfg["algo"]["diagonal"], bool),
        f"algo.diagonal={cfg['algo']['diagonal']!r} must be true/false",
    )
    validate_search(cfg)
