"""Looking at runs: playback, verification, reports, the committed figures and the MLflow UI.

- :mod:`~cnfctl.experiments.inspection.play` — ``cnfctl play``: deterministic rollouts, a GIF;
- :mod:`~cnfctl.experiments.inspection.verify` — ``cnfctl verify``: a run retrained and
  re-evaluated against its files;
- :mod:`~cnfctl.experiments.inspection.report` — ``cnfctl report``: learning curves and tables
  from run folders;
- :mod:`~cnfctl.experiments.inspection.doc_figures` and
  :mod:`~cnfctl.experiments.inspection.time_to_insert` — the committed figures;
- :mod:`~cnfctl.experiments.inspection.ui` — ``cnfctl ui``.

They draw with :mod:`cnfctl.experiments.drawing`; training imports nothing of this room
(tests/test_structure.py).
"""
