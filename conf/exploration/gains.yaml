# @package _global_
# Exploration by random consensus gains (CNF policies; not in the paper): gSDE on the relative
# position of the two objects, its exploration matrix held for a whole episode, so every episode
# runs the mean controller plus a random linear feedback f = theta (p_s - p_p) / 0.05 m that
# vanishes at consensus, plus 0.5 N of white noise per step, and two value-only epochs first. With a
# per-axis-scale flow (flow.layers=0 flow.axis_scale=true) CNF-TI learns on every seed tried
# (results/learning_check_axis/); with the RealNVP flow on one in four
# (results/learning_check_gains/).
# White per-step noise at 240 Hz leaves the policy gradient almost no signal
# (results/learning_check/EXPLORATION.md).
algo:
  use_sde: true
  sde_sample_freq: ${env.horizon}   # one exploration matrix per episode
  sde_full_std: true
  sde_features: relative
  sde_feature_scale: 0.05
  sde_white_std: 0.5
  policy_warmup_epochs: 2
