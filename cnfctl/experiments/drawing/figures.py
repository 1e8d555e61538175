"""Learning-curve figures laid out like the paper's Fig. 6b/6c, and the names they show.

:func:`run_label` names a run by what distinguishes it (``CNF-TI (ARS)``, ``NN (PPO, tuned)``,
``linear consensus (PPO)``, ``CNF-TI (PPO, exploration=gains, axis scale)``), from its resolved
config, so two configurations never share a curve name; the policy part is a display name of
:data:`cnfctl.experiments.drawing.palette.DISPLAY_NAMES`, which also gives each policy its
colour in every figure. Three figures:

- :func:`plot_rows`: the study's ``learning_curves.png`` (Fig. 6 counterpart: return and success
  rate of the deterministic evaluations) and the levers' (``levers/learning_curves.png``): one
  row per setting of the plan's ``groups``, at most :data:`MAX_SERIES` curves a panel;
- :func:`plot_curves`: ``cnfctl report``'s (training episodes too): one row per learner (PPO,
  ARS, ...) on the same axes, one column per metric;
- :func:`plot_run`: a run's ``learning_curve.png``, return and success of one run stacked.

Each curve is the mean over a group's seeds, smoothed (thick), the raw mean (thin) and a ±1 std
band; a key in the legend says so. :func:`figure_spec` summarises a drawn figure (size, axes,
titles, labels, legend entries, curves per panel, y-limits) for ``<figure>.json`` beside a
committed PNG: the tests compare it with what the code draws.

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

from cnfctl.experiments.drawing.palette import colour, display_name, split_label
from cnfctl.learners import registry

#: Panels of the study figure: (metrics.csv column, axis label).
EVAL_PANELS = (
    ("eval_return", "return (deterministic evaluation)"),
    ("eval_success_rate", "success rate (deterministic evaluation)"),
)
TRAIN_PANELS = (
    ("return_mean", "return (training episodes)"),
    ("success_rate", "success rate (training episodes)"),
)
#: Panels of the study's figures, whose rows are titled by the setting and whose title says
#: that the curves are deterministic evaluations.
STUDY_PANELS = (("eval_return", "return"), ("eval_success_rate", "success rate"))
#: At most this many curves in one panel (a reader tells about six apart).
MAX_SERIES = 6


def _get(cfg: Mapping[str, Any], dotted: str, default: Any = None) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return default
        node = node[part]
    return node


def policy_name(cfg: Mapping[str, Any]) -> str:
    """The display name (:data:`cnfctl.experiments.drawing.palette.DISPLAY_NAMES`) of the policy
    a run's config trains: its ``policy.kind``, or what a CNF policy without couplings is.

    >>> policy_name({"policy": {"kind": "cnf_n"}, "flow": {"layers": 0}})
    'linear consensus'
    """
    kind = str(_get(cfg, "policy.kind", "?"))
    if kind in ("cnf_ti", "cnf_n") and _get(cfg, "flow.layers") == 0:
        kind = "diagonal" if _get(cfg, "flow.axis_scale") else "linear"
    return display_name(kind)


def run_label(cfg: Mapping[str, Any], tuned: str | None = None) -> str:
    """The human name of a run from its config: policy (:func:`policy_name`), learner and what
    departs from the defaults that matter (exploration, per-axis scale, length scale, searched
    parameters)."""
    name = policy_name(cfg)
    notes = [registry.label(str(_get(cfg, "algo.name", registry.DEFAULT)))]
    if tuned:
        notes.append("tuned")
    if _get(cfg, "algo.sde_features") == "relative":
        notes.append("exploration=gains")
    fixed = _get(cfg, "algo.search") == "couplings"  # the per-axis scale is not searched
    if _get(cfg, "flow.axis_scale") and _get(cfg, "flow.layers", 0) > 0 and not fixed:
        notes.append("axis scale")
    gains = _get(cfg, "flow.axis_gains")
    if gains is not None:
        K = "K = diag(" + ", ".join(f"{float(g):g}" for g in gains) + ")"
        notes.append(f"fixed {K}" if fixed else f"from {K}")
    if _get(cfg, "flow.length_scale", 1.0) not in (1.0, None):
        notes.append(f"length scale {_get(cfg, 'flow.length_scale'):g} m")
    if _get(cfg, "flow.order", "xyz") != "xyz":
        notes.append(f"flow axes {_get(cfg, 'flow.order')}")
    if _get(cfg, "algo.search", "all") not in ("all", "couplings"):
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


def pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def steps_axis(ax: Any) -> None:
    """An env-steps x axis: about 6 ticks in engineering notation (``250k``, ``1M``), which
    stay apart for short runs too."""
    from matplotlib.ticker import EngFormatter, MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(nbins=6, min_n_ticks=3))
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax.set_xlabel("env steps")
    ax.grid(alpha=0.3)


def line_key(window: int, what: str = "points", note: str = "") -> list[Any]:
    """Legend entries saying what the line widths and the band are (and ``note``, if any)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    keys = [
        Line2D([], [], color="0.35", lw=2, label=f"thick: mean, smoothed over {window} {what}"),
        Line2D([], [], color="0.35", lw=0.8, alpha=0.7, label="thin: mean, raw"),
        Patch(color="0.35", alpha=0.2, lw=0, label="band: ±1 std over seeds"),
    ]
    if note:
        keys.append(Line2D([], [], ls="", label=note))
    return keys


