# @package _global_
# ars with 2 flow layers (for CNF-N one more than the paper's).
# Results: results/levers/cnf_n_2layers/ (seed 0).
defaults:
  - ars
  - _self_
flow:
  layers: 2
