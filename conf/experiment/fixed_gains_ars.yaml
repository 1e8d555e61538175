# @package _global_
# gz100w_ars with the per-axis scale fixed: the paper's flow from K = diag(1000, 1000, 100).
# Results: results/runs/cnf_ti_fixed_gains_ars (levers plan, 10 seeds); results/levers/fixed_gains/.
defaults:
  - gz100w_ars
  - _self_
algo:
  search: couplings
