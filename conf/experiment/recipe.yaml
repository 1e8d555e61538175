# @package _global_
# The recipe: ARS on the paper's flow from fixed consensus gains K = diag(1000, 1000, 150).
# Results: results/runs/cnf_ti_fixed_kz150_ars (CNF-TI, 10 of 10 seeds; results/README.md).
defaults:
  - fixed_gains_ars
  - _self_
flow:
  axis_gains: [1000, 1000, 150]
