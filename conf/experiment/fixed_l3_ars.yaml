# @package _global_
# fixed_gains_ars with 3 flow layers instead of the paper's 2.
# Results: results/levers/flow_size/ (seeds 100-102).
defaults:
  - fixed_gains_ars
  - _self_
flow:
  layers: 3
