"""The one registry of learners: ``algo.name`` -> its :class:`~cnfctl.learners.base.Learner`.

Training (:mod:`cnfctl.learners.loop`), loading a model (:func:`load_policy`), the figures'
names and the tune's default study names all look the learner up here; nothing else in the
package compares ``algo.name`` to a learner's name (tests/test_structure.py checks it). Adding a
learner is one module, one line of :data:`ALGOS`, its settings schema in
``cnfctl/schema/learners.py`` (:data:`cnfctl.schema.ALGO_SCHEMAS`, which checks ``algo.*``
without torch) and one ``conf/algo/<name>.yaml`` (docs/learning.md, "Adding a learner"). A
learner's module is imported when it is first used, so reading the registry costs no SB3 import.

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
from cnfctl.learners.base import Learner, Model
from cnfctl.schema import TrainConfig, parse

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
]


@dataclass(frozen=True)
class Entry:
    """A registered learner: its human name, its module and (lazily) its :class:`Learner` (its
    ``algo.*`` are checked by its settings schema, :data:`cnfctl.schema.ALGO_SCHEMAS`)."""

    label: str  # in figures and run names: ``CNF-TI (ARS)``
    module: str  # the module whose ``LEARNER`` it is
    prefix: str  # of the tune's default search space and study: ``ars_cnf_ti``

    @property
    def learner(self) -> Learner:
        return importlib.import_module(self.module).LEARNER


#: ``algo.name`` (conf/algo/<name>.yaml) -> its learner.
ALGOS: dict[str, Entry] = {
    "ppo": Entry("PPO", "cnfctl.learners.ppo.ppo", ""),
    "ars": Entry("ARS", "cnfctl.learners.search.ars", "ars_"),
    "cma": Entry("CMA-ES", "cnfctl.learners.search.cma", "cma_"),
}
#: The learner of runs saved before ``algo.name`` was recorded (PPO was the only one).
DEFAULT = "ppo"


def check(name: Any) -> str:
    """``name`` if it is registered, else a one-line ConfigError naming the choices."""
    require_choice("algo.name", name, ALGOS)
    return str(name)


def get(name: str) -> Learner:
    """The learner registered as ``name`` (:func:`check` first)."""
    return ALGOS[check(name)].learner


def of(cfg: TrainConfig) -> Learner:
    """The learner of a training config (``algo.name``)."""
    return get(cfg.algo.name)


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


def load_policy(
    model_zip: Path, algo: str = DEFAULT, cfg: TrainConfig | dict[str, Any] | None = None
) -> Model:
    """The trained model ``model_zip`` of learner ``algo`` (also one saved by an older cnfctl)
    on the CPU, no env attached; ``model.predict(obs, deterministic=True)`` is its mean action.
    Rebuilt from the run's config ``cfg`` (default: the ``config.yaml`` beside the zip, with
    the keys added since at today's defaults; typed by :func:`cnfctl.schema.parse`, as is a
    ``cfg`` handed as a mapping) and the zip's tensors, nothing unpickled, unless
    ``trust=true`` (:mod:`cnfctl.trust`). A damaged zip, or one that is no model of ``algo``: a
    one-line ConfigError naming it; one that only unpickling could load: :class:`~cnfctl.trust.
    Untrusted`."""
    runs.check_zip(model_zip)  # truncated or garbled: one line naming it
    learner = get(algo)
    if cfg is None and not trust.trusted():
        cfg = config_beside(model_zip)
    typed_cfg = None if cfg is None else parse(cfg)
    try:
        return learner.load(model_zip, None, typed_cfg)
    except trust.Untrusted:
        raise
    except Exception as exc:  # noqa: BLE001 - a zip that is no model of ours
        raise ConfigError(
            f"{model_zip} cannot be loaded as a {algo} model ({type(exc).__name__}: "
            f"{first_line(exc)})"
        ) from None


def config_beside(model_zip: Path) -> dict[str, Any]:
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
