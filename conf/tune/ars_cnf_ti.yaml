# Search space of `cnfctl tune algo=ars policy=cnf_ti` (parameter-space search, conf/algo/ars.yaml).
# Keys are training config keys; each is a range or a list of choices (see conf/tune/cnf_ti.yaml).
# The choices of n_delta keep 2 x n_delta dividing the 32 episodes of an ARS epoch.
params:
  algo.n_delta: {choices: [8, 16]}
  algo.n_top: {choices: [4, 8]}
  algo.delta_std: {low: 0.005, high: 0.1, log: true}
  algo.learning_rate: {low: 0.005, high: 0.1, log: true}
  algo.lr_final: {choices: [1.0, 0.25]}
  algo.starts: {choices: [paired, shared]}
  flow.axis_scale: {choices: [false, true]}
