"""The figures on their data, through matplotlib's objects (not pixels): curve names, legends
that hide no data, axis labels, curves at the same values that stay distinguishable, the
point-mass figure's precision floor and key, and play's frame overlay."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cnfctl.experiments.drawing import figures, palette
from cnfctl.experiments.inspection import doc_figures, report
from cnfctl.experiments.study import study
from cnfctl.runs import load_runs

REPO = Path(__file__).resolve().parent.parent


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
    data_axes = [ax for ax in fig.axes if ax.axison]
    (legend,) = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    assert [t.get_text() for t in legend.get_texts()] == [
        "CNF-TI (PPO): mean ± 1 std of 2 seeds",
        "CNF-N (PPO): mean ± 1 std of 2 seeds",
        "NN (PPO): seed 2",
    ]
    (key,) = fig.legends  # what the line widths and the band mean
    texts = [t.get_text() for t in key.get_texts()]
    assert texts[:3] == [
        "thick: mean, smoothed over 5 points",
        "thin: mean, raw",
        "band: ±1 std over seeds",
    ]
    legends, axes = boxes(fig)
    data_boxes = [ax.get_window_extent() for ax in data_axes]
    assert legends and not any(lg.overlaps(ax) for lg in legends for ax in data_boxes)
    del axes
    for ax, (_, ylabel) in zip(data_axes, figures.TRAIN_PANELS, strict=True):
        assert ax.get_xlabel() == "env steps" and ax.get_title() == f"PPO: {ylabel}"
        named = [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]
        assert len(named) == 3
        # the two curves at 0 coincide: their styles and marker positions differ
        a, b = named[0], named[1]
        np.testing.assert_array_equal(a.get_ydata(), b.get_ydata())
        assert a.get_linestyle() != b.get_linestyle() and a.get_marker() != b.get_marker()
        assert a.get_markevery() != b.get_markevery()
        assert [ln.get_color() for ln in named] == [
            palette.colour(label) for label in groups
        ]  # the palette's colours, the same in every figure
    assert data_axes[1].get_xlim()[1] == pytest.approx(1e5, rel=0.1)  # 20 epochs x 5000 steps


def test_learners_get_a_row_each_on_the_same_axes(tmp_path: Path) -> None:
    """PPO and ARS curves in two rows whose return axes are the same and span the smoothed
    means, not a band: one wide band (an outlier seed) does not set the scale."""
    wild = fake(1, [0.0] * 20, ret=-40.0)
    wild.metrics["eval_return"] = np.where(np.isnan(wild.metrics["eval_return"]), np.nan, -400.0)
    groups = {
        "CNF-TI (ARS)": [fake(0, [0.5] * 20, ret=-30.0)],
        "NN (PPO)": [fake(0, [0.0] * 20, ret=-60.0), wild],  # mean -230 with a huge std
        "CNF-TI (PPO)": [fake(0, [0.1] * 20, ret=-41.0)],
    }
    fig = figures.plot_curves(groups, tmp_path / "s.png")
    ret_ppo, suc_ppo, leg_ppo, ret_ars, suc_ars, leg_ars = fig.axes
    assert ret_ppo.get_title().startswith("PPO") and ret_ars.get_title().startswith("ARS")
    assert ret_ppo.get_ylim() == ret_ars.get_ylim() and suc_ppo.get_ylim() == suc_ars.get_ylim()
    lo, hi = ret_ppo.get_ylim()
    assert lo == pytest.approx(-230 - 0.12 * 200) and hi == pytest.approx(-30 + 0.12 * 200)
    assert [t.get_text() for t in leg_ars.get_legend().get_texts()] == ["CNF-TI (ARS): seed 0"]
    assert figures.RETURN_NOTE in [t.get_text() for t in fig.legends[0].get_texts()]
    spec = figures.figure_spec(fig, tmp_path / "s.png")
    assert spec == json.loads((tmp_path / "s.json").read_text())  # written beside the PNG


def test_a_short_run_s_ticks_do_not_overlap(tmp_path: Path) -> None:
    """A 3-epoch run of 100 env steps each: the env-steps ticks (engineering notation) stay
    apart, the title is the run's reader name and seed, the legend says thin from thick."""
    run = fake(0, [0.0, 0.5, 1.0])
    run.metrics["env_steps"] = np.array([100.0, 200.0, 300.0])
    fig = figures.plot_run(run, "CNF-TI (PPO)", tmp_path / "r.png", "train.epochs=3")
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    ax = fig.axes[1]
    labels = [t for t in ax.get_xticklabels() if t.get_text() and t.get_visible()]
    assert len(labels) >= 3
    extents = [t.get_window_extent(renderer) for t in labels]
    assert not any(a.overlaps(b) for i, a in enumerate(extents) for b in extents[i + 1 :])
    assert all(len(t.get_text()) <= 5 for t in labels)  # "100", "150", ... not 0.000100
    assert fig._suptitle.get_text() == "CNF-TI (PPO), seed 0"
    assert fig.axes[0].get_title() == "train.epochs=3"
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [
        "training episodes, per epoch",
        "training episodes, smoothed over 3 epochs",
        "deterministic evaluation",
    ]
    from PIL import Image

    with Image.open(tmp_path / "r.png") as im:
        width, height = im.size
    assert 800 <= width <= 1300 and 600 <= height <= 900  # readable at preview size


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
    records = load_runs(tmp_path)
    labels = report.plot_learning_curves(records, tmp_path / "curves.png", "t")
    assert labels == [
        "CNF-TI (PPO): mean ± 1 std of 2 seeds",
        "linear consensus (PPO): seed 0",
    ]


