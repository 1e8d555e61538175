# Search space of `cnfctl tune policy=nn` (cnfctl/experiments/tune/space.py): the same PPO knobs as the CNF policies'
# spaces, and the MLP's size instead of the flow's and the gains (which the NN policy does not use).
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
  policy.net_arch: {choices: [[16, 16], [32, 32], [64, 64], [32, 32, 32]]}
  algo.gae_lambda: {low: 0.9, high: 1.0}
  # exploration: white per-step noise (the paper's) or gSDE noise held for sde_sample_freq steps
  # (250 = a whole episode; see results/learning_check/EXPLORATION.md)
  algo.use_sde: {choices: [false, true]}
  algo.sde_sample_freq: {choices: [25, 250]}
