# @package _global_
# The recipe with the flow's axes in the order yxz (CNF-N's split (y | x, z)).
# Results: none committed yet (CNF-N under the recipe's learner settings; docs/learning.md).
defaults:
  - recipe
  - _self_
flow:
  order: yxz