def test_pointmass_figure_stops_at_the_precision_floor_and_has_a_key(tmp_path: Path) -> None:
    from cnfctl.config import compose
    from cnfctl.experiments.demos import pointmass_demo as pm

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
    t = trajs["base"].t.numpy()
    floor_at = max(t[np.flatnonzero(v < pm.PRECISION_FLOOR * v[0])[0]] for v in V)
    assert floor_at < v_ax.get_xlim()[1] <= 1.2 * floor_at < t[-1]  # cropped to the floor
    assert traj_ax.get_xlabel() == "$x_1$ [m]" and traj_ax.get_ylabel() == "$x_2$ [m]"
    assert v_ax.get_xlabel() == "t [s]"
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
    from cnfctl.experiments.drawing.overlay import annotate

    frame = np.full((480, 640, 3), 255, dtype=np.uint8)
    out = annotate(frame, ["step 3/250", "distance 1.0 cm   peg in"], inserted=True)
    assert out.shape == frame.shape
    band = out[:40]
    assert (band == (20, 120, 40)).all(-1).mean() > 0.5  # a green band ...
    assert (band == 255).all(-1).any()  # ... with white text in it
    assert (out[60:] == frame[60:]).all()  # the scene below is untouched
    grey = annotate(frame, ["step 0/250"], inserted=False)
    assert (grey[:10] == (40, 40, 40)).all(-1).mean() > 0.5


def _same_spec(drawn: dict, committed: dict) -> None:
    """Two figure specs agree: sizes, texts and legends exactly, axis limits to 1e-3."""
    assert drawn["size_px"] == committed["size_px"]
    assert drawn["title"] == committed["title"] and drawn["legends"] == committed["legends"]
    assert len(drawn["axes"]) == len(committed["axes"])
    for a, b in zip(drawn["axes"], committed["axes"], strict=True):
        limits = ("xlim", "ylim")
        assert {k: v for k, v in a.items() if k not in limits} == {
            k: v for k, v in b.items() if k not in limits
        }
        for k in limits:
            assert a.get(k, [0, 0]) == pytest.approx(b.get(k, [0, 0]), abs=1e-3), k


def _png_size(path: Path) -> list[int]:
    from PIL import Image

    with Image.open(path) as im:
        return list(im.size)


#: The study's figures, drawn by `cnfctl study --report-only` (checked below).
STUDY_FIGURES = {"results/learning_curves.png", "results/levers/learning_curves.png"}
#: Committed figures the tests cannot redraw, and why; they have no figure spec.
NOT_REDRAWN = {
    "docs/runs_table.png": "a screenshot of cnfctl ui (docs/runs_table_screenshot.py)",
    "results/references/plus_z_p025_cnf_ti_ars.png": "a rollout trace (scripts/plus_z_trace.py)",
    "results/references/plus_z_p030_cnf_ti_ars.png": "a rollout trace (scripts/plus_z_trace.py)",
    "results/tune/cnf_ti/importance.png": "needs the Optuna store, which is not committed",
    "results/tune/nn/importance.png": "needs the Optuna store, which is not committed",
}
#: Figures whose curves are policies: every curve name starts with a display name.
POLICY_CURVES = ("learning_curves.png", "time_to_insert.png")


def _committed_pngs() -> set[str]:
    return {
        p.relative_to(REPO).as_posix()
        for pattern in ("docs/*.png", "results/**/*.png")
        for p in REPO.glob(pattern)
    }


