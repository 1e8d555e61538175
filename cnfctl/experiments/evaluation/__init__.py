"""Evaluating finished runs and the reference controllers (docs/experiments.md, "Table I" and
"Held-out starts").

- :mod:`~cnfctl.experiments.evaluation.evaluate` — ``cnfctl eval-offsets``: Table I, the
  success rate per policy and start offset;
- :mod:`~cnfctl.experiments.evaluation.offsets_table` — its text (table.md);
- :mod:`~cnfctl.experiments.evaluation.offsets_reuse` — the earlier table's episodes it may read
  back;
- :mod:`~cnfctl.experiments.evaluation.references` — the reference controllers of
  conf/references.yaml as "policies";
- :mod:`~cnfctl.experiments.evaluation.heldout_eval` — ``cnfctl eval-heldout``: held-out starts
  of finished runs and references.

The episodes themselves are run by :mod:`cnfctl.learners.heldout`, which the training loop
uses for its final held-out evaluation (a learner may not import this layer).
"""
