"""CMA-ES over the same parameter vector as ARS (the ``cma`` package's ask/tell), the update rule
of ``algo=cma``.

A lever beside ARS (docs/learning.md, "CMA-ES"): where ARS steps along ``Σ (r⁺ − r⁻) δ`` scaled
by the returns' spread, CMA-ES (Hansen) moves its mean to the weighted average of the best of
``2 n_delta`` candidates drawn from ``N(m, σ² C)``, adapts the step size σ from the evolution path
and (``algo.diagonal=true``, the separable variant for thousands of parameters) a per-parameter
variance. Rank-based, so an outcome that flips one episode's return weighs no more than its rank.
Everything else is the loop's (:mod:`cnfctl.learners.search.loop`): the policy, the batched
population mean, the start seeds (``algo.starts``; ``shared`` is the natural choice, all
candidates ranked on the same starts), the budget, ``algo.select``, checkpoints and resume (the
CMA-ES state is saved as the fitness of every generation, :meth:`CMA.restore` replays them). The
check of ``algo.*`` (before torch is imported): :class:`cnfctl.schema.CMASettings`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from cnfctl.learners.search import model_zip
from cnfctl.learners.search.loop import Asked, SearchLearner, SearchModel
from cnfctl.schema import TrainConfig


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


@dataclass
class CMA:
    """One CMA-ES generation per update (the module doc): ``ask`` draws the population,
    ``tell`` gives the cma package the negated returns (it minimizes)."""

    popsize: int  # 2 n_delta
    sigma0: float  # algo.delta_std
    diagonal: bool
    seed: int  # the run's: the draws are SeededNormal(seed + 1)'s
    es: Any = None  # the cma package's state, made at the first ask
    #: the fitness told at each generation (JSON in model.zip: :meth:`restore` rebuilds ``es``
    #: from it); None when unknown (a model saved before it was kept)
    history: list[list[float]] | None = field(default_factory=list)

    @classmethod
    def from_config(cls, cfg: TrainConfig) -> CMA:
        a = cfg.algo
        return cls(2 * a.n_delta, float(a.delta_std), a.diagonal, cfg.seed)

    def ask(self, model: SearchModel, progress: float) -> Asked:  # noqa: ARG002
        if self.es is None:
            self.es = self._new_es(model.weights)
        return Asked(torch.as_tensor(np.asarray(self.es.ask())))

    def tell(
        self,
        model: SearchModel,
        asked: Asked,
        returns: np.ndarray,  # noqa: ARG002
    ) -> tuple[torch.Tensor, dict[str, float]]:
        fitness = [float(f) for f in -returns]  # CMA-ES minimizes
        self.es.tell(list(asked.candidates.numpy()), fitness)
        if self.history is not None:
            self.history.append(fitness)
        weights = torch.as_tensor(self.es.mean, dtype=torch.float32)
        spread = float(torch.as_tensor(returns, dtype=asked.candidates.dtype).std())
        return weights, {"delta_std": float(self.es.sigma), "return_std": spread}

    def saved(self) -> dict[str, Any]:
        return {"cma_history": self.history}

    def restore(self, model: SearchModel, start: torch.Tensor, data: dict[str, Any]) -> None:  # noqa: ARG002
        """The CMA-ES state from the fitness history (replayed from the run's first search point
        ``start``: the draws and updates are deterministic, so this is the state the run had,
        bit for bit, nothing unpickled); a model saved before the history was kept: its pickled
        state with ``trust=true``, else unknown (not to be resumed)."""
        history = data.get("cma_history")
        if history is not None:
            self.replay(start, history)
        elif data.get("es") is not None:
            self.es, self.history = data["es"], None  # trust=true: SB3 unpickled it
        elif "es" in data:  # pickled, not read: its CMA-ES state is unknown here
            self.es, self.history = None, None
        else:
            self.replay(start, [])

    def replay(self, start: torch.Tensor, history: list[list[float]]) -> None:
        """Rebuild ``es`` from ``start`` and the fitness of every generation told so far."""
        self.es = self._new_es(start) if history else None
        for fitness in history:
            X = np.asarray(self.es.ask())
            self.es.tell(list(X), [float(f) for f in fitness])
        self.history = [list(f) for f in history]

    def _new_es(self, start: torch.Tensor) -> Any:
        """The CMA-ES state of the first update, from the search point ``start``."""
        import cma

        opts = {
            "popsize": self.popsize,
            "seed": np.nan,  # the draws come from randn's own generator
            "randn": SeededNormal(self.seed + 1),
            "verbose": -9,
            "CMA_diagonal": self.diagonal,
        }
        return cma.CMAEvolutionStrategy(start.double().numpy(), self.sigma0, opts)


LEARNER = SearchLearner(
    "cma",
    CMA.from_config,
    dict(model_zip.JSON_COPIES),  # the selection and the CMA-ES state
)
