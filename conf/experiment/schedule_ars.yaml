# @package _global_
# ars with the step size and the perturbation decaying over the budget.
# Results: results/levers/schedule/ (seeds 1, 5, 11).
defaults:
  - ars
  - _self_
algo:
  lr_final: 0.2
  delta_std_final: 0.5
