"""The configuration parameter-space searches share (ARS, CMA-ES), checked: ``algo.n_delta``,
``episodes_per_direction``, ``starts``, ``select``, ``search``, observation statistics, and whole
updates per epoch (one-line :class:`~cnfctl.errors.ConfigError` at the first problem).

Plain Python (no torch, no Stable-Baselines3), so a bad setting is refused before the searches'
modules are imported; :mod:`cnfctl.learners.search.loop` and :mod:`cnfctl.learners.policies.means`
take the values from here. The learners' own keys: :mod:`cnfctl.learners.search.ars_config`,
:mod:`cnfctl.learners.search.cma_config`.

>>> episodes_per_update({"algo": {"n_delta": 8, "episodes_per_direction": 1}})
16
"""

from __future__ import annotations

from cnfctl.config import load_defaults
from cnfctl.errors import is_int, is_number, require, require_choice
from cnfctl.learners.base import Config
from cnfctl.learners.policies.config import check_search_scale

__all__ = [
    "SEARCHES",
    "SELECTIONS",
    "STARTS",
    "VALIDATION_STARTS",
    "check_own_keys",
    "episodes_per_update",
    "updates_per_epoch",
    "validate_search",
    "validation_epochs",
]

#: ``algo.starts`` values: each direction's + and − candidate from one start state of its own
#: (``paired``; ``stratified``: those starts cover the cells of the start square,
#: :mod:`cnfctl.learners.search.strata`), or every candidate of an update from the same start states
#: (``shared``).
STARTS = ("paired", "shared", "stratified")
#: ``algo.validation_starts``: ``VALIDATION_SEED + j`` (:mod:`cnfctl.learners.search.loop`),
#: stratified over the start square, or half of them from the widest lateral gaps
#: (:mod:`cnfctl.learners.search.strata`).
VALIDATION_STARTS = ("uniform", "stratified", "wide")
#: ``algo.select`` values: report the final parameters, or the best on validation starts.
SELECTIONS = ("last", "best")
#: ``algo.search`` values: every parameter of the mean, only the flow's output layers, or every
#: parameter but the per-axis scale (:class:`cnfctl.learners.policies.means.MeanPolicy`).
SEARCHES = ("all", "heads", "couplings")


def episodes_per_update(cfg: Config) -> int:
    """``2 n_delta × episodes_per_direction``: the episodes of one ARS update."""
    a = cfg["algo"]
    return 2 * int(a["n_delta"]) * int(a["episodes_per_direction"])


def updates_per_epoch(cfg: Config) -> int:
    """ARS updates in one training epoch of ``train.episodes_per_epoch`` episodes."""
    return int(cfg["train"]["episodes_per_epoch"]) // episodes_per_update(cfg)


def validation_epochs(cfg: Config) -> int:
    """The last epochs that validate snapshots (``algo.select_epochs`` with ``select=best``)."""
    a = cfg["algo"]
    return int(a["select_epochs"]) if a["select"] == "best" else 0


def check_own_keys(cfg: Config) -> None:
    """The ``algo`` keys must be those of conf/algo/<algo.name>.yaml (parameter-space search)."""
    name = cfg["algo"]["name"]
    foreign = sorted(set(cfg["algo"]) - set(load_defaults(f"algo/{name}")["algo"]))
    require(
        not foreign,
        f"algo.{foreign[0] if foreign else ''} is not a setting of algo={name} (set by "
        "exploration=gains? it shapes PPO's action noise; parameter-space search explores in "
        "parameter space: use exploration=white)",
    )


def validate_search(cfg: Config) -> None:
    """The keys parameter-space searches share (ARS, CMA-ES): population, starts, selection,
    what is searched, observation statistics, and whole updates per epoch."""
    a = cfg["algo"]
    for key in ("n_delta", "episodes_per_direction"):
        require(is_int(a[key]) and a[key] > 0, f"algo.{key}={a[key]!r} must be a positive integer")
    require(
        is_number(a["delta_std"]) and a["delta_std"] > 0,
        f"algo.delta_std={a['delta_std']!r} must be > 0",
    )
    require_choice("algo.starts", a["starts"], STARTS)
    require_choice("algo.validation_starts", a["validation_starts"], VALIDATION_STARTS)
    require_choice("algo.select", a["select"], SELECTIONS)
    for key in ("select_epochs", "snapshot_every"):
        require(is_int(a[key]) and a[key] > 0, f"algo.{key}={a[key]!r} must be a positive integer")
    epochs, n_val = int(cfg["train"]["epochs"]), validation_epochs(cfg)
    require(
        n_val == 0 or n_val * int(a["snapshot_every"]) <= epochs - n_val,
        f"algo.select_epochs={a['select_epochs']} snapshots every algo.snapshot_every="
        f"{a['snapshot_every']} epochs do not fit in the {epochs - n_val} training epochs of "
        f"train.epochs={epochs}",
    )
    require_choice("algo.search", a["search"], SEARCHES)
    check_search_scale(cfg, a["search"])
    require(
        isinstance(a["normalize_observations"], bool),
        f"algo.normalize_observations={a['normalize_observations']!r} must be true/false",
    )
    require(
        not a["normalize_observations"] or cfg["policy"]["kind"] == "mlp",
        "algo.normalize_observations=true needs policy=nn: the CNF controllers act on the "
        "physical positions and velocities",
    )
    per_epoch, per_update = int(cfg["train"]["episodes_per_epoch"]), episodes_per_update(cfg)
    require(
        per_epoch % per_update == 0,
        f"algo.n_delta={a['n_delta']} x algo.episodes_per_direction={a['episodes_per_direction']}"
        f" gives {per_update} episodes per update (+ and - of each direction), which must divide "
        f"train.episodes_per_epoch={per_epoch} (every epoch holds whole updates)",
    )
