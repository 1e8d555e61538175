# @package _global_
# The paper's PPO from the recipe's start: fixed consensus gains K = diag(1000, 1000, 150).
# Results: none committed yet (a lever of docs/learning.md, "Why white-noise PPO stays at its prior").
defaults:
  - paper
  - _self_
flow:
  axis_scale: true
  axis_gains: [1000, 1000, 150]
algo:
  search: couplings
