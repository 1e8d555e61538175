# @package _global_
# The paper's PPO on linear consensus: the identity flow (flow.layers=0), the flow's ablation.
# Results: results/runs/linear (3 seeds).
defaults:
  - paper
  - _self_
flow:
  layers: 0
