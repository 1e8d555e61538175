# @package _global_
# axis_ars whose first 20 updates perturb only the per-axis scale (algo.warm_start_epochs).
# Results: results/levers/warm_start/ (seeds 0, 1).
defaults:
  - axis_ars
  - _self_
algo:
  warm_start_epochs: 20
