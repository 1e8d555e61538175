# @package _global_
# Exploration as the paper has it (docs/learning.md): white Gaussian noise per step with a state-independent learned
# std (algo.log_std_init), i.e. the algo defaults of conf/algo/ppo.yaml unchanged.
