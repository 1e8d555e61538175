# @package _global_
# NN baseline (docs/learning.md): SB3's MlpPolicy, mean = MLP of the 12-dim observation, learned log-std.
# The `flow` and `controller` groups are composed but unused by this policy.
policy:
  name: nn
  kind: mlp        # cnf_n | cnf_ti | mlp
  net_arch: [32, 32]
  activation: relu # relu | tanh | elu | selu
