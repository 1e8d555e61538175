# @package _global_
# The paper's PPO from the recipe's start: fixed consensus gains K = diag(1000, 1000, 150).
# Results: results/levers/ppo_fixed/ (fresh seeds).
defaults:
  - paper
  - _self_
flow:
  axis_scale: true
  axis_gains: [1000, 1000, 150]
algo:
  search: couplings
