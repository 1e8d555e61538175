# @package _global_
# ppo_fixed with exploration held per episode: random consensus gains (exploration=gains).
# Results: results/levers/ppo_fixed/ (fresh seeds).
defaults:
  - ppo_fixed
  - override /exploration: gains
  - _self_
