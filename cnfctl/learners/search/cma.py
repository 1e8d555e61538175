"""CMA-ES over the same parameter vector as ARS (the ``cma`` package), rollouts batched as ARS's.

A lever beside ARS (docs/learning.md): where ARS steps along ``Σ (r⁺ − r⁻) δ`` scaled by the
returns' spread, CMA-ES (Hansen) moves its mean to the weighted average of the best of
``2 n_delta`` candidates drawn from ``N(m, σ² C)``, adapts the step size σ from the evolution path
and (``algo.diagonal=true``, the separable variant for thousands of parameters) a per-parameter
variance. Rank-based, so an outcome that flips one episode's return weighs no more than its rank.

Everything else is :class:`~cnfctl.learners.search.ars.BatchedARS`'s and
:mod:`cnfctl.learners.search.loop`'s: the policy, the batched population mean, the start seeds
(``algo.starts``; ``shared`` is the natural choice, all candidates ranked on the same starts), the
budget, ``algo.select``, checkpoints and resume (the CMA-ES state is saved with the model). Only
the update differs. The check of ``algo.*`` (before torch is imported):
:mod:`cnfctl.learners.search.cma_config`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from cnfctl import trust
from cnfctl.learners.base import Config, silence
from cnfctl.learners.search import ars, cma_config
from cnfctl.learners.search.ars import BatchedARS
from cnfctl.learners.search.loop import SearchLearner

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env import VecEnv


class SeededNormal:
    """CMA-ES's standard normal draws (its option ``randn``) from a generator of its own, so that
    the stream is part of the saved CMA-ES state and a resumed run draws what the uninterrupted
    one would. ``np.random.RandomState(seed)`` gives the stream the ``cma`` package's default
    (``np.random.seed(seed)``, then ``np.random.randn``) gave when nothing else drew in between.

    >>> a, b = SeededNormal(3), np.random.RandomState(3)
    >>> bool((a(2, 4) == b.randn(2, 4)).all())
    True
    """

    def __init__(self, seed: int) -> None:
        self.rng = np.random.RandomState(seed)

    def __call__(self, *shape: int) -> np.ndarray:
        return self.rng.randn(*shape)


class BatchedCMA(BatchedARS):
    """:class:`BatchedARS` whose update is one CMA-ES generation (see the module doc)."""

    es: Any = None
    diagonal: bool = True
    #: the fitness told at each generation (JSON in model.zip: :meth:`replay` rebuilds ``es``
    #: from it); None when unknown (a model saved before it was kept)
    cma_history: list[list[float]] | None = None

    def _do_one_update(self, callback: Any, async_eval: Any) -> None:  # noqa: ARG002
        if self.es is None:
            self.es = self._new_es(self.weights)
        X = np.asarray(self.es.ask())
        with torch.no_grad():
            returns = self.evaluate_candidates(torch.as_tensor(X), None, None)
        fitness = [float(f) for f in -returns.double().numpy()]  # CMA-ES minimizes
        self.es.tell(list(X), fitness)
        if self.cma_history is not None:
            self.cma_history.append(fitness)
        self.weights = torch.as_tensor(self.es.mean, dtype=torch.float32)
        self.policy.load_from_vector(self.weights.cpu())
        self.logger.record("train/delta_std", float(self.es.sigma))
        self.logger.record("rollout/return_std", float(returns.std()))
        self._n_updates += 1

    def _new_es(self, start: torch.Tensor) -> Any:
        """The CMA-ES state of the first update, from the search point ``start``."""
        import cma

        opts = {
            "popsize": self.pop_size,
            "seed": np.nan,  # the draws come from randn's own generator
            "randn": SeededNormal(int(self.run_seed) + 1),
            "verbose": -9,
            "CMA_diagonal": bool(self.diagonal),
        }
        sigma = float(self.delta_std_schedule(1.0))
        return cma.CMAEvolutionStrategy(start.double().numpy(), sigma, opts)

    def replay(self, start: torch.Tensor, history: list[list[float]]) -> None:
        """Rebuild the CMA-ES state from the run's first search point and the fitness of every
        generation told so far (:attr:`cma_history`): the draws and updates are deterministic,
        so this is the state the run had, bit for bit, without unpickling it."""
        self.es = self._new_es(start) if history else None
        for fitness in history:
            X = np.asarray(self.es.ask())
            self.es.tell(list(X), [float(f) for f in fitness])
        self.cma_history = [list(f) for f in history]


def build_model(cfg: dict[str, Any], vec_env: VecEnv) -> BatchedCMA:
    """A fresh :class:`BatchedCMA` with the run's policy, seeded (``seed``)."""
    from cnfctl.learners.policies.means import MeanPolicy

    a = cfg["algo"]
    model = BatchedCMA(
        MeanPolicy,
        vec_env,
        n_delta=int(a["n_delta"]),
        delta_std=float(a["delta_std"]),
        zero_policy=False,
        n_eval_episodes=int(a["episodes_per_direction"]),
        policy_kwargs=ars.policy_kwargs(cfg),
        seed=int(cfg["seed"]),
        device="cpu",
        verbose=0,
    )
    model.run_seed, model.starts, model.diagonal = int(cfg["seed"]), a["starts"], a["diagonal"]
    model.cma_history = []
    silence(model)
    return model


def load_model(
    path: Any, vec_env: VecEnv | None = None, cfg: dict[str, Any] | None = None
) -> BatchedCMA:
    """A saved :class:`BatchedCMA` (with its CMA-ES state), to evaluate or resume: rebuilt
    from the run's config and the zip's tensors and fitness history (:meth:`BatchedCMA.
    replay`), nothing unpickled; with ``trust=true`` SB3's own load."""
    if not trust.trusted():
        model, start, saved = ars.load_safe(build_model, Path(path), vec_env, cfg)
        history = saved.data.get("cma_history")
        if history is None and "es" in saved.pickled:  # saved before the history was kept
            model.cma_history = None  # its CMA-ES state is unknown here: not to be resumed
        else:
            model.replay(start, history or [])
        return model
    model = ars.load_with(BatchedCMA, path, vec_env, cfg)
    model.cma_history = model.__dict__.get("cma_history")  # None: saved before it was kept
    if cfg is not None:
        model.diagonal = bool(cfg["algo"]["diagonal"])
    return model


class CMALearner(SearchLearner):
    """The :class:`~cnfctl.learners.base.Learner` of ``algo=cma`` (the module doc)."""

    name = "cma"
    #: and the CMA-ES state, rebuilt from the fitness history kept as JSON
    resume_state: dict[str, str] = {  # noqa: RUF012 - read only
        "selection": "selection_state",
        "es": "cma_history",
    }

    def validate(self, cfg: Config) -> None:
        cma_config.validate(cfg)

    def build(self, cfg: Config, vec_env: VecEnv) -> BatchedCMA:
        return build_model(cfg, vec_env)

    def load(
        self, path: Path, vec_env: VecEnv | None = None, cfg: Config | None = None
    ) -> BatchedCMA:
        return load_model(path, vec_env, cfg)


LEARNER = CMALearner()
