# `cnfctl train`: train a CNF-TI, CNF-N or NN policy on the dual-arm peg-in-hole task (docs/learning.md).
#
#   cnfctl train policy=cnf_ti seed=0..9           # the best verified setting of CNF-TI (preset recipe)
#   cnfctl train +experiment=paper policy=cnf_ti   # the paper's setting: PPO, published hyperparameters
#   cnfctl train policy=cnf_n,cnf_ti,nn seed=0..9 launcher=local launcher.jobs=2  # 30 runs
#
# A preset (conf/experiment/NAME.yaml, `+experiment=NAME`) is a named setting of the groups below;
# without one (and without algo=), the preset that `presets` names for the policy is composed. The policy
# file is composed after `flow` and `controller`, so it can set their values (`# @package _global_`);
# the preset after all groups; anything on the command line wins over all of them.
defaults:
  - train_schema   # the typed schema every value is checked against (cnfctl/schema/)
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
# The preset that `cnfctl train` composes when the command line names neither a preset
# (`+experiment=NAME`) nor a learner (`algo=NAME`: that learner at its defaults, e.g. algo=ppo is
# the paper's setting) nor a `tuned=` setting: the best verified setting of each policy
# (results/README.md). The groups above are the paper's setting (+experiment=paper).
presets:
  cnf_ti: recipe
  cnf_n: recipe_yxz
  nn: recipe_nn
