"""Learning-curve figures laid out like the paper's Fig. 6b/6c, and the names they show.

:func:`run_label` names a run by what distinguishes it (``CNF-TI (ARS)``, ``NN (PPO, tuned)``,
``linear consensus (PPO)``, ``CNF-TI (PPO, exploration=gains, axis scale)``), from its resolved
config, so two configurations never share a curve name. :func:`plot_curves` draws, for each
group of runs (one label), the mean over its seeds of a metric against env steps, smoothed, with
the raw mean as a thin line and a ±1 std band; the legend sits below the axes (it hides no curve)
and says how many seeds each curve averages.

>>> run_label({"policy": {"kind": "cnf_ti"}, "algo": {"name": "ars"}, "flow": {"layers": 2}})
'CNF-TI (ARS)'
>>> run_label({"policy": {"kind": "cnf_ti"}, "algo": {"name": "ppo"}, "flow": {"layers": 0}})
'linear consensus (PPO)'
>>> smooth([0.0, 1.0, 0.0, 1.0, 0.0], 3).round(2).tolist()
[0.5, 0.33, 0.67, 0.33, 0.5]
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cnfctl.learners import registry

#: Human names of ``policy.kind`` (those of ``algo.name``: :func:`cnfctl.learners.registry.label`).
KIND_NAMES = {"cnf_ti": "CNF-TI", "cnf_n": "CNF-N", "mlp": "NN"}

#: Panels of the study figure: (metrics.csv column, axis label).
EVAL_PANELS = (
    ("eval_return", "return (deterministic evaluation)"),
    ("eval_success_rate", "success rate (deterministic evaluation)"),
)
TRAIN_PANELS = (
    ("return_mean", "return (training episodes)"),
    ("success_rate", "success rate (training episodes)"),
)


def _get(cfg: Mapping[str, Any], dotted: str, default: Any = None) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return default
        node = node[part]
    return node


def run_label(cfg: Mapping[str, Any], tuned: str | None = None) -> str:
    """The human name of a run from its config: policy, learner and what departs from the
    defaults that matter (exploration, per-axis scale, length scale, searched parameters)."""
    kind = str(_get(cfg, "policy.kind", "?"))
    name = KIND_NAMES.get(kind, kind)
    if kind in ("cnf_ti", "cnf_n") and _get(cfg, "flow.layers") == 0:
        name = "diagonal flow" if _get(cfg, "flow.axis_scale") else "linear consensus"
    notes = [registry.label(str(_get(cfg, "algo.name", registry.DEFAULT)))]
    if tuned:
        notes.append("tuned")
    if _get(cfg, "algo.sde_features") == "relative":
        notes.append("exploration=gains")
    if _get(cfg, "flow.axis_scale") and _get(cfg, "flow.layers", 0) > 0:
        notes.append("axis scale")
    if _get(cfg, "flow.length_scale", 1.0) not in (1.0, None):
        notes.append(f"length scale {_get(cfg, 'flow.length_scale'):g} m")
    if _get(cfg, "algo.search", "all") != "all":
        notes.append(f"search {_get(cfg, 'algo.search')}")
    return f"{name} ({', '.join(notes)})"


def smooth(values: Sequence[float], window: int) -> np.ndarray:
    """Centred moving average over ``window`` points (shorter at the ends), NaN-free input."""
    v = np.asarray(values, dtype=float)
    if window <= 1 or v.size == 0:
        return v
    half = window // 2
    return np.array([v[max(0, i - half) : i + half + 1].mean() for i in range(v.size)])


def _curve(group: Sequence[Any], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(env steps, mean, std) of ``key`` over the runs of a group, at the epochs where every
    run has a value (evaluations happen every ``train.eval_every`` epochs)."""
    n = min(len(r.column("epoch")) for r in group)
    steps = group[0].column("env_steps")[:n]
    values = np.stack([r.column(key)[:n] for r in group])
    at = ~np.isnan(values).any(0)
    return steps[at], values[:, at].mean(0), values[:, at].std(0)


#: Line styles and markers of the curves, in turn: curves that coincide (all at 0 success)
#: stay distinguishable.
LINESTYLES = ("-", "--", "-.", ":")
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")


def curve_style(k: int, n_groups: int, n_points: int) -> dict[str, Any]:
    """Line style and markers of the ``k``-th of ``n_groups`` curves of ``n_points`` points:
    each curve its own line style and marker, the markers about 8 to a curve and shifted from
    one curve to the next, so that curves on top of each other still show every one.

    >>> curve_style(1, 2, 16)
    {'linestyle': '--', 'marker': 's', 'markersize': 5, 'markevery': (1, 2)}
    """
    every = max(1, n_points // 8)
    return {
        "linestyle": LINESTYLES[k % len(LINESTYLES)],
        "marker": MARKERS[k % len(MARKERS)],
        "markersize": 5,
        "markevery": (k * max(1, every // max(1, n_groups)) % every, every),
    }


def curve_label(label: str, group: Sequence[Any]) -> str:
    """The legend entry of a group of runs: what the curve is over how many seeds.

    >>> from types import SimpleNamespace as R
    >>> curve_label("CNF-TI (PPO)", [R(seed=0), R(seed=1)])
    'CNF-TI (PPO): mean ± 1 std of 2 seeds'
    >>> curve_label("CNF-TI (PPO)", [R(seed=3)])
    'CNF-TI (PPO): seed 3'
    """
    if len(group) == 1:
        return f"{label}: seed {getattr(group[0], 'seed', '?')}"
    return f"{label}: mean ± 1 std of {len(group)} seeds"


def plot_curves(
    groups: Mapping[str, Sequence[Any]],
    path: Path,
    panels: Sequence[tuple[str, str]] = EVAL_PANELS,
    title: str = "",
    window: int = 5,
) -> Any:
    """One panel per metric, one curve per group: mean over seeds (smoothed over ``window``
    points, the raw mean thin), ±1 std band. Saves ``path``; returns the matplotlib figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(6.4 * len(panels), 4.6), squeeze=False)
    axes = axes[0]
    for k, (label, group) in enumerate(groups.items()):
        for ax, (key, ylabel) in zip(axes, panels, strict=True):
            steps, mean, std = _curve(group, key)
            if steps.size == 0:
                continue
            x = steps / 1e6
            (line,) = ax.plot(
                x,
                smooth(mean, window),
                lw=2,
                label=curve_label(label, group),
                **curve_style(k, len(groups), x.size),
            )
            color = line.get_color()
            ax.plot(x, mean, color=color, lw=0.7, alpha=0.5)
            ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.15, lw=0)
            ax.set_ylabel(ylabel)
    for ax, (key, _) in zip(axes, panels, strict=True):
        ax.set_xlabel("env steps (×10⁶)")
        ax.grid(alpha=0.3)
        if "success" in key:
            ax.set_ylim(-0.03, 1.03)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc="lower center",
        ncol=min(2, max(1, len(labels))),
        frameon=False,
        fontsize=9,
    )
    rows = (len(labels) + 1) // 2
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.06 * rows + 0.02, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return fig
