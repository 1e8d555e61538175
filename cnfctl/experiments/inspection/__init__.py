"""Looking at runs: playback, verification, reports, figures and the MLflow UI.

- :mod:`~cnfctl.experiments.inspection.play` — ``cnfctl play``: deterministic rollouts, a GIF;
- :mod:`~cnfctl.experiments.inspection.overlay` — the annotated frames of ``play.gif`` and of a
  run's ``rollout.gif``;
- :mod:`~cnfctl.experiments.inspection.verify` — ``cnfctl verify``: a run retrained and
  re-evaluated against its files;
- :mod:`~cnfctl.experiments.inspection.report` — ``cnfctl report``: learning curves and tables
  from run folders;
- :mod:`~cnfctl.experiments.inspection.figures` and
  :mod:`~cnfctl.experiments.inspection.palette` — the figures, the human names of runs, the one
  table of display names and colours;
- :mod:`~cnfctl.experiments.inspection.doc_figures` and
  :mod:`~cnfctl.experiments.inspection.time_to_insert` — the committed figures;
- :mod:`~cnfctl.experiments.inspection.ui` — ``cnfctl ui``.

Training imports figures, palette and overlay (a finished run's artifacts): this file imports
nothing, so that doing so loads no more of the room.
"""
