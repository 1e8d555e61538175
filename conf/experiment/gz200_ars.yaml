# @package _global_
# gz100_ars with k_z = 200.
# Results: results/levers/gains_z/ (seed 0).
defaults:
  - gz100_ars
  - _self_
flow:
  axis_gains: [1000, 1000, 200]
