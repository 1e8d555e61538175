# @package _global_
# Separable CMA-ES over ARS's parameters, with its rollouts, budget and selection.
# Results: results/levers/cma/ (seeds 0, 1).
defaults:
  - override /algo: cma
  - _self_
algo:
  select: best
