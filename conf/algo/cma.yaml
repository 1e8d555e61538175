# @package _global_
# CMA-ES over the policy's parameter vector (the cma package; cnfctl/learners/search/cma.py): a lever
# beside ARS (docs/learning.md). Each update is one generation of 2 x n_delta candidates drawn
# from N(m, sigma^2 C), ranked by their episode returns; the mean moves to the weighted best,
# sigma and (diagonal: the separable variant) the per-parameter variances adapt. The rollouts,
# budget, selection and checkpoints are ARS's (conf/algo/ars.yaml).
#
#   cnfctl train algo=cma policy=cnf_ti seed=0..2
defaults:
  - /schema/algo@algo: cma   # typed by cnfctl/schema/learners.py
  - _self_
algo:
  name: cma
  n_delta: 8                # half the population: 16 candidates per generation
  delta_std: 0.03           # sigma0, the initial step size per parameter
  diagonal: true            # separable CMA-ES (per-parameter variances; a full C is 2688^2)
  episodes_per_direction: 2 # episodes per candidate per generation
  starts: shared            # every candidate ranked on the same start states (see conf/algo/ars.yaml)
  normalize_observations: false  # ARS V2's observation statistics (policy=nn only)
  search: all               # all | heads | couplings (see conf/algo/ars.yaml)
  select: last              # last | best (see conf/algo/ars.yaml)
  validation_starts: uniform  # uniform | stratified | wide (see conf/algo/ars.yaml)
  select_epochs: 10
  snapshot_every: 5
train:
  episodes_per_epoch: 32    # one generation of 16 candidates x 2 episodes per epoch
  epochs: 125               # 125 x 32 x 250 = 10^6 env steps
  eval_every: 5
