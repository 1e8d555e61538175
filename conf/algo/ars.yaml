# @package _global_
# Augmented Random Search (cnfctl/learners/search/ars.py): parameter-space search.
# Every update draws n_delta directions d_j ~ N(0, I) over all policy parameters, runs the
# deterministic policy at w + delta_std d_j and w - delta_std d_j from the same start states, keeps
# the n_top best directions and steps w += lr / (n_top sigma_R) sum (r+ - r-) d_j. Why it suits this
# task: docs/learning.md. The budget is PPO's: train.epochs x train.episodes_per_epoch x env.horizon
# env steps, every candidate episode counted.
#
#   cnfctl train algo=ars policy=cnf_ti seed=0..9
defaults:
  - /schema/algo@algo: ars   # typed by cnfctl/schema/learners.py
  - _self_
algo:
  name: ars
  n_delta: 16               # directions per update; 2 x n_delta candidate episodes (x episodes_per_direction)
  n_top: 8                  # best directions (by max(r+, r-)) that make the step
  delta_std: 0.03           # perturbation std per parameter (parameters start at O(0.1-1))
  learning_rate: 0.02       # step size alpha (scaled by 1 / (n_top sigma_R), so unit-free)
  lr_final: 1.0             # alpha decays linearly to lr_final x alpha over the budget (1 = constant)
  delta_std_final: 1.0      # the same for delta_std
  episodes_per_direction: 1 # episodes per candidate per update
  # paired: the + and - candidate of a direction start from the same states, each direction from
  # its own; shared: every candidate of an update starts from the same episodes_per_direction
  # states (the ranking of directions is then not confounded by how hard their starts were).
  # stratified: as paired, and the n_delta x E starts of every update cover the 16 cells of the
  # start square (the signs of the socket's and the peg's x and y perturbation), each cell
  # uniform: the paper's start distribution, every corner in every update (docs/learning.md).
  starts: paired
  # The update's fitness: returns (the candidates' episode returns), or rank (their centered
  # ranks in [-0.5, 0.5], as in evolution strategies; one flipped episode weighs its rank).
  fitness: returns
  normalize_observations: false  # ARS V2 running observation statistics (policy=nn only)
  # What is searched. all: every parameter of the mean. heads (CNF policies): the flow's output
  # layers (W3, b3 of every s and t network) and the per-axis scale; the hidden layers keep their
  # random initial weights (s, t linear in fixed random features): 192 instead of 2688 numbers
  # for CNF-TI's 2 x 16 flow. couplings (flow.axis_scale=true): every parameter but the per-axis
  # scale, which stays at flow.axis_gains: the paper's couplings with fixed consensus gains
  # K = diag(axis_gains) (docs/learning.md).
  search: all
  # Epochs at the start whose directions perturb only the flow's per-axis scale
  # (flow.axis_scale=true): the couplings then start from a learned diagonal. 0 = off.
  warm_start_epochs: 0
  # Which parameters a run reports (final model.zip, final evaluation). last: the search point at
  # the end. best: the search point is kept every snapshot_every epochs; the last select_epochs
  # epochs of the budget make no update, each evaluates one of the latest snapshots on the epoch's
  # episodes from validation starts (the same for all, disjoint from the evaluation's and Table
  # I's; counted in the budget), and the best validated snapshot is reported.
  select: last
  # The validation starts of select=best: uniform (reset seeds 2000000 + j), stratified over
  # the 16 cells of the start square (like algo.starts=stratified), so they hold the wide gaps,
  # or wide: every other one stratified, the rest from the widest ~10 % of the square's lateral
  # gaps (socket y - peg y perturbation >= 1.1 start_noise; docs/learning.md).
  validation_starts: uniform
  select_epochs: 10
  snapshot_every: 5
train:
  episodes_per_epoch: 32    # one update of 16 directions (+/-) per epoch
  epochs: 125               # 125 x 32 x 250 = 10^6 env steps, the published budget
  eval_every: 5             # epochs (every 4 x 10^4 env steps); evaluation is not counted
