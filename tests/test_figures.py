"""The figures on their data, through matplotlib's objects (not pixels): curve names, legends
that hide no data, axis labels, curves at the same values that stay distinguishable, the
point-mass figure's precision floor and key, and play's frame overlay."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cnfctl.experiments import figures, report


class Run(SimpleNamespace):
    """What plot_curves reads of a run: ``seed`` and ``column(name)``."""

    def column(self, name: str) -> np.ndarray:
        return self.metrics.get(name, np.full(len(self.metrics["epoch"]), np.nan))


def fake(seed: int, success: list[float], ret: float = -40.0) -> Run:
    n = len(success)
    evals = np.full(n, np.nan)
    evals[4::5] = np.asarray(success)[4::5]
    metrics = {
        "epoch": np.arange(1, n + 1, dtype=float),
        "env_steps": 5000.0 * np.arange(1, n + 1),
        "success_rate": np.asarray(success, dtype=float),
        "return_mean": np.full(n, ret),
        "eval_success_rate": evals,
        "eval_return": np.where(np.isnan(evals), np.nan, ret),
    }
    return Run(seed=seed, metrics=metrics)


def boxes(fig) -> tuple[list, list]:
    """Display-space boxes of the figure's legends and of its axes' data regions (the figure
    is closed after saving: drawn again on an Agg canvas)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    legends = [leg.get_window_extent(renderer) for leg in fig.legends]
    for ax in fig.axes:
        if ax.get_legend() is not None:
            legends.append(ax.get_legend().get_window_extent(renderer))
    return legends, [ax.get_window_extent(renderer) for ax in fig.axes]


def test_curves_are_named_and_the_legend_hides_no_data(tmp_path: Path) -> None:
    groups = {
        "CNF-TI (PPO)": [fake(0, [0.0] * 20), fake(1, [0.0] * 20)],  # both at 0 ...
        "CNF-N (PPO)": [fake(0, [0.0] * 20), fake(1, [0.0] * 20)],  # ... on top of each other
        "NN (PPO)": [fake(2, list(np.linspace(0, 1, 20)))],
    }
    fig = figures.plot_curves(groups, tmp_path / "c.png", panels=figures.TRAIN_PANELS)
    assert (tmp_path / "c.png").stat().st_size > 10_000
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [
        "CNF-TI (PPO): mean ± 1 std of 2 seeds",
        "CNF-N (PPO): mean ± 1 std of 2 seeds",
        "NN (PPO): seed 2",
    ]
    legends, axes = boxes(fig)
    assert legends and not any(lg.overlaps(ax) for lg in legends for ax in axes)
    for ax, (_, ylabel) in zip(fig.axes, figures.TRAIN_PANELS, strict=True):
        assert ax.get_xlabel() == "env steps (×10⁶)" and ax.get_ylabel() == ylabel
        named = [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]
        assert len(named) == 3
        # the two curves at 0 coincide: their styles and marker positions differ
        a, b = named[0], named[1]
        np.testing.assert_array_equal(a.get_ydata(), b.get_ydata())
        assert a.get_linestyle() != b.get_linestyle() and a.get_marker() != b.get_marker()
        assert a.get_markevery() != b.get_markevery()
    assert fig.axes[1].get_xlim()[1] == pytest.approx(0.1, rel=0.1)  # 10^5 steps = 0.1 x 10^6


def test_report_names_curves_by_their_configuration(tmp_path: Path) -> None:
    """A report groups runs by run_label of their config.yaml: a linear-consensus run is not
    drawn as plain 'cnf_ti', and the legend sits below the three panels."""
    for i, (layers, seed) in enumerate([(2, 0), (2, 1), (0, 0)]):
        folder = tmp_path / f"run{i}"
        folder.mkdir()
        run = fake(seed, [0.1 * k for k in range(10)])
        report.runs.write_metrics_csv(
            folder / "metrics.csv",
            [{k: float(v[j]) for k, v in run.metrics.items()} for j in range(10)],
        )
        (folder / "config.yaml").write_text(
            f"seed: {seed}\npolicy: {{name: cnf_ti, kind: cnf_ti}}\nalgo: {{name: ppo}}\n"
            f"flow: {{layers: {layers}, axis_scale: false}}\n"
        )
        (folder / "final.json").write_text(f'{{"policy": "cnf_ti", "seed": {seed}}}')
    records = report.load_runs(tmp_path)
    labels = report.plot_learning_curves(records, tmp_path / "curves.png", "t")
    assert labels == [
        "CNF-TI (PPO): mean ± 1 std of 2 seeds",
        "linear consensus (PPO): seed 0",
    ]


def test_pointmass_figure_stops_at_the_precision_floor_and_has_a_key(tmp_path: Path) -> None:
    from cnfctl.config import compose
    from cnfctl.experiments import pointmass_demo as pm

    cfg = compose("pointmass", ["n=3", "steps=3000", "instances=2"])
    trajs = pm.simulate(cfg)
    fig = pm.plot(trajs, cfg, tmp_path / "pm.png")
    traj_ax, v_ax, err_ax = fig.axes
    V = trajs["base"].V.numpy()
    assert V[:, -1].min() < pm.PRECISION_FLOOR * V[:, 0].min()  # the data go below the floor
    for line, v in zip(v_ax.get_lines(), V, strict=True):
        y = np.asarray(line.get_ydata(), dtype=float)
        drawn = y[~np.isnan(y)]
        assert drawn.min() >= pm.PRECISION_FLOOR * v[0]  # ... the figure does not
        assert np.isnan(y[-1])
    assert v_ax.get_xlim() == err_ax.get_xlim()
    key = traj_ax.get_legend()
    assert [t.get_text() for t in key.get_texts()] == [
        "agent 1",
        "agent 2",
        "agent 3",
        "start",
        "end",
    ]
    assert "colour" in key.get_title().get_text()
    legends, axes = boxes(fig)
    assert not any(lg.overlaps(ax) for lg in legends for ax in axes)


def test_play_overlay_says_step_distance_and_success() -> None:
    from cnfctl.experiments.play import annotate

    frame = np.full((480, 640, 3), 255, dtype=np.uint8)
    out = annotate(frame, ["step 3/250", "distance 1.0 cm   peg in"], inserted=True)
    assert out.shape == frame.shape
    band = out[:40]
    assert (band == (20, 120, 40)).all(-1).mean() > 0.5  # a green band ...
    assert (band == 255).all(-1).any()  # ... with white text in it
    assert (out[60:] == frame[60:]).all()  # the scene below is untouched
    grey = annotate(frame, ["step 0/250"], inserted=False)
    assert (grey[:10] == (40, 40, 40)).all(-1).mean() > 0.5
