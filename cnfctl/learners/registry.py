"""The one registry of learners: ``algo.name`` -> its :class:`~cnfctl.learners.base.Learner`.

Training (:mod:`cnfctl.learners.loop`), loading a model (:func:`load_policy`), the figures'
names and the tune's default study names all look the learner up here; nothing else in the
package compares ``algo.name`` to a learner's name (tests/test_structure.py checks it). Adding a
learner is one module, one line of :data:`ALGOS` and one ``conf/algo/<name>.yaml``
(docs/learning.md, "Adding a learner"). A learner's module is imported when it is first used, so
reading the registry costs no SB3 import, and :func:`validate` checks ``algo.*`` through the
learner's torch-free config module (``Entry.config``) without importing the learner at all.

>>> sorted(ALGOS)
['ars', 'cma', 'ppo']
>>> ALGOS["cma"].label, label("ppo"), label("sac")
('CMA-ES', 'PPO', 'sac')
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cnfctl import runs, trust
from cnfctl.config import completed
from cnfctl.errors import ConfigError, first_line, require_choice
from cnfctl.learners.base import Config, Learner, Model

__all__ = [
    "ALGOS",
    "config_beside",
    "DEFAULT",
    "Entry",
    "get",
    "label",
    "load_policy",
    "of",
    "study_prefix",
    "validate",
]


@dataclass(frozen=True)
class Entry:
    """A registered learner: its human name, its module and (lazily) its :class:`Learner`, and
    the module that checks its ``algo.*`` keys."""

    label: str  # in figures and run names: ``CNF-TI (ARS)``
    module: str  # the module whose ``LEARNER`` it is
    prefix: str  # of the tune's default search space and study: ``ars_cnf_ti``
    #: the module whose ``validate(cfg)`` checks ``algo.*`` without importing torch or SB3
    #: (``None``: the learner's own ``validate``, which imports :attr:`module`)
    config: str | None = None

    @property
    def learner(self) -> Learner:
        return importlib.import_module(self.module).LEARNER


#: ``algo.name`` (conf/algo/<name>.yaml) -> its learner.
ALGOS: dict[str, Entry] = {
    "ppo": Entry("PPO", "cnfctl.learners.ppo.ppo", "", "cnfctl.learners.ppo.config"),
    "ars": Entry("ARS", "cnfctl.learners.search.ars", "ars_", "cnfctl.learners.search.ars_config"),
    "cma": Entry(
        "CMA-ES", "cnfctl.learners.search.cma", "cma_", "cnfctl.learners.search.cma_config"
    ),
}
#: The learner of runs saved before ``algo.name`` was recorded (PPO was the only one).
DEFAULT = "ppo"


def check(name: Any) -> str:
    """``name`` if it is registered, else a one-line ConfigError naming the choices."""
    require_choice("algo.name", name, ALGOS)
    return str(name)


def validate(cfg: Config) -> None:
    """Check ``algo.name`` (:func:`check`), then ``algo.*`` with the learner's config module
    (:attr:`Entry.config`; no torch, no SB3), or its own ``validate`` if it has none."""
    entry = ALGOS[check(cfg["algo"].get("name"))]
    if entry.config is None:
        entry.learner.validate(cfg)
    else:
        importlib.import_module(entry.config).validate(cfg)


def get(name: str) -> Learner:
    """The learner registered as ``name`` (:func:`check` first)."""
    return ALGOS[check(name)].learner


def of(cfg: Config) -> Learner:
    """The learner of a resolved config (``algo.name``)."""
    return get(cfg["algo"]["name"])


def label(name: str) -> str:
    """The human name of ``algo.name`` (``PPO``, ``ARS``, ``CMA-ES``; an unknown name as it is)."""
    entry = ALGOS.get(name)
    return entry.label if entry is not None else name


def study_prefix(name: str) -> str:
    """What the tune's default search space and study name start with for ``algo.name``."""
    entry = ALGOS.get(name)
    return entry.prefix if entry is not None else f"{name}_"


def algo_of(folder: Path) -> str:
    """The learner (``algo.name``) of a run folder: ``final.json``'s ``algo``, else its
    ``config.yaml``; runs from before the learner was recorded are :data:`DEFAULT`."""
    return runs.RunFolder(folder).algo() or DEFAULT


def load_policy(model_zip: Path, algo: str = DEFAULT, cfg: Config | None = None) -> Model:
    """The trained model ``model_zip`` of learner ``algo`` (also one saved by an older cnfctl)
    on the CPU, no env attached; ``model.predict(obs, deterministic=True)`` is its mean action.
    Rebuilt from the run's config ``cfg`` (default: the ``config.yaml`` beside the zip, with
    the keys added since at today's defaults) and the zip's tensors, nothing unpickled, unless
    ``trust=true`` (:mod:`cnfctl.trust`). A damaged zip, or one that is no model of ``algo``: a
    one-line ConfigError naming it; one that only unpickling could load: :class:`~cnfctl.trust.
    Untrusted`."""
    runs.check_zip(model_zip)  # truncated or garbled: one line naming it
    learner = get(algo)
    if cfg is None and not trust.trusted():
        cfg = config_beside(model_zip)
    try:
        return learner.load(model_zip, None, cfg)
    except trust.Untrusted:
        raise
    except Exception as exc:  # noqa: BLE001 - a zip that is no model of ours
        raise ConfigError(
            f"{model_zip} cannot be loaded as a {algo} model ({type(exc).__name__}: "
            f"{first_line(exc)})"
        ) from None


def config_beside(model_zip: Path) -> Config:
    """The config of the run folder holding ``model_zip`` (or the checkpoint holding it),
    completed with the keys added since (:func:`cnfctl.config.completed`); none there: a
    refusal (only SB3's load could do without)."""
    folder = model_zip.parent
    if folder.parent.name == runs.CHECKPOINTS:  # <run>/checkpoints/epoch_NNNN/model.zip
        folder = folder.parent.parent
    saved = runs.RunFolder(folder).read_config()
    if saved is None:
        raise trust.refusal(model_zip, f"no {runs.CONFIG} beside it to rebuild the model from")
    return completed(saved)
