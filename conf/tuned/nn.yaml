# @package _global_
# Written by `cnfctl tune` (study 'nn', sqlite:///runs/tune/optuna.db).
# 24 trials (COMPLETE + PRUNED) of 100000 env steps (20 epoch(s)) each; best: trial 6, value 0.00992219
# (mean training success rate over the last 5 epochs + 1e-06 x return).
# 2026-12-13 17:55 UTC, commit 259a85e03673601fdfa93f11ac38a3b5c6029094. Use: cnfctl train tuned=nn
defaults:
- override /algo: ppo
- override /policy: nn
algo:
  sde_full_std: false
  learning_rate: 0.0016282566426989113
  log_std_init: -1.0040605840964685
  clip_range: 0.25530728076445797
  ent_coef: 1.4682043379470548e-06
  n_epochs: 10
  gae_lambda: 0.973588210634869
  use_sde: true
  sde_sample_freq: 250
policy:
  net_arch:
  - 64
  - 64
