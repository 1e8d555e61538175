# `cnfctl report`: learning curves and tables from run folders or an MLflow experiment
# (cnfctl/experiments/inspection/report.py); the options are on the command line (`cnfctl report --help`),
# the store is the tracking group:  cnfctl report --experiment train tracking.uri=sqlite:///x.db
defaults:
  - tracking: default
  - _self_
