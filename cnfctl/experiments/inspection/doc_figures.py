"""The example figures of docs/ and the README, drawn from committed files by the code that draws
them in a run: ``python -m cnfctl.experiments.inspection.doc_figures`` rewrites them (and the
``<name>.json`` figure spec beside each, :func:`cnfctl.experiments.drawing.figures.figure_spec`).

- ``docs/learning_curve.png``: the ``learning_curve.png`` a run folder gets
  (:func:`cnfctl.experiments.drawing.figures.plot_run`), here of the study's CNF-TI (ARS) seed 0;
- ``docs/pointmass.png``: ``cnfctl demo pointmass --n 4``'s figure (paper Fig. 4);
- every ``learning_curves.png`` that ``cnfctl report`` wrote into a folder of ``results/``
  (:data:`REPORT_FIGURES`), redrawn from the run folders committed below it, titled as its
  README's heading;
- ``results/references/time_to_insert.png`` (:mod:`cnfctl.experiments.inspection.time_to_insert`).

The study's figures, ``results/learning_curves.png`` and ``results/levers/learning_curves.png``,
are ``cnfctl study --report-only``'s.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from cnfctl import runs
from cnfctl.experiments.drawing.figures import plot_run, run_label
from cnfctl.runs import load_run, load_runs

#: The committed run that docs/learning_curve.png shows.
EXAMPLE_RUN = Path("results/runs/cnf_ti_ars/seed0")


def learning_curve(path: Path) -> Path:
    """``path``: :data:`EXAMPLE_RUN`'s learning curve as a run folder gets it, with its figure
    spec beside it."""
    rec = load_run(EXAMPLE_RUN)
    cfg = runs.RunFolder(EXAMPLE_RUN).read_config() or {}
    plot_run(rec, run_label(cfg), path, subtitle=f"from {EXAMPLE_RUN.as_posix()}", spec=True)
    return path


def pointmass(path: Path) -> Path:
    """``path``: ``cnfctl demo pointmass --n 4``'s figure (conf/pointmass.yaml's defaults)."""
    from cnfctl.config import compose
    from cnfctl.experiments.demos import pointmass_demo as pm

    cfg = compose("pointmass", ["n=4"])
    pm.plot(pm.simulate(cfg), cfg, path, spec=True)
    return path


#: The folders of results/ whose ``learning_curves.png`` is ``cnfctl report``'s figure of the run
#: folders below them.
REPORT_FOLDERS = (
    "axis_1e6",
    "learning_check",
    "learning_check_axis",
    "learning_check_gains",
    "learning_check_gsde",
    "levers/cma",
    "levers/cnf_n_2layers",
    "levers/damping/runs",
    "levers/flow_size/runs",
    "levers/gains_z_fixed/runs",
    "levers/ppo_fixed/runs",
    "levers/rank",
    "levers/recipe_cnf_n/runs",
    "levers/schedule",
    "levers/stratified",
    "levers/warm_start",
    "tune/confirm",
)


def report_title(folder: Path) -> str:
    """The title ``cnfctl report`` gave a folder's figure: its README's heading."""
    first = (folder / "README.md").read_text().splitlines()[0]
    return first.removeprefix("# ").strip()


def report_figure(path: Path, folder: Path) -> Path:
    """``path``: ``cnfctl report``'s figure of the run folders below ``folder`` (the committed
    ``learning_curves.png`` there), with its figure spec beside it."""
    from cnfctl.experiments.inspection.report import plot_learning_curves

    plot_learning_curves(load_runs(folder), path, report_title(folder))
    return path


def time_to_insert(path: Path) -> Path:
    """``path``: the time-to-insert plot of the committed episodes of results/."""
    from cnfctl.experiments.inspection import time_to_insert as tti

    tti.plot_from(Path("results"), path)
    return path


def _report(folder: str) -> Callable[[Path], Path]:
    return lambda path: report_figure(path, Path("results") / folder)


#: Each committed example figure and what draws it.
DOC_FIGURES: dict[Path, Callable[[Path], Path]] = {
    Path("docs") / runs.CURVE: learning_curve,  # what learning_curve.png of a run looks like
    Path("docs/pointmass.png"): pointmass,
    Path("results/references/time_to_insert.png"): time_to_insert,
    **{Path("results") / f / "learning_curves.png": _report(f) for f in REPORT_FOLDERS},
}


def main() -> None:
    """Rewrite every figure of :data:`DOC_FIGURES`."""
    for path, draw in DOC_FIGURES.items():
        print(draw(path))


if __name__ == "__main__":  # pragma: no cover
    main()
