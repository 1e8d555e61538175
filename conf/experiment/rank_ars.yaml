# @package _global_
# ars with the update on the centered ranks of the returns (algo.fitness=rank).
# Results: results/levers/rank/ (seeds 11, 100).
defaults:
  - ars
  - _self_
algo:
  fitness: rank
