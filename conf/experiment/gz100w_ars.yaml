# @package _global_
# gz100s_ars validated on the widest lateral gaps too, over the 20 latest snapshots.
# Results: results/runs/cnf_ti_gz100w_ars (levers plan, 10 seeds); results/levers/wide_selection/.
defaults:
  - gz100s_ars
  - _self_
algo:
  validation_starts: wide
  select_epochs: 20