def _draw_group(ax: Any, k: int, n: int, label: str, group: Sequence[Any], key: str, window: int):
    """One group's curve on ``ax``: smoothed mean, raw mean, ±1 std band; the smoothed line."""
    steps, mean, std = _curve(group, key)
    if steps.size == 0:
        return None
    c = colour(label)
    style = curve_style(k, n, steps.size)
    (line,) = ax.plot(
        steps, smooth(mean, window), lw=2, color=c, label=curve_label(label, group), **style
    )
    ax.plot(steps, mean, color=c, lw=0.7, alpha=0.6)
    ax.fill_between(steps, mean - std, mean + std, color=c, alpha=0.15, lw=0)
    return line


def by_learner(groups: Mapping[str, Sequence[Any]]) -> dict[str, dict[str, Sequence[Any]]]:
    """``groups`` (curve name -> runs) split into rows by learner, the first note of each name
    (``CNF-TI (ARS)`` -> ``ARS``): PPO, ARS, CMA-ES, then any other.

    >>> list(by_learner({"CNF-TI (PPO)": [], "NN (ARS)": [], "NN (PPO, tuned)": []}).items())
    [('PPO', {'CNF-TI (PPO)': [], 'NN (PPO, tuned)': []}), ('ARS', {'NN (ARS)': []})]
    """
    rows: dict[str, dict[str, Sequence[Any]]] = {}
    for label, group in groups.items():
        learner = (split_label(label)[1] or ["?"])[0]
        rows.setdefault(learner, {})[label] = group
    order = [entry.label for entry in registry.ALGOS.values()]
    return dict(sorted(rows.items(), key=lambda kv: order.index(kv[0]) if kv[0] in order else 9))


def robust_limits(values: Sequence[np.ndarray], pad: float = 0.12) -> tuple[float, float]:
    """Limits that hold every curve of ``values`` (smoothed means), padded by ``pad`` of their
    range: a band or a raw dip beyond them is cut, not allowed to squeeze the rest.

    >>> robust_limits([np.array([-40.0, -30.0]), np.array([-80.0])])
    (-86.0, -24.0)
    """
    finite = np.concatenate([v[np.isfinite(v)] for v in values]) if values else np.array([])
    if finite.size == 0:
        return (0.0, 1.0)
    lo, hi = float(finite.min()), float(finite.max())
    span = hi - lo if hi - lo > 1e-9 else max(abs(hi), 1.0)  # flat curves: a visible range
    return (round(lo - pad * span, 6), round(hi + pad * span, 6))


