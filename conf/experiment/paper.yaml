# @package _global_
# The paper's setting: PPO at the published hyperparameters, white noise, k = 100 on every axis.
# Results: results/runs/cnf_ti, results/runs/cnf_n (10 seeds each).
defaults:
  - override /algo: ppo
  - _self_
