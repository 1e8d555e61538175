# @package _global_
# gz100s_ars with the step size and the perturbation decaying over the budget.
# Results: results/runs/cnf_ti_gz100s_sched_ars (levers plan, 10 seeds); results/levers/gains_z_stratified/.
defaults:
  - gz100s_ars
  - _self_
algo:
  lr_final: 0.2
  delta_std_final: 0.5
