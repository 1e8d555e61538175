# @package _global_
# The identity flow (flow.layers=0) under ARS: linear consensus k = 100, nothing to search.
# Results: results/runs/linear_ars (3 seeds), the ablation beside the recipe.
defaults:
  - override /algo: ars
  - _self_
flow:
  layers: 0
