# `cnfctl ui`: the MLflow UI on the project's store (cnfctl/experiments/inspection/ui.py).
#   cnfctl ui tracking.uri=sqlite:///results/mlflow.db port=5001
defaults:
  - tracking: default
  - _self_

port: 5000     # on 127.0.0.1 only; given as port=N (there is no --port)
