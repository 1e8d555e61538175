"""Experiments: what the ``cnfctl`` commands run (docs/experiments.md), one room an idea.

- :mod:`cnfctl.experiments.launch` — ``cnfctl train``: sweeps, launchers, one run as a job, a
  finished run's artifacts;
- :mod:`cnfctl.experiments.tune` — ``cnfctl tune``;
- :mod:`cnfctl.experiments.study` — ``cnfctl study``, restartable, and its pages;
- :mod:`cnfctl.experiments.evaluation` — Table I (``cnfctl eval-offsets``), the reference
  controllers, ``cnfctl eval-heldout``;
- :mod:`cnfctl.experiments.inspection` — ``play``, ``verify``, ``report``, the committed
  figures, ``ui``;
- :mod:`cnfctl.experiments.demos` — ``cnfctl demo``;
- :mod:`cnfctl.experiments.drawing` — the figures, their names and colours, the annotated
  frames: what all of them draw with.

They build on the learners (:mod:`cnfctl.learners`), the environments (:mod:`cnfctl.envs`) and
the tracking store (:mod:`cnfctl.tracking`). Training (launch) imports neither Table I nor
inspection (tests/test_structure.py).
"""
