# @package _global_
# ars with a learned per-axis scale in front of the couplings (flow.axis_scale, docs/method.md F4).
# Results: results/runs/axis_ars (levers plan, 3 seeds).
defaults:
  - ars
  - _self_
flow:
  axis_scale: true
