"""A sweep's aggregates: per configuration (policy, learner, the rest of its label), the final
evaluation of its FINISHED seed runs, on a run that names that configuration — the sweep's
parent when the sweep has one configuration, else one aggregate run per configuration beside
the seed runs; no aggregate pools two configurations (docs/experiments.md, "Comparing runs in
the MLflow UI"). Also the names a training run's final numbers have in MLflow, and the parent's
status from its children's.

>>> distinct_labels(["cnf_ti ppo train.epochs=3", "nn ppo train.epochs=3"])["nn ppo train.epochs=3"]
'nn'
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from cnfctl.tracking.store import (
    child_runs,
    get_run,
    last_step,
    log_metrics,
    rolled_up,
    set_tags,
    terminate,
)

#: A run's final numbers in MLflow, named quantity first so that the runs table (which orders
#: its metric columns by name) puts each evaluation beside its training counterpart, and short
#: enough for its columns. metrics.csv and final.json keep their own names
#: (:data:`MLFLOW_NAMES`).
#:
#: The deterministic evaluation's success on the evaluation starts (``train.eval_episodes``):
#: the per-epoch curve, whose latest value is the run's final one; on an aggregate, the mean of
#: that final value over the FINISHED seeds. One name for one quantity.
SUCCESS = "success_eval"
#: Its std over the seeds (aggregates only; ddof 0, as the figures).
STD = "success_std"
#: The success on the held-out starts (``train.heldout_episodes``), logged once at the end.
HELDOUT = "success_held"
#: The deterministic evaluation's mean return, and the training episodes' success and return.
RETURN, TRAIN_SUCCESS, TRAIN_RETURN = "return_eval", "success_train", "return_train"
#: metrics.csv / final.json key -> its name in MLflow.
MLFLOW_NAMES = {
    "eval_success_rate": SUCCESS,
    "heldout_success_rate": HELDOUT,
    "eval_return": RETURN,
    "success_rate": TRAIN_SUCCESS,
    "return_mean": TRAIN_RETURN,
}
#: The names stores written before these have for them, read when the new one is missing.
LEGACY = {
    SUCCESS: ("eval_success_rate", "final_success"),
    HELDOUT: ("heldout_success_rate",),
    RETURN: ("eval_return",),
}


def mlflow_names(row: Mapping[str, Any]) -> dict[str, Any]:
    """``row`` (a metrics.csv row, final.json values) with the keys MLflow names otherwise.

    >>> mlflow_names({"eval_success_rate": 0.5, "return_mean": -3.0, "epoch": 2})
    {'success_eval': 0.5, 'return_train': -3.0, 'epoch': 2}
    """
    return {MLFLOW_NAMES.get(k, k): v for k, v in row.items()}


def final_value(metrics: Mapping[str, Any], key: str) -> float | None:
    """The latest value of metric ``key`` in ``metrics`` (a run's), or of its :data:`LEGACY` name.

    >>> final_value({"final_success": 0.25}, SUCCESS)
    0.25
    """
    for name in (key, *LEGACY.get(key, ())):
        if metrics.get(name) is not None:
            return float(metrics[name])
    return None


def metric_key(text: str) -> str:
    """``text`` as a valid MLflow metric key (characters MLflow refuses become ``:``).

    >>> metric_key("success_eval/cnf_ti flow.layers=0")
    'success_eval/cnf_ti flow.layers:0'
    """
    return "".join(c if c.isalnum() or c in "_-./ :" else ":" for c in text)


def _stats(values: list[float]) -> tuple[float, float]:
    """(mean, std with ddof 0) of ``values``; NaN for none."""
    import numpy as np

    a = np.array(values, dtype=float)
    return (float(a.mean()), float(a.std())) if a.size else (math.nan, math.nan)


def aggregate(children: Sequence[Any]) -> dict[str, dict[str, float]]:
    """Per configuration (the children's tag ``cnfctl.label``; '' without one) over its
    FINISHED children with a final :data:`SUCCESS`: its ``mean`` and ``std``, the mean
    ``heldout`` success and eval ``return`` (NaN where none logged them), how many finished
    (``seeds_done``) and how many there are (``seeds``)."""
    groups: dict[str, list[Any]] = {}
    for c in children:
        groups.setdefault(c.data.tags.get("cnfctl.label", ""), []).append(c)
    out = {}
    for label, group in groups.items():
        done = [
            c
            for c in group
            if c.info.status == "FINISHED" and final_value(c.data.metrics, SUCCESS) is not None
        ]
        mean, std = _stats([final_value(c.data.metrics, SUCCESS) for c in done])
        out[label] = {"mean": mean, "std": std, "seeds_done": float(len(done))}
        for name, key in (("heldout", HELDOUT), ("return", RETURN)):
            found = [final_value(c.data.metrics, key) for c in done]
            out[label][name] = _stats([v for v in found if v is not None])[0]
        out[label]["seeds"] = float(len(group))
    return out


def _num(value: float, fmt: str) -> str:
    return "-" if math.isnan(value) else format(value, fmt).replace("-", "−")


def aggregate_text(stats: Mapping[str, Mapping[str, float]]) -> str:
    """One line per configuration, values rounded: ``label: 0.85 ± 0.10 (3 of 10 seeds)``, then
    the held-out success and the eval return where known.

    >>> aggregate_text({"cnf_ti ppo": {"mean": 0.85, "std": 0.1, "seeds_done": 3, "seeds": 10}})
    'cnf_ti ppo: 0.85 ± 0.10 (3 of 10 seeds)'
    >>> aggregate_text({"": {"mean": 0.5, "std": 0.0, "seeds_done": 1, "seeds": 1,
    ...                      "heldout": 0.47, "return": -20.1742}})
    '0.50 ± 0.00 (1 of 1 seeds), held-out 0.47, eval return −20.2'
    """
    lines = []
    for label, st in stats.items():
        value = "-" if math.isnan(st["mean"]) else f"{st['mean']:.2f} ± {st['std']:.2f}"
        line = f"{label + ': ' if label else ''}{value} "
        line += f"({st['seeds_done']:.0f} of {st['seeds']:.0f} seeds)"
        if not math.isnan(st.get("heldout", math.nan)):
            line += f", held-out {_num(st['heldout'], '.2f')}"
        if not math.isnan(st.get("return", math.nan)):
            line += f", eval return {_num(st['return'], '.1f')}"
        lines.append(line)
    return "\n".join(lines)


def run_note(label: str, final: Mapping[str, Any]) -> str:
    """The description of a finished training run: its configuration, then its final numbers
    rounded (final.json's ``eval_success_rate``, ``heldout_success_rate``, ``eval_return``).

    >>> run_note("cnf_ti ppo s0", {"eval_success_rate": 0.5, "eval_episodes": 20,
    ...                            "eval_return": -20.174179})
    'cnf_ti ppo s0\\n\\nFinal eval success 0.50 (20 starts), eval return −20.2'
    """
    parts = []
    if final.get("eval_success_rate") is not None:
        n = final.get("eval_episodes")
        parts.append(
            f"Final eval success {float(final['eval_success_rate']):.2f}"
            + (f" ({n} starts)" if n else "")
        )
    if final.get("heldout_success_rate") is not None:
        n = final.get("heldout_episodes")
        rate = float(final["heldout_success_rate"])
        parts.append(f"held-out {rate:.2f}" + (f" ({n} starts)" if n else ""))
    if final.get("eval_return") is not None:
        parts.append(f"eval return {_num(float(final['eval_return']), '.1f')}")
    return f"{label}\n\n{', '.join(parts)}" if parts else label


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


def update_parent(parent_id: str) -> None:
    """End a sweep's parent run and its aggregate runs with the roll-up (:func:`rolled_up`) of
    their seed runs, and bring the aggregates (:func:`update_aggregate`) up to date."""
    parent = get_run(parent_id)
    if parent is not None:
        children = child_runs(parent)
        update_aggregate(parent_id, parent, children)
        end_aggregates(parent, children)
        terminate(parent_id, rolled_up(c.info.status for c in children))


def end_aggregates(parent: Any, children: Sequence[Any], status: str | None = None) -> None:
    """End each aggregate run of sweep ``parent`` with ``status``, default the roll-up of the
    ``children`` (seed runs) of its configuration."""
    for holder in child_runs(parent, aggregates=True):
        label = holder.data.tags.get("cnfctl.label", "")
        mine = [c.info.status for c in children if c.data.tags.get("cnfctl.label", "") == label]
        terminate(holder.info.run_id, status or rolled_up(mine))


def _logged(st: Mapping[str, float]) -> dict[str, float]:
    """The aggregate metrics of one configuration's stats (NaN ones are left out by the store)."""
    return {SUCCESS: st["mean"], STD: st["std"], HELDOUT: st["heldout"], RETURN: st["return"]}


def _final_step(children: Sequence[Any], label: str) -> int:
    """The latest env step at which a FINISHED seed run of configuration ``label`` logged its
    final :data:`SUCCESS`: where the aggregate's own point goes on the charts (the mean of the
    seeds' last points, so a chart grouped by policy keeps its mean and band)."""
    steps = [
        last_step(c.info.run_id, (SUCCESS, *LEGACY[SUCCESS]))
        for c in children
        if c.info.status == "FINISHED" and c.data.tags.get("cnfctl.label", "") == label
    ]
    return max((s for s in steps if s is not None), default=0)


def update_aggregate(
    parent_id: str, parent: Any | None = None, children: Sequence[Any] | None = None
) -> None:
    """Log a sweep's aggregates (module doc): per configuration :data:`SUCCESS` (the mean),
    :data:`STD`, :data:`HELDOUT` and :data:`RETURN` (means) over its FINISHED seeds at the env
    step of their final evaluation (:func:`_final_step`), ``seeds_done`` and ``seeds_total`` at
    the number done; on the parent the tag ``eval_success`` (``0.85 ± 0.10 (3 of 10 seeds)``, a
    line per configuration when there are several, then only on their aggregate runs) and a
    description, rounded. A parent of several configurations carries only the counts."""
    parent = parent if parent is not None else get_run(parent_id)
    if parent is None:
        return
    children = list(children) if children is not None else child_runs(parent)
    if not children:
        return
    children.sort(key=lambda c: c.info.start_time or 0)  # the configurations in sweep order
    stats = aggregate(children)
    holders = {h.data.tags.get("cnfctl.label", ""): h for h in child_runs(parent, aggregates=True)}
    done = int(sum(st["seeds_done"] for st in stats.values()))
    counts = {"seeds_done": done, "seeds_total": sum(st["seeds"] for st in stats.values())}
    for label, st in stats.items():
        holder = parent if len(stats) == 1 else holders.get(label)
        if holder is None:  # a sweep created before its aggregate runs: no pooled numbers
            continue
        log_metrics(holder.info.run_id, _logged(st), step=_final_step(children, label))
        if holder is not parent:
            _update_holder(holder, st)
    log_metrics(parent_id, counts, step=done)
    _describe_parent(parent, stats)


def _describe_parent(parent: Any, stats: Mapping[str, Mapping[str, float]]) -> None:
    """A parent's tag ``eval_success`` and description: its aggregate, or one line per
    configuration named by what tells it apart (:func:`distinct_labels`)."""
    if len(stats) > 1:
        short = distinct_labels(list(stats))
        text = aggregate_text({short[label]: st for label, st in stats.items()})
    else:
        text = aggregate_text({"": next(iter(stats.values()))})
    note = _note(parent.data.tags.get("cnfctl.title", ""), text)
    set_tags(
        parent.info.run_id, {"eval_success": text.replace("\n", "; "), "mlflow.note.content": note}
    )


def _update_holder(holder: Any, st: Mapping[str, float]) -> None:
    """An aggregate run's counts (step: the seeds done), tag ``eval_success`` and description."""
    counts = {"seeds_done": st["seeds_done"], "seeds_total": st["seeds"]}
    log_metrics(holder.info.run_id, counts, step=int(st["seeds_done"]))
    text = aggregate_text({"": st})
    title = holder.data.tags.get("cnfctl.title", "")
    set_tags(holder.info.run_id, {"eval_success": text, "mlflow.note.content": _note(title, text)})


def _note(title: str, text: str) -> str:
    """A parent's or an aggregate run's description: its full name, then its aggregate."""
    lines = "\n".join(f"- {line}" for line in text.splitlines())
    head = f"{title}\n\n" if title else ""
    return f"{head}Final eval success, mean ± std over seeds:\n\n{lines}"
