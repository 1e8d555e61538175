"""Augmented Random Search (Mania et al. 2018), the update rule of ``algo=ars``.

Why: an episode's outcome (over the rim, or into the socket wall) flips at a threshold of the
controller's gains; white per-step action noise almost never flips it, while a perturbation of
the whole controller held for a whole episode does (docs/learning.md). ARS explores exactly so:
every update draws ``n_delta`` directions ``δ_j ~ N(0, I)`` in parameter space, runs the
deterministic policy at ``w + ν δ_j`` and ``w − ν δ_j`` (antithetic, from the same start states:
``algo.starts``), keeps the ``n_top`` directions with the best ``max(r⁺_j, r⁻_j)`` and steps

    w ← w + α / (n_top σ_R) Σ_top (r⁺_j − r⁻_j) δ_j                  (docs/learning.md, L1)

with ``σ_R`` the std of the kept returns (V1; with observation statistics V2). The options:
``α`` and ``ν`` constant or linear over the budget (``lr_final``, ``delta_std_final``), rank
fitness (``fitness=rank``: ``r`` the centered ranks of the returns), the first
``warm_start_epochs`` of updates with the directions restricted to the flow's per-axis scale, and
what is searched (``search``: the policy's parameter vector, :class:`~cnfctl.learners.policies.
means.MeanPolicy`). The directions are drawn from torch's generator, as sb3-contrib's ARS drew
them (the committed runs' curves). The loop around it (rollouts, epochs, selection, saving):
:mod:`cnfctl.learners.search.loop`; the check of ``algo.*`` (before torch is imported):
:class:`cnfctl.schema.ARSSettings`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from cnfctl.core.axis_scale import is_axis_scale
from cnfctl.learners.search.loop import Asked, SearchLearner, SearchModel, updates_per_epoch
from cnfctl.learners.search.strata import centered_ranks
from cnfctl.schema import TrainConfig


@dataclass
class ARS:
    """The ARS update (the module doc): ``ask`` draws the directions, ``tell`` steps along them."""

    n_delta: int
    n_top: int
    learning_rate: float  # α at the start
    lr_final: float  # α at the end, as a fraction of the start's
    delta_std: float  # ν at the start
    delta_std_final: float
    fitness: str  # returns | rank
    warm_updates: int  # the first updates that move only the per-axis scale

    @classmethod
    def from_config(cls, cfg: TrainConfig) -> ARS:
        a = cfg.algo
        return cls(
            n_delta=a.n_delta,
            n_top=a.n_top,
            learning_rate=float(a.learning_rate),
            lr_final=float(a.lr_final),
            delta_std=float(a.delta_std),
            delta_std_final=float(a.delta_std_final),
            fitness=a.fitness,
            warm_updates=a.warm_start_epochs * updates_per_epoch(cfg),
        )

    def ask(self, model: SearchModel, progress: float) -> Asked:
        """``w ± ν δ_j`` (the + candidates first), ``ν`` and ``α`` at ``progress``."""
        std = _scheduled(self.delta_std, self.delta_std_final, progress)
        lr = _scheduled(self.learning_rate, self.lr_final, progress)
        deltas = torch.normal(mean=0.0, std=1.0, size=(self.n_delta, model.weights.numel()))
        if model.n_updates < self.warm_updates:
            deltas = deltas * _axis_mask(model.policy)
        step = deltas * std
        candidates = torch.cat([model.weights + step, model.weights - step])
        return Asked(candidates, {"deltas": deltas, "std": std, "lr": lr})

    def tell(
        self, model: SearchModel, asked: Asked, returns: np.ndarray
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Step L1 along the ``n_top`` best directions."""
        deltas, std, lr = asked.memo["deltas"], asked.memo["std"], asked.memo["lr"]
        r = centered_ranks(returns) if self.fitness == "rank" else returns
        r = torch.as_tensor(r, dtype=asked.candidates.dtype)
        plus, minus = r[: self.n_delta], r[self.n_delta :]
        top = torch.argsort(torch.maximum(plus, minus), descending=True)[: self.n_top]
        spread = torch.cat([plus[top], minus[top]]).std()
        step = lr / (self.n_top * spread + 1e-6)
        weights = model.weights + step * ((plus[top] - minus[top]) @ deltas[top])
        logged = {
            "delta_std": std,
            "learning_rate": lr,
            "step_size": float(step),
            "return_std": float(spread),
        }
        return weights, logged

    def saved(self) -> dict[str, Any]:
        """Nothing: the directions come from torch's generator, whose state the checkpoints
        keep (:mod:`cnfctl.rng`)."""
        return {}

    def restore(self, model: SearchModel, start: torch.Tensor, data: dict[str, Any]) -> None:
        """Nothing to restore (:meth:`saved`)."""


def _scheduled(value: float, final: float, progress: float) -> float:
    """``value`` (``final`` = 1), or linear from ``value`` to ``final × value`` as ``progress``
    (the budget left) runs from 1 to 0: SB3's ``LinearSchedule``, the committed runs' values.

    >>> _scheduled(0.02, 1.0, 0.3), _scheduled(2.0, 0.5, 1.0), _scheduled(2.0, 0.5, 0.0)
    (0.02, 2.0, 1.0)
    """
    if final == 1:
        return value
    end = value * final
    return end if 1 - progress > 1 else value + (1 - progress) * (end - value)


def _axis_mask(policy: Any) -> torch.Tensor:
    """1 on the per-axis scale's entries of the parameter vector, 0 elsewhere."""
    mask = [
        torch.full((p.numel(),), float(is_axis_scale(name)))
        for name, p in zip(policy.searched(), policy.parameters(), strict=True)
    ]
    return torch.cat(mask)


LEARNER = SearchLearner("ars", ARS.from_config)
