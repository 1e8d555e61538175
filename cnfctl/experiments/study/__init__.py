"""The study (conf/study.yaml; docs/experiments.md, "The study").

- :mod:`~cnfctl.experiments.study.study` — ``cnfctl study``: its entries, restartable, exported
  into results/;
- :mod:`~cnfctl.experiments.study.plan` — its entries and seeds, each run's config, and what a
  sitting does with each run;
- :mod:`~cnfctl.experiments.study.readme` — the README it writes beside the results.
"""
