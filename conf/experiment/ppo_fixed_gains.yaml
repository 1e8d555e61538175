# @package _global_
# ppo_fixed with exploration held per episode: random consensus gains (exploration=gains).
# Results: results/levers/ppo_fixed/ (fresh seeds); results/runs/cnf_ti_fixed_kz150_gains_ppo (main plan).
defaults:
  - ppo_fixed
  - override /exploration: gains
  - _self_
