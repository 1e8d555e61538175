"""The configuration of ARS (``algo=ars``, :mod:`cnfctl.learners.search.ars`), checked: its own
``algo.*`` keys, then those it shares with CMA-ES (:func:`cnfctl.learners.search.config.
validate_search`); a one-line :class:`~cnfctl.errors.ConfigError` at the first problem.

Plain Python (no torch, no Stable-Baselines3): the registry
(:data:`cnfctl.learners.registry.ALGOS`) reaches :func:`validate` without importing the learner.
"""

from __future__ import annotations

from cnfctl.errors import is_int, is_number, require, require_choice
from cnfctl.learners.base import Config
from cnfctl.learners.search.config import check_own_keys, validate_search

__all__ = ["FITNESS", "validate"]

#: ``algo.fitness``: the update (L1) on the candidates' returns, or on their centered ranks.
FITNESS = ("returns", "rank")


def validate(cfg: Config) -> None:
    """Check ``algo.*`` of an ARS config (one-line :class:`ConfigError` at the first problem)."""
    check_own_keys(cfg)
    a = cfg["algo"]
    require(
        is_int(a["n_top"]) and a["n_top"] > 0,
        f"algo.n_top={a['n_top']!r} must be a positive integer",
    )
    require(
        not is_int(a["n_delta"]) or a["n_top"] <= a["n_delta"],
        f"algo.n_top={a['n_top']} must not exceed algo.n_delta={a['n_delta']}",
    )
    require(
        is_number(a["learning_rate"]) and a["learning_rate"] > 0,
        f"algo.learning_rate={a['learning_rate']!r} must be > 0",
    )
    for key, of in (("lr_final", "learning_rate"), ("delta_std_final", "delta_std")):
        require(
            is_number(a[key]) and 0 < a[key] <= 1,
            f"algo.{key}={a[key]!r} must be a fraction in (0, 1] of algo.{of} (1 = constant)",
        )
    warm = a["warm_start_epochs"]
    require(
        is_int(warm) and warm >= 0,
        f"algo.warm_start_epochs={warm!r} must be an integer >= 0",
    )
    require(
        warm == 0 or (cfg["policy"]["kind"] != "mlp" and cfg["flow"]["axis_scale"]),
        f"algo.warm_start_epochs={warm} searches the flow's per-axis scale first: it needs a CNF "
        "policy with flow.axis_scale=true",
    )
    require(
        warm == 0 or a["search"] != "couplings",
        f"algo.warm_start_epochs={warm} searches the per-axis scale, which algo.search=couplings "
        "keeps fixed: use one of the two",
    )
    require_choice("algo.fitness", a["fitness"], FITNESS)
    validate_search(cfg)
