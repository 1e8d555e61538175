# @package _global_
# The recipe with the flow's axes in the order yxz (CNF-N's split (y | x, z)).
# Results: results/runs/cnf_n_yxz_fixed_kz150_ars (CNF-N, main plan); results/levers/recipe_cnf_n/.
defaults:
  - recipe
  - _self_
flow:
  order: yxz
