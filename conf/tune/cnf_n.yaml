# Search space of `cnfctl tune policy=cnf_n` (cnfctl/experiments/tune/space.py). Keys are training config keys
# (algo.*, controller.*, flow.*, policy.*); each is a range or a list of choices:
#   KEY: {low: A, high: B}               float, uniform      (add `log: true` for log-uniform)
#   KEY: {low: A, high: B, type: int}    integer             (`step: S` for a grid)
#   KEY: {choices: [a, b, c]}            categorical (numbers, strings, booleans, lists)
# Budgets (trials, env steps) are in conf/tune.yaml, the same for every policy.
params:
  algo.learning_rate: {low: 1.0e-5, high: 3.0e-3, log: true}
  algo.log_std_init: {low: -2.0, high: 1.0}
  algo.clip_range: {low: 0.05, high: 0.3}
  algo.ent_coef: {low: 1.0e-6, high: 1.0e-2, log: true}
  algo.n_epochs: {choices: [5, 10, 20]}
  controller.stiffness: {low: 30.0, high: 500.0, log: true}
  controller.damping: {low: 2.0, high: 40.0, log: true}
  controller.damping_kind: {choices: [constant, flow]}
  flow.layers: {choices: [1, 2, 3, 4]}
  flow.hidden: {choices: [8, 16, 32]}
  algo.gae_lambda: {low: 0.9, high: 1.0}
  # exploration: white per-step noise (the paper's) or gSDE noise held for sde_sample_freq steps
  # (250 = a whole episode; see results/learning_check/EXPLORATION.md)
  algo.use_sde: {choices: [false, true]}
  algo.sde_sample_freq: {choices: [25, 250]}
  controller.saturation: {choices: [null, 10.0]}
