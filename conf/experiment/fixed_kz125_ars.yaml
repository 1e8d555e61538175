# @package _global_
# fixed_gains_ars with k_z = 125 (K = diag(1000, 1000, 125), fixed).
# Results: results/levers/gains_z_fixed/ (seeds 100-102).
defaults:
  - fixed_gains_ars
  - _self_
flow:
  axis_gains: [1000, 1000, 125]
