# @package _global_
# ppo_fixed with exploration held per episode: random consensus gains (exploration=gains).
# Results: none committed yet (a lever of docs/learning.md, "Why white-noise PPO stays at its prior").
defaults:
  - ppo_fixed
  - override /exploration: gains
  - _self_
