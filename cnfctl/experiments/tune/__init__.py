"""Hyper-parameter search with Optuna (docs/experiments.md, "Tuning").

- :mod:`~cnfctl.experiments.tune.tune` — ``cnfctl tune``: the study, its trials, the report;
- :mod:`~cnfctl.experiments.tune.space` — the search spaces (conf/tune/space/);
- :mod:`~cnfctl.experiments.tune.report` — what a finished study writes.
"""
