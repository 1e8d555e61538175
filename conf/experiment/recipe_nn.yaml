# @package _global_
# The recipe's learner for the NN baseline (no consensus gains): ars_normalized, stratified, wide.
# Results: results/runs/nn_recipe_ars (main plan, 10 seeds; results/README.md).
defaults:
  - ars_normalized
  - _self_
algo:
  starts: stratified
  validation_starts: wide
  select_epochs: 20
