# @package _global_
# ars with the update starts and the validation stratified over the start square's 16 cells.
# Results: results/levers/stratified/ (one seed per policy).
defaults:
  - ars
  - _self_
algo:
  starts: stratified
  validation_starts: stratified
