# @package _global_
# PPO with the settings `cnfctl tune` found for the NN baseline (conf/tuned/nn.yaml).
# Results: results/runs/nn (10 seeds); the tune: results/tune/.
defaults:
  - paper
  - override /tuned: nn
  - _self_