def test_every_committed_figure_is_checked() -> None:
    """Each committed PNG is redrawn by a test (docs/ and report figures, the study's) or named
    with the reason it cannot be."""
    drawn = {p.as_posix() for p in doc_figures.DOC_FIGURES}
    assert _committed_pngs() == drawn | STUDY_FIGURES | set(NOT_REDRAWN)


@pytest.mark.parametrize("name", sorted(_committed_pngs() - set(NOT_REDRAWN)))
def test_committed_figures_can_be_read(name: str) -> None:
    """Every redrawn figure: at most 6 curves a panel, no two alike, and in the figures of
    policies each curve named by the one table of display names (palette.DISPLAY_NAMES)."""
    spec = json.loads(figures.spec_path(REPO / name).read_text())
    for ax in spec["axes"]:
        series = ax.get("series", [])
        assert len(series) <= figures.MAX_SERIES, (name, ax.get("title"))
        assert len(series) == len(set(series)), (name, ax.get("title"))
        if name.endswith(POLICY_CURVES):
            bad = [s for s in series if not palette.is_display_label(s.split(": ")[0])]
            assert not bad, (name, bad)


@pytest.mark.parametrize("name", sorted(p.as_posix() for p in doc_figures.DOC_FIGURES))
def test_committed_doc_figures_are_what_the_code_draws(
    name: str, tmp_path: Path, monkeypatch
) -> None:
    """The figures of docs/, of `cnfctl report` in results/ and the time-to-insert plot,
    redrawn from the committed files by their code: the same size and figure spec (not
    pixels)."""
    monkeypatch.chdir(REPO)  # the drawers read results/ and docs/ as the command line does
    committed = REPO / name
    drawn = doc_figures.DOC_FIGURES[Path(name)](tmp_path / Path(name).name)
    spec = json.loads(figures.spec_path(drawn).read_text())
    _same_spec(spec, json.loads(figures.spec_path(committed).read_text()))
    assert _png_size(committed) == spec["size_px"]


def test_committed_study_figure_is_what_the_study_draws(tmp_path: Path) -> None:
    """results/learning_curves.png (and the levers', results/levers/learning_curves.png) are
    `cnfctl study --report-only`'s: redrawn into another folder, the same size and figure spec;
    a row per group of the page."""
    import sys

    from conftest import run_command

    proc = run_command(
        [sys.executable, "-m", "cnfctl.cli", "study", "--report-only", "--out", str(tmp_path)],
        cwd=REPO, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    committed = REPO / "results" / "learning_curves.png"
    spec = json.loads((tmp_path / "learning_curves.json").read_text())
    _same_spec(spec, json.loads(figures.spec_path(committed).read_text()))
    assert _png_size(committed) == spec["size_px"] == _png_size(tmp_path / "learning_curves.png")
    titles = [a["title"] for a in spec["axes"] if "title" in a]
    cfg, _ = study.load_config([])
    assert titles == [
        f"{g['title']}: {metric}" for g in cfg["groups"] for metric in ("return", "success rate")
    ]  # a row per group of the page, in its order
    levers = json.loads((tmp_path / "levers" / "learning_curves.json").read_text())
    _same_spec(
        levers, json.loads((REPO / "results" / "levers" / "learning_curves.json").read_text())
    )
    assert (tmp_path / "README.md").read_text() == (REPO / "results" / "README.md").read_text()


def test_run_label_names_the_start_gains() -> None:
    """Runs started from given per-axis gains (flow.axis_gains) are not drawn as the plain
    axis-scale variant; with the scale not searched (algo.search=couplings) the gains are fixed."""
    from cnfctl.experiments.drawing.figures import run_label

    cfg = {"policy": {"kind": "cnf_ti"}, "algo": {"name": "ars"}}
    axis = {"layers": 2, "axis_scale": True, "axis_gains": None}
    assert run_label({**cfg, "flow": axis}) == "CNF-TI (ARS, axis scale)"
    started = {**axis, "axis_gains": [1000.0, 1000.0, 50.0]}
    assert (
        run_label({**cfg, "flow": started})
        == "CNF-TI (ARS, axis scale, from K = diag(1000, 1000, 50))"
    )
    fixed = {**cfg, "algo": {"name": "ars", "search": "couplings"}, "flow": started}
    assert run_label(fixed) == "CNF-TI (ARS, fixed K = diag(1000, 1000, 50))"
