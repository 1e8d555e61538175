# @package _global_
# axis_ars from the reference linear_best's gains K = diag(1000, 1000, 50) (flow.axis_gains).
# Results: results/runs/cnf_ti_gains_ars (levers plan, 10 seeds); results/levers/gains/.
defaults:
  - axis_ars
  - _self_
flow:
  axis_gains: [1000, 1000, 50]
