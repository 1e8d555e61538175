"""The study's plans (conf/study.yaml, conf/levers.yaml; docs/experiments.md, "The study").

- :mod:`~cnfctl.experiments.study.study` — ``cnfctl study``: a plan's entries, restartable,
  exported into results/;
- :mod:`~cnfctl.experiments.study.plan` — a plan's entries (presets) and seeds, each run's
  config, and what a sitting does with each run;
- :mod:`~cnfctl.experiments.study.readme` — the page it writes beside the results.
"""
