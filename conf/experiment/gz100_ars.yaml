# @package _global_
# axis_ars from K = diag(1000, 1000, 100): a faster vertical start than linear_best's.
# Results: results/runs/cnf_ti_gz100_ars (levers plan, 10 seeds); results/levers/gains_z/.
defaults:
  - axis_ars
  - _self_
flow:
  axis_gains: [1000, 1000, 100]
