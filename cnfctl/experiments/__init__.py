"""Experiments: sweeps and launchers, tuning, the study, Table I, playback, reports and demos.

Each module here is what one ``cnfctl`` command runs (docs/experiments.md); they build on the
learners (:mod:`cnfctl.learners`), the environments (:mod:`cnfctl.envs`) and the tracking
store (:mod:`cnfctl.tracking`).
"""
