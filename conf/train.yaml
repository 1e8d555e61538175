# `cnfctl train`: PPO on the dual-arm peg-in-hole task with a CNF-N, CNF-TI or NN policy (docs/learning.md).
#
#   cnfctl train                                   # CNF-TI, seed 0, the published budget
#   cnfctl train policy=cnf_n,cnf_ti,nn seed=0..9  # the study: 30 runs (cross product)
#   cnfctl train seed=0..3 launcher=local launcher.jobs=2
#
# The policy file is composed after `flow` and `controller`, so it can set their values
# (`# @package _global_`); anything on the command line wins over all of them.
defaults:
  - flow: default
  - controller: default
  - policy: cnf_ti
  - env: dual_arm
  - train: default
  - algo: ppo            # algo=ars: parameter-space search (conf/algo/ars.yaml; it sets its epoch)
  - exploration: white   # exploration=gains: held random-gain exploration, PPO (conf/exploration/)
  - tracking: default
  - launcher: serial
  - tuned: null   # tuned=cnf_ti: the settings `cnfctl tune` wrote to conf/tuned/cnf_ti.yaml
  - _self_

seed: 0              # PPO(seed=...), torch/numpy seeds, and the env seeds (see conf/train/default.yaml)
experiment: train    # MLflow experiment; run folders go to <train.out>/<experiment>/<run_id>/