#: The note on a return axis whose limits are :func:`robust_limits`.
RETURN_NOTE = "return axes: range of the smoothed means (bands beyond it are cut)"


def plot_curves(
    groups: Mapping[str, Sequence[Any]],
    path: Path,
    panels: Sequence[tuple[str, str]] = EVAL_PANELS,
    title: str = "",
    window: int = 5,
    spec: bool = True,
) -> Any:
    """``cnfctl report``'s figure and the study's (Fig. 6 counterpart): ``groups`` (curve name
    -> runs) in one row per learner (:func:`by_learner`), one column per panel (metric), every
    row on the same axes: a success axis from 0 to 1, a return axis :func:`robust_limits` of
    all smoothed means; one legend per row beside it, the line key below. Saves ``path`` (and,
    with ``spec``, its :func:`figure_spec`); returns the figure."""
    fig = _rows_figure(by_learner(groups), panels, window)
    if title:
        fig.suptitle(title, fontsize=11)
    save(fig, path, spec=spec)
    return fig


def plot_rows(
    rows: Mapping[str, Mapping[str, Sequence[Any]]],
    path: Path,
    panels: Sequence[tuple[str, str]] = STUDY_PANELS,
    title: str = "",
    window: int = 5,
) -> Any:
    """The study's figures (Fig. 6 counterpart, the levers' curves): ``rows`` (row title -> curve
    name -> runs) as given, one row each, at most :data:`MAX_SERIES` curves a row, laid out as
    :func:`plot_curves`. Saves ``path`` and its :func:`figure_spec`; returns the figure."""
    crowded = [row for row, groups in rows.items() if len(groups) > MAX_SERIES]
    if crowded:
        raise ValueError(f"row {crowded[0]!r} has more than {MAX_SERIES} curves")
    fig = _rows_figure(rows, panels, window)
    if title:
        fig.suptitle(title, fontsize=11)
    save(fig, path)
    return fig


def _rows_figure(
    rows: Mapping[str, Mapping[str, Sequence[Any]]], panels: Sequence[tuple[str, str]], window: int
) -> Any:
    """The figure of :func:`plot_curves` (``rows``: learner -> curve name -> runs)."""
    plt = pyplot()
    n = len(panels)
    fig, axes = plt.subplots(
        max(1, len(rows)), n + 1, figsize=(4.6 * n + 3.4, 3.4 * max(1, len(rows)) + 0.8),
        squeeze=False, gridspec_kw={"width_ratios": [1] * n + [0.7]}, layout="constrained",
    )  # fmt: skip
    means: dict[str, list[np.ndarray]] = {}
    for r, (learner, groups) in enumerate(rows.items()):
        for k, (label, group) in enumerate(groups.items()):
            for ax, (key, _) in zip(axes[r], panels, strict=False):
                _draw_group(ax, k, len(groups), label, group, key, window)
                means.setdefault(key, []).append(smooth(_curve(group, key)[1], window))
        for ax, (_, ylabel) in zip(axes[r], panels, strict=False):
            steps_axis(ax)
            ax.set_ylabel(ylabel.split(" (")[0])
            ax.set_title(f"{learner}: {ylabel}", fontsize=9.5)
            if ax is not axes[0][0]:
                ax.sharex(axes[0][0])
        handles, labels = axes[r][0].get_legend_handles_labels()
        axes[r][n].axis("off")
        axes[r][n].legend(handles, labels, loc="center left", frameon=False, fontsize=8.5)
    for c, (key, _) in enumerate(panels):
        lims = (-0.03, 1.03) if "success" in key else robust_limits(means.get(key, []))
        for r in range(len(rows)):
            axes[r][c].set_ylim(*lims)
    note = RETURN_NOTE if any("return" in key for key, _ in panels) else ""
    key = line_key(window, "points", note)
    fig.legend(handles=key, loc="outside lower center", ncol=2, frameon=False, fontsize=8.5)
    return fig


