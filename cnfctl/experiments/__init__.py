"""Experiments: what the ``cnfctl`` commands run (docs/experiments.md), one room an idea.

- :mod:`cnfctl.experiments.launch` — ``cnfctl train``: sweeps, launchers, one run as a job, a
  finished run's artifacts;
- :mod:`cnfctl.experiments.tune` — ``cnfctl tune``;
- :mod:`cnfctl.experiments.study` — ``cnfctl study``, restartable, and its pages;
- :mod:`cnfctl.experiments.evaluation` — Table I (``cnfctl eval-offsets``), the reference
  controllers, ``cnfctl eval-heldout``;
- :mod:`cnfctl.experiments.inspection` — ``play``, ``verify``, ``report``, the figures, ``ui``;
- :mod:`cnfctl.experiments.demos` — ``cnfctl demo``.

They build on the learners (:mod:`cnfctl.learners`), the environments (:mod:`cnfctl.envs`) and
the tracking store (:mod:`cnfctl.tracking`). Training (launch) imports neither Table I nor play
(tests/test_structure.py).
"""
