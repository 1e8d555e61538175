# @package _global_
# ars on the per-axis scale alone: linear consensus with learned diagonal gains.
# Results: results/runs/diag_ars (levers plan, 3 seeds).
defaults:
  - axis_ars
  - _self_
flow:
  layers: 0
