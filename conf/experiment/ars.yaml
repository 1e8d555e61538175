# @package _global_
# ARS (parameter-space search) from the paper's start, reporting the best validated snapshot.
# Results: results/runs/cnf_ti_ars (main plan), results/runs/cnf_n_ars (levers plan; 10 seeds each).
defaults:
  - override /algo: ars
  - _self_
algo:
  select: best
