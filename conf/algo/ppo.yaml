# PPO (stable-baselines3) settings shared by all policies. Starting point: the published (garage)
# settings (docs/learning.md, "PPO"); the prototype's SB3 port (clip 0.2, minibatch 250, value net [16, 16],
# advantage normalization, log-std 1.0) did not learn. Steps per update = one epoch, see conf/train.
defaults:
  - /schema/algo@_here_: ppo   # typed by cnfctl/schema/learners.py
  - _self_
name: ppo
gamma: 0.99
gae_lambda: 0.95
clip_range: 0.1
n_epochs: 10              # optimization epochs over each rollout
batch_size: 128           # minibatch
# The published 1e-4 is low for nets this small (a few hundred parameters in the flow); 3e-4 is
# SB3's and CleanRL's default for continuous control. A lever to report, not a settled value.
learning_rate: 3.0e-4
normalize_advantage: false  # published: no advantage centring
ent_coef: 0.0
vf_coef: 0.5
max_grad_norm: 0.5
target_kl: null           # stop an update's optimization epochs early once approx-KL > 1.5 x this
log_std_init: 0.0         # std 1 N per force component at the start (published: std 1.0)
value_net: [32, 32]       # value function MLP, same for all policies
value_activation: relu
# The episode has a fixed horizon with a terminal penalty (docs/environment.md), i.e. it really ends at T:
# true = treat the last step as terminal (no value bootstrap). false = SB3's default for
# time-limit truncation (bootstrap with V(s_T)), which is what the env reports (truncated=True).
horizon_is_terminal: true
# Generalized state-dependent exploration (SB3 gSDE): noise a smooth function of the state, resampled
# every sde_sample_freq steps (-1: once per rollout) -- temporally correlated exploration instead of
# white noise per step. Off in the published settings. log_std_init then initialises gSDE's log-std.
use_sde: false
sde_sample_freq: -1
sde_full_std: true        # gSDE: one std per (latent feature, action) pair; false = per latent feature
# What gSDE's noise is a function of. latent: SB3's (for the CNF policies the raw observation, so a
# held exploration matrix is mostly a constant force bias, i.e. a steady-state offset).
# relative: the objects' relative position (p_s - p_p) / sde_feature_scale, so a held matrix is a
# random perturbation of the consensus gains that vanishes at consensus (CNF policies only).
sde_features: latent
sde_feature_scale: 0.05   # [m] sde_features=relative: the error at which the noise std = exp(log_std)
sde_white_std: 0.0        # [N] white per-step noise added to gSDE's (relative noise is 0 at e = 0)
# Epochs at the start whose updates change only the value function (the policy is frozen). In
# epoch 1 the critic is untrained; with gSDE the first update alone could wreck the policy
# (approx-KL 8.5, success 0.35 -> 0, results/learning_check_gains/).
policy_warmup_epochs: 0
# What the update changes of a CNF policy's mean. all: every parameter. couplings
# (flow.axis_scale=true): every parameter but the per-axis scale, which stays at flow.axis_gains,
# i.e. fixed consensus gains K = diag(axis_gains) (as algo.search of conf/algo/ars.yaml;
# docs/learning.md). The log-std and the value net are always learned.
search: all
