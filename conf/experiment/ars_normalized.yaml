# @package _global_
# ars with ARS V2's running observation statistics (for the NN baseline).
# Results: results/runs/nn_ars (levers plan, 10 seeds).
defaults:
  - ars
  - _self_
algo:
  normalize_observations: true
