# `cnfctl report`: learning curves and tables from run folders or an MLflow experiment
# (cnfctl/experiments/inspection/report.py); the options are on the command line (`cnfctl report --help`),
# the store is the tracking group:  cnfctl report --experiment train tracking.uri=sqlite:///x.db
defaults:
  - report_schema   # the typed schema every value is checked against (cnfctl/schema/commands.py)
  - tracking: default
  - _self_
