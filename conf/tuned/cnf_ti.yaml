# @package _global_
# Written by `cnfctl tune` (study 'cnf_ti', sqlite:///runs/tune/optuna.db).
# 24 trials (COMPLETE + PRUNED) of 100000 env steps (20 epoch(s)) each; best: trial 19, value 0.429961
# (mean training success rate over the last 5 epochs + 1e-06 x return).
# 2026-12-13 17:55 UTC, commit 259a85e03673601fdfa93f11ac38a3b5c6029094. Use: cnfctl train tuned=cnf_ti
defaults:
- override /algo: ppo
- override /policy: cnf_ti
algo:
  sde_full_std: false
  learning_rate: 2.0463747875371658e-05
  log_std_init: -0.12271516468169996
  clip_range: 0.08436503501288849
  ent_coef: 0.0029031710002195257
  n_epochs: 10
  gae_lambda: 0.9677609005090588
  use_sde: true
  sde_sample_freq: 25
controller:
  stiffness: 125.55950851556906
  damping: 22.03495107842825
  damping_kind: flow
  saturation: null
flow:
  layers: 3
  hidden: 32
