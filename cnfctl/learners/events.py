"""What the training loop tells its caller (:func:`cnfctl.learners.loop.train`): events.

The loop writes the run folder (:class:`cnfctl.runs.RunFolder`) and emits one event after each
step of a run to a :class:`Sink` the experiment layer supplies; that layer tracks them (MLflow,
:mod:`cnfctl.experiments.launch.job`), so the learners never talk to the tracking store. In the
order they come:

- :class:`Started`: a fresh run (``rows`` empty) or one resumed from a checkpoint (its ``rows``);
- :class:`EpochDone`: one epoch's metrics row;
- :class:`Evaluated`: the deterministic evaluation of that epoch (also in its row);
- :class:`Checkpointed`: a checkpoint folder is complete, with the rows since the last one;
- :class:`Finished`: how the run ended, once, with the files that describe it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from cnfctl.learners.base import Row


@dataclass(frozen=True)
class Started:
    """Training begins: ``rows`` are the epochs restored from a checkpoint (empty if fresh)."""

    rows: list[Row] = field(default_factory=list)

    @property
    def fresh(self) -> bool:
        return not self.rows


@dataclass(frozen=True)
class EpochDone:
    """Epoch ``epoch`` is done; ``row`` is its metrics row."""

    epoch: int
    row: Row


@dataclass(frozen=True)
class Evaluated:
    """The deterministic evaluation after epoch ``epoch`` (``eval_success_rate``, ...)."""

    epoch: int
    metrics: dict[str, float]


@dataclass(frozen=True)
class Checkpointed:
    """The checkpoint folder ``path`` of ``epoch`` is complete; ``rows`` are the epochs since the
    previous checkpoint (what the store has not been told yet)."""

    epoch: int
    path: Path
    rows: list[Row]


@dataclass(frozen=True)
class Finished:
    """The run ended with ``status`` (FINISHED, KILLED or REQUEUED; a failure raises instead).

    ``files`` are the run folder's files that describe it now (FINISHED: metrics, final, model,
    command; else the metrics so far); ``blowups`` the training episodes whose physics blew up;
    ``metrics`` what a finished run measured at its end (the held-out evaluation); ``model``
    a finished run's final model in memory (what ``model.zip`` holds), from which the experiment
    layer draws the run's ``rollout.gif`` without reading the zip back.
    """

    status: str
    epoch: int
    env_steps: int
    wall_clock_s: float
    blowups: int
    files: list[Path]
    metrics: dict[str, float] = field(default_factory=dict)
    model: Any = field(default=None, compare=False, repr=False)


Event = Started | EpochDone | Evaluated | Checkpointed | Finished


class Sink(Protocol):
    """Receives the loop's events (the experiment layer's tracking of a run)."""

    def __call__(self, event: Event) -> None: ...


def ignore(event: Event) -> None:  # noqa: ARG001
    """A sink that drops every event (a run that is tracked nowhere, e.g. a benchmark)."""
