# @package _global_
# gz100_ars with the update starts and the validation stratified over the start square's 16 cells.
# Results: results/runs/cnf_ti_gz100s_ars (levers plan, 10 seeds); results/levers/gains_z_stratified/.
defaults:
  - gz100_ars
  - _self_
algo:
  starts: stratified
  validation_starts: stratified
