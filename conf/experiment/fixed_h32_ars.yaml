# @package _global_
# fixed_gains_ars with couplings 32 wide instead of the paper's 16.
# Results: results/levers/flow_size/ (seeds 100-102).
defaults:
  - fixed_gains_ars
  - _self_
flow:
  hidden: 32
