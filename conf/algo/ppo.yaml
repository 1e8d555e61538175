# PPO (stable-baselines3) settings shared by all policies. Starting point: the published (garage)
# settings of SPEC §6; the prototype's SB3 port (clip 0.2, minibatch 250, value net [16, 16],
# advantage normalization, log-std 1.0) did not learn. Steps per update = one epoch, see conf/train.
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
# The episode has a fixed horizon with a terminal penalty (SPEC §5), i.e. it really ends at T:
# true = treat the last step as terminal (no value bootstrap). false = SB3's default for
# time-limit truncation (bootstrap with V(s_T)), which is what the env reports (truncated=True).
horizon_is_terminal: true
# Generalized state-dependent exploration (SB3 gSDE): noise a smooth function of the state, resampled
# every sde_sample_freq steps (-1: once per rollout) -- temporally correlated exploration instead of
# white noise per step. Off in the published settings. log_std_init then initialises gSDE's log-std.
use_sde: false
sde_sample_freq: -1
sde_full_std: true        # gSDE: one std per (latent feature, action) pair; false = per latent feature