def plot_run(
    rec: Any, label: str, path: Path, subtitle: str = "", window: int = 3, spec: bool = False
) -> Any:
    """A run's ``learning_curve.png``: return (top) and success rate (bottom) of its training
    episodes per epoch (thin: raw, thick: smoothed over ``window`` epochs) and of its
    deterministic evaluations (markers), against env steps; titled ``label, seed k`` over the
    overrides that set the run apart (``subtitle``). Saves ``path`` (and, with ``spec``, its
    :func:`figure_spec`)."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(8.4, 6.4), sharex=True, layout="constrained")
    c = colour(label)
    steps = rec.column("env_steps")
    panels = (
        ("return_mean", "eval_return", "return"),
        ("success_rate", "eval_success_rate", "success rate"),
    )
    for ax, (train_key, eval_key, ylabel) in zip(axes, panels, strict=True):
        y = rec.column(train_key)
        ax.plot(steps, y, color=c, lw=0.8, alpha=0.7, label="training episodes, per epoch")
        ax.plot(
            steps,
            smooth(y, window),
            color=c,
            lw=2.2,
            label=f"training episodes, smoothed over {window} epochs",
        )
        ev = rec.column(eval_key)
        at = ~np.isnan(ev)
        ax.plot(
            steps[at],
            ev[at],
            color="black",
            lw=1,
            marker="o",
            ms=4,
            label="deterministic evaluation",
        )
        ax.set_ylabel(ylabel)
        steps_axis(ax)
    axes[0].set_xlabel("")
    axes[1].set_ylim(-0.03, 1.03)
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, frameon=False, fontsize=8.5)
    fig.suptitle(f"{label}, seed {rec.seed}", fontsize=12)
    if subtitle:  # smaller, under the title
        axes[0].set_title(subtitle, fontsize=8.5, color="0.3")
    save(fig, path, spec=spec)
    return fig


def figure_spec(fig: Any, png: Path) -> dict[str, Any]:
    """What a drawn figure shows, for comparing a committed PNG with the code (not pixels): the
    PNG's size in pixels, the title, and per visible axes its title, labels, x- and y-limits,
    legend entries and ``series`` (the names of its labelled lines: the curves a reader tells
    apart), and the figure legends' entries."""
    from PIL import Image

    with Image.open(png) as im:
        size = list(im.size)
    axes = []
    for ax in fig.axes:
        legend = ax.get_legend()
        series = [ln.get_label() for ln in ax.get_lines() if not ln.get_label().startswith("_")]
        entry = {
            "title": ax.get_title(),
            "xlabel": ax.get_xlabel(),
            "ylabel": ax.get_ylabel(),
            "xlim": [round(float(v), 4) for v in ax.get_xlim()],
            "ylim": [round(float(v), 4) for v in ax.get_ylim()],
            "legend": [t.get_text() for t in legend.get_texts()] if legend else [],
            "series": series,
        }
        if not ax.axison:
            entry = {"legend": entry["legend"]}
        axes.append(entry)
    title = fig._suptitle.get_text() if fig._suptitle is not None else ""
    legends = [[t.get_text() for t in leg.get_texts()] for leg in fig.legends]
    return {"size_px": size, "title": title, "axes": axes, "legends": legends}


def spec_path(png: Path) -> Path:
    """Where the figure spec of ``png`` goes: ``<name>.json`` beside it."""
    return png.with_suffix(".json")


def save(fig: Any, path: Path, spec: bool = True, dpi: int = 110) -> None:
    """Save ``fig`` as ``path`` (with ``spec``, its :func:`figure_spec` beside it); close it."""
    import json

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    if spec:
        spec_path(path).write_text(
            json.dumps(figure_spec(fig, path), indent=1, ensure_ascii=False) + "\n"
        )
    pyplot().close(fig)
