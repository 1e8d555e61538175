# @package _global_
# ars with the flow's axes in the order yxz (CNF-N's split (y | x, z), docs/method.md F6).
# Results: results/runs/cnf_n_yxz_ars, results/runs/cnf_ti_yxz_ars (levers plan, 10 seeds each); results/levers/order/.
defaults:
  - ars
  - _self_
flow:
  order: yxz
