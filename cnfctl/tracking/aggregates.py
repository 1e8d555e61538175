"""A sweep's aggregate on its parent run: the final evaluation of its children, per
configuration and over all of them, and the parent's status from theirs (docs/experiments.md,
"Sweeps and launchers").

>>> distinct_labels(["cnf_ti ppo train.epochs=3", "nn ppo train.epochs=3"])["nn ppo train.epochs=3"]
'nn'
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from cnfctl.tracking.store import child_runs, get_run, log_metrics, rolled_up, set_tags, terminate


def update_parent(parent_id: str) -> None:
    """End a sweep's parent run with the roll-up (:func:`rolled_up`) of its children, and
    bring its aggregate (:func:`update_aggregate`) up to date."""
    parent = get_run(parent_id)
    if parent is not None:
        children = child_runs(parent)
        update_aggregate(parent_id, parent, children)
        terminate(parent_id, rolled_up(c.info.status for c in children))


#: The final evaluation metric a parent aggregates over its FINISHED children.
AGGREGATED = "eval_success_rate"


def metric_key(text: str) -> str:
    """``text`` as a valid MLflow metric key (characters MLflow refuses become ``:``).

    >>> metric_key("eval_mean/cnf_ti flow.layers=0")
    'eval_mean/cnf_ti flow.layers:0'
    """
    return "".join(c if c.isalnum() or c in "_-./ :" else ":" for c in text)


def aggregate(children: Sequence[Any]) -> dict[str, dict[str, float]]:
    """Per configuration (the children's tag ``cnfctl.label``; '' without one): the mean and
    std (over seeds, ddof 0, as the figures) of the final ``eval_success_rate`` of the FINISHED
    children, how many finished (``seeds_done``) and how many there are (``seeds``)."""
    import numpy as np

    groups: dict[str, list[Any]] = {}
    for c in children:
        groups.setdefault(c.data.tags.get("cnfctl.label", ""), []).append(c)
    out = {}
    for label, group in groups.items():
        done = [c for c in group if c.info.status == "FINISHED" and AGGREGATED in c.data.metrics]
        values = np.array([c.data.metrics[AGGREGATED] for c in done], dtype=float)
        out[label] = {
            "mean": float(values.mean()) if values.size else math.nan,
            "std": float(values.std()) if values.size else math.nan,
            "seeds_done": float(len(done)),
            "seeds": float(len(group)),
        }
    return out


def aggregate_text(stats: Mapping[str, Mapping[str, float]]) -> str:
    """One line per configuration: ``label: 0.85 ± 0.10 (3 of 10 seeds)``.

    >>> aggregate_text({"cnf_ti ppo": {"mean": 0.85, "std": 0.1, "seeds_done": 3, "seeds": 10}})
    'cnf_ti ppo: 0.85 ± 0.10 (3 of 10 seeds)'
    """
    lines = []
    for label, st in stats.items():
        value = "-" if math.isnan(st["mean"]) else f"{st['mean']:.2f} ± {st['std']:.2f}"
        seeds = f"({st['seeds_done']:.0f} of {st['seeds']:.0f} seeds)"
        lines.append(f"{label + ': ' if label else ''}{value} {seeds}")
    return "\n".join(lines)


#: A parent's aggregate metrics (:func:`update_aggregate`): short enough for the UI's columns.
MEAN, STD = "eval_mean", "eval_std"
#: A finished run's final eval success (final.json's ``eval_success_rate``) as one metric whose
#: name fits the runs table's column (``eval_success_rate`` is cut there); the parents' MEAN/STD
#: are over it.
FINAL_SUCCESS = "final_success"


def distinct_labels(labels: Sequence[str]) -> dict[str, str]:
    """Each configuration label by what tells it apart from the others: the words every label
    shares (a sweep's common overrides) left out; ``defaults`` for a label with nothing of its own.

    >>> distinct_labels(["cnf_ti ppo train.epochs=3", "nn ppo train.epochs=3"])
    {'cnf_ti ppo train.epochs=3': 'cnf_ti', 'nn ppo train.epochs=3': 'nn'}
    >>> distinct_labels(["cnf_ti ppo", "cnf_ti ppo flow.layers=0"])["cnf_ti ppo"]
    'defaults'
    """
    words = [label.split() for label in labels]
    common = set.intersection(*(set(w) for w in words)) if words else set()
    return {
        label: " ".join(x for x in w if x not in common) or "defaults"
        for label, w in zip(labels, words, strict=True)
    }


def update_aggregate(
    parent_id: str, parent: Any | None = None, children: Sequence[Any] | None = None
) -> None:
    """Log a sweep's aggregate on its parent run: metrics :data:`MEAN` and :data:`STD` (final
    eval success of the FINISHED children, over all of them), ``seeds_done`` and
    ``seeds_total``; with several configurations also per configuration, named by what tells
    it apart (:func:`distinct_labels`: ``eval_mean/cnf_ti``…); the tag ``eval_success``
    (``0.85 ± 0.10 (3 of 10 seeds)``) and a description with the same per configuration. The
    metrics' step is the number of finished children, so the latest value is always that of
    the most finished."""
    parent = parent if parent is not None else get_run(parent_id)
    if parent is None:
        return
    children = list(children) if children is not None else child_runs(parent)
    if not children:
        return
    stats = aggregate(children)
    whole = aggregate([_relabelled(c) for c in children])[""]
    metrics = {
        MEAN: whole["mean"],
        STD: whole["std"],
        "seeds_done": whole["seeds_done"],
        "seeds_total": whole["seeds"],
    }
    if len(stats) > 1:
        short = distinct_labels(list(stats))
        stats = {short[label]: st for label, st in stats.items()}
        for label, st in stats.items():
            metrics[metric_key(f"{MEAN}/{label}")] = st["mean"]
            metrics[metric_key(f"{STD}/{label}")] = st["std"]
            metrics[metric_key(f"seeds_done/{label}")] = st["seeds_done"]
    log_metrics(parent_id, metrics, step=int(whole["seeds_done"]))
    text = aggregate_text(stats if len(stats) > 1 else {"": whole})
    note = f"Final eval success (mean ± std over seeds):\n\n{text}"
    set_tags(parent_id, {"eval_success": text.replace("\n", "; "), "mlflow.note.content": note})


def _relabelled(run: Any) -> Any:
    """``run`` seen without its configuration label (for the aggregate over all children)."""
    from types import SimpleNamespace

    return SimpleNamespace(info=run.info, data=SimpleNamespace(tags={}, metrics=run.data.metrics))
