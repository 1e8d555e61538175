"""Launching training runs (docs/experiments.md, "Sweeps and launchers").

- :mod:`~cnfctl.experiments.launch.sweep` — ``cnfctl train``: validate, create the tracked runs,
  fan them out, summarize;
- :mod:`~cnfctl.experiments.launch.naming` — the runs' names and the tags they are filtered and
  grouped by;
- :mod:`~cnfctl.experiments.launch.launchers` — how the jobs run: serial, local processes;
- :mod:`~cnfctl.experiments.launch.slurm` — or as Slurm jobs (submitit), requeued at time limits;
- :mod:`~cnfctl.experiments.launch.job` — the job itself, one run: the training loop and its
  tracking;
- :mod:`~cnfctl.experiments.launch.artifacts` — a finished run's learning curve and rollout GIF.
"""
