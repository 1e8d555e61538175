# `cnfctl ui`: the MLflow UI on the project's store (cnfctl/experiments/inspection/ui.py).
#   cnfctl ui tracking.uri=sqlite:///results/mlflow.db port=5001
defaults:
  - ui_schema   # the typed schema every value is checked against (cnfctl/schema/commands.py)
  - tracking: default
  - _self_

port: 5000     # on 127.0.0.1 only; given as port=N (there is no --port)
