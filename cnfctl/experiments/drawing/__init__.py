"""What the figures and GIFs are drawn with, below every command that draws one (launch,
study, inspection, demos).

- :mod:`~cnfctl.experiments.drawing.figures` — learning-curve figures, their figure specs, the
  human names of runs;
- :mod:`~cnfctl.experiments.drawing.palette` — the one table of display names, one colour each
  in every figure;
- :mod:`~cnfctl.experiments.drawing.overlay` — the annotated frames of ``play.gif`` and of a
  run's ``rollout.gif``.

Training imports them (a finished run's artifacts, :mod:`cnfctl.experiments.launch.artifacts`):
they import no other room of :mod:`cnfctl.experiments`.
"""
