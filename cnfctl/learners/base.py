"""What every learner provides (docs/learning.md, "Adding a learner"): the :class:`Learner`
protocol and the :class:`Model` it trains.

A learner is one module under ``cnfctl/learners/`` with one class satisfying :class:`Learner`,
registered by one line in :data:`cnfctl.learners.registry.ALGOS` and configured by one file
``conf/algo/<name>.yaml``. The training loop (:mod:`cnfctl.learners.loop`) calls only these
methods, in this order: ``n_envs`` and ``wrap_env`` (its environments), ``build`` or ``load``
(fresh or resumed), then
per epoch ``train_epoch`` and, every ``train.eval_every`` epochs, ``evaluate``; ``save`` at each
checkpoint; at the end ``finalize`` and ``save``. Loading a trained model to play or evaluate it
is ``load(path, None, cfg)`` with no environment: the model is rebuilt from the run's config
``cfg`` and the zip's tensors, nothing unpickled (:mod:`cnfctl.learners.safe_load`), unless
``trust=true`` was given (:mod:`cnfctl.trust`).

Every method is handed the run's typed config, a :class:`~cnfctl.schema.TrainConfig`
(``cfg.algo.n_delta``, ``cfg.train.epochs``), checked before any run exists
(:func:`cnfctl.schema.parse`: the learner's settings schema, ``cnfctl/schema/learners.py``,
checks ``algo.*`` and what it needs of the other groups); :func:`typed` makes one of a config
still handed as a mapping.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from cnfctl.schema import TrainConfig

if TYPE_CHECKING:
    import gymnasium as gym
    from stable_baselines3.common.vec_env import VecEnv

#: One epoch's metrics (a row of ``metrics.csv``: ``epoch``, ``env_steps``, ``return_mean``, ...).
Row = dict[str, Any]


@runtime_checkable
class Model(Protocol):
    """A trained or training model: SB3's ``PPO`` or a parameter-space search
    (:class:`~cnfctl.learners.search.loop.SearchModel`)."""

    num_timesteps: int

    def predict(
        self, observation: np.ndarray, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        """The action of ``observation`` (``deterministic``: the policy's mean, the controller)."""
        ...

    def save(self, path: Path) -> None:
        """Write the model (and what resuming it needs) to the zip ``path``."""
        ...


@runtime_checkable
class Learner(Protocol):
    """One learner of ``algo.name`` (module doc): build, one epoch, evaluate, save, load."""

    #: ``algo.name`` (the key of :data:`cnfctl.learners.registry.ALGOS`)
    name: str
    #: what resuming needs of a checkpoint's model.zip beyond its tensors: each entry SB3 may
    #: have pickled -> its JSON copy (:func:`cnfctl.learners.safe_load.check_resumable`)
    resume_state: dict[str, str]

    def n_envs(self, cfg: TrainConfig) -> int:
        """How many environments the learner steps in lockstep."""
        ...

    def wrap_env(self, cfg: TrainConfig, env: gym.Env) -> gym.Env:
        """One training environment as the learner sees it."""
        ...

    def build(self, cfg: TrainConfig, vec_env: VecEnv) -> Model:
        """A fresh model of the run's policy, seeded by ``cfg.seed``."""
        ...

    def train_epoch(
        self, model: Model, vec_env: VecEnv, cfg: TrainConfig, epoch: int
    ) -> Row | None:
        """Epoch ``epoch`` (1-based, docs/experiments.md "Epochs"); its metrics row, or None if a
        stop signal cut it short (the model is left as it was before the epoch)."""
        ...

    def evaluate(self, model: Model, vec_env: VecEnv, cfg: TrainConfig) -> dict[str, float]:
        """``eval_success_rate``, ``eval_return``, ``eval_final_distance`` of the
        ``train.eval_episodes`` deterministic episodes from ``reset(seed=train.eval_seed + j)``."""
        ...

    def finalize(self, model: Model) -> None:
        """Make ``model`` hold what the run reports (e.g. the best validated parameters)."""
        ...

    def save(self, model: Model, path: Path) -> None:
        """Write ``model`` to the zip ``path`` (a checkpoint's or the run's ``model.zip``)."""
        ...

    def load(
        self, path: Path, vec_env: VecEnv | None = None, cfg: TrainConfig | None = None
    ) -> Model:
        """A saved model on the CPU (also one saved by an older cnfctl), rebuilt from the run's
        config ``cfg`` without unpickling: with ``vec_env`` to resume training, without it to
        play or evaluate."""
        ...


def silence(model: Any) -> None:
    """Give an SB3 model a logger without outputs: no terminal lines, and no empty ``SB3-<date>``
    folder in the system's temporary directory, which SB3 creates for a model without one at its
    first ``learn``. The epoch rows read the recorded values (``model.logger.name_to_value``).
    """
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))
