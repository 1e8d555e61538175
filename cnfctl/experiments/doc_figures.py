"""The example figures of docs/ and the README, drawn from committed files by the code that draws
them in a run: ``python -m cnfctl.experiments.doc_figures`` rewrites them (and the
``<name>.json`` figure spec beside each, :func:`cnfctl.experiments.figures.figure_spec`).

- ``docs/learning_curve.png``: the ``learning_curve.png`` a run folder gets
  (:func:`cnfctl.experiments.figures.plot_run`), here of the study's CNF-TI (ARS) seed 0;
- ``docs/pointmass.png``: ``cnfctl demo pointmass --n 4``'s figure (paper Fig. 4).

The study's figure, ``results/learning_curves.png``, is ``cnfctl study --report-only``'s.
"""

from __future__ import annotations

from pathlib import Path

from cnfctl import runs
from cnfctl.experiments.figures import plot_run, run_label
from cnfctl.runs import load_run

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
    from cnfctl.experiments import pointmass_demo as pm

    cfg = compose("pointmass", ["n=4"])
    pm.plot(pm.simulate(cfg), cfg, path, spec=True)
    return path


#: Each committed example figure and what draws it.
DOC_FIGURES = {
    Path("docs") / runs.CURVE: learning_curve,  # what learning_curve.png of a run looks like
    Path("docs/pointmass.png"): pointmass,
}


def main() -> None:
    """Rewrite every figure of :data:`DOC_FIGURES`."""
    for path, draw in DOC_FIGURES.items():
        print(draw(path))


if __name__ == "__main__":  # pragma: no cover
    main()
