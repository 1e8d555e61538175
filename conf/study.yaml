# `cnfctl study` (`make study`): the whole study (docs/experiments.md) — every policy below x its seeds at the
# training budget of conf/train/default.yaml, exported run by run into the committed `results` tree,
# then `cnfctl eval-offsets` on the best run of each policy, then results/README.md. cnfctl/experiments/study.py.
#
#   cnfctl study                                    # launcher=local launcher.jobs=2 (below)
#   cnfctl study algo.use_sde=true                  # any other KEY=VALUE goes to every training run
#   cnfctl study only=[cnf_ti,linear] seeds=0..2    # a subset in this sitting
#   cnfctl study --dry-run                          # what would be skipped, exported, resumed, started
#   cnfctl study --report-only                      # regenerate results/README.md from results/ only
#
# Restartable: a run whose results/runs/<name>/seed<k>/final.json exists is skipped; a run folder
# in runs/train/<experiment>/ with the same config is exported (finished) or resumed (checkpoint).
# Runs are started seed by seed across all policies (seed 0 of every policy, then seed 1, ...).
defaults:
  - launcher: local   # the training launcher (local: launcher.jobs=2 parallel runs) | serial | slurm
  - _self_

experiment: study     # MLflow experiment; run folders in <train.out>/study/<run_id>/
results: results      # committed tree: runs/<name>/seed<k>/, offsets/, study.json, README.md
seeds: 0..9           # seeds of every policy entry without its own `seeds` ("a..b" inclusive, or a list); `seeds=` on the command line trains a subset in one sitting, the plan stays this
only: null            # null = every entry of `policies`; or a list of names to train in this sitting
extra: []             # overrides applied to every training run (e.g. exploration settings)
# name -> `policy` (a file of conf/policy/), optional `seeds` and `overrides` for that entry only.
# The name is the run's policy.name: its folder results/runs/<name>/ and its row in the tables.
# The paper's learner (PPO, white exploration noise) and parameter-space search (ARS,
# conf/algo/ars.yaml) for each policy at the same budget; linear consensus (identity flow) under
# both as the ablation.
policies:
  cnf_ti: {policy: cnf_ti}
  cnf_n: {policy: cnf_n}
  nn: {policy: nn, overrides: [tuned=nn]}  # the tuned settings beat nn's defaults (results/tune/)
  linear: {policy: cnf_ti, seeds: 0..2, overrides: [flow.layers=0]}  # ablation: identity flow
  # ARS: conf/algo/ars.yaml, reporting the best of the last snapshots on validation starts
  # (algo.select=best, its episodes counted in the budget); NN with ARS V2's observation statistics
  cnf_ti_ars: {policy: cnf_ti, overrides: [algo=ars, algo.select=best]}
  cnf_n_ars: {policy: cnf_n, overrides: [algo=ars, algo.select=best]}
  nn_ars: {policy: nn, overrides: [algo=ars, algo.select=best, algo.normalize_observations=true]}
  linear_ars: {policy: cnf_ti, seeds: 0..2, overrides: [algo=ars, flow.layers=0]}
  # the flow's parts under ARS: the per-axis scale alone (diagonal gains), and with the couplings
  diag_ars: {policy: cnf_ti, seeds: 0..2, overrides: [algo=ars, algo.select=best, flow.layers=0, flow.axis_scale=true]}
  axis_ars: {policy: cnf_ti, seeds: 0..2, overrides: [algo=ars, algo.select=best, flow.axis_scale=true]}
  # CNF-N's one layer with the partition (y | x, z) instead of (x | y, z) (flow.order=yxz, docs/method.md
  # F6): the same architecture and parameter count; the paper does not say which axes form z_a.
  # With xyz, phi_y and phi_z depend on x only, so no term of the law turns the lateral gap into
  # a vertical force (results/levers/wide_start_trace.txt).
  cnf_n_yxz_ars: {policy: cnf_n, overrides: [algo=ars, algo.select=best, flow.order=yxz]}
  # CNF-TI's two layers with the same partition (results/README.md: it does not help CNF-TI,
  # whose second layer already conditions phi_z on y with the default split).
  cnf_ti_yxz_ars: {policy: cnf_ti, overrides: [algo=ars, algo.select=best, flow.order=yxz]}
  # CNF-TI whose flow starts at the gains of the reference linear_best (conf/references.yaml):
  # per-axis scale from K = diag(1000, 1000, 50) (flow.axis_gains, docs/method.md F4), couplings
  # at identity, so the untrained policy IS linear_best; ARS learns both from there. Not the
  # paper's start (k = 100 on every axis).
  cnf_ti_gains_ars: {policy: cnf_ti, overrides: [algo=ars, algo.select=best, flow.axis_scale=true, "flow.axis_gains=[1000,1000,50]"]}
  # The same with k_z = 100 instead of 50: the untrained policy descends twice as fast and meets
  # the socket's outside wall on 11 of the 20 evaluation starts, so the search must learn the
  # approach from above into the flow rather than get it from a slow z (results/levers/gains_z/).
  # Not the paper's start.
  cnf_ti_gz100_ars: {policy: cnf_ti, overrides: [algo=ars, algo.select=best, flow.axis_scale=true, "flow.axis_gains=[1000,1000,100]"]}
  # The same, with every ARS update's starts stratified over the 16 cells of the start square
  # (algo.starts=stratified: the paper's start distribution, every corner in every update) and
  # validation on stratified starts (results/levers/gains_z_stratified/). Not the paper's start.
  cnf_ti_gz100s_ars: {policy: cnf_ti, overrides: [algo=ars, algo.select=best, flow.axis_scale=true, "flow.axis_gains=[1000,1000,100]", algo.starts=stratified, algo.validation_starts=stratified]}
  # The same, with the step size and the perturbation decaying over the budget (algo.lr_final=0.2,
  # algo.delta_std_final=0.5, conf/algo/ars.yaml): chosen on seeds 4 and 6, the two seeds of
  # cnf_ti_gz100s_ars below 0.9 (results/levers/gains_z_stratified/). Not the paper's start.
  cnf_ti_gz100s_sched_ars: {policy: cnf_ti, overrides: [algo=ars, algo.select=best, flow.axis_scale=true, "flow.axis_gains=[1000,1000,100]", algo.starts=stratified, algo.validation_starts=stratified, algo.lr_final=0.2, algo.delta_std_final=0.5]}
  # cnf_ti_gz100s_ars with the selection seeing the widest lateral gaps in half of its episodes
  # (algo.validation_starts=wide) over the 20 latest snapshots (algo.select_epochs=20, every 5
  # epochs: epochs 10-105 of the 105 that train). Training is cnf_ti_gz100s_ars's up to epoch 105.
  # Chosen on seeds 4 and 6 (results/levers/wide_selection/). Not the paper's start.
  cnf_ti_gz100w_ars: {policy: cnf_ti, overrides: [algo=ars, algo.select=best, flow.axis_scale=true, "flow.axis_gains=[1000,1000,100]", algo.starts=stratified, algo.validation_starts=wide, algo.select_epochs=20]}
  # cnf_ti_gz100w_ars with nothing of the per-axis scale learned (algo.search=couplings): the
  # paper's CNF-TI flow (2 x 16, odd couplings, identity start) and law in fixed per-axis-scaled
  # coordinates, i.e. fixed consensus gains K = diag(1000, 1000, 100) instead of k = 100 on every
  # axis (the consensus-gains lever; results/levers/fixed_gains/). Not the paper's gains.
  cnf_ti_fixed_gains_ars: {policy: cnf_ti, overrides: [algo=ars, algo.select=best, flow.axis_scale=true, "flow.axis_gains=[1000,1000,100]", algo.search=couplings, algo.starts=stratified, algo.validation_starts=wide, algo.select_epochs=20]}
  # cnf_ti_fixed_gains_ars with the vertical gain 150 instead of 100: K = diag(1000, 1000, 150),
  # still fixed, the paper's flow. Chosen on fresh seeds 100-102 (results/levers/gains_z_fixed/).
  cnf_ti_fixed_kz150_ars: {policy: cnf_ti, overrides: [algo=ars, algo.select=best, flow.axis_scale=true, "flow.axis_gains=[1000,1000,150]", algo.search=couplings, algo.starts=stratified, algo.validation_starts=wide, algo.select_epochs=20]}
# Overrides of `cnfctl eval-offsets` (conf/eval_offsets.yaml), e.g. [trials=5]. reuse=true: a
# sitting that adds runs evaluates only them; the cells of runs already in the committed tables
# are read back from their episodes.csv (same settings only; docs/experiments.md, "Table I").
offsets: [reuse=true]
# Reference controllers (conf/references.yaml), rows of the study's Table I (offsets/, the best
# run of each entry) next to the learned policies: same cells, trials and start rule;
# hand-written, not learned.
references: [scripted, linear_best]
# Groups of entries shown side by side in the README (same learner and budget).
ablations:
  - [linear, cnf_ti]                              # PPO: identity flow vs the RealNVP flow
  - [linear_ars, diag_ars, cnf_ti_ars, axis_ars]  # ARS: identity, diagonal, RealNVP, both
# What the generated README checks (docs/experiments.md, "The study"), each met / missed / open from the files.
targets:
  threshold: 0.9      # success level: final deterministic evaluation success >= it
  seeds_above:        # final eval success >= threshold on at least N of M seeds
    - {policy: cnf_ti_ars, at_least: 10, of: 10}
    - {policy: cnf_n_ars, at_least: 7, of: 10}
    - {policy: cnf_n_yxz_ars, at_least: 7, of: 10}
    - {policy: cnf_ti_yxz_ars, at_least: 10, of: 10}
    - {policy: cnf_ti, at_least: 8, of: 10}   # the paper's claim for its learner (PPO)
    - {policy: cnf_n, at_least: 8, of: 10}
    - {policy: cnf_ti_gains_ars, at_least: 10, of: 10}
    - {policy: cnf_ti_gz100_ars, at_least: 10, of: 10}
    - {policy: cnf_ti_gz100s_ars, at_least: 10, of: 10}
    - {policy: cnf_ti_gz100s_sched_ars, at_least: 10, of: 10}
    - {policy: cnf_ti_gz100w_ars, at_least: 10, of: 10}
    - {policy: cnf_ti_fixed_gains_ars, at_least: 10, of: 10}
    - {policy: cnf_ti_fixed_kz150_ars, at_least: 10, of: 10}
  steps_to_threshold:  # median env steps to the first deterministic evaluation >= threshold
    - {policy: cnf_ti_ars, at_most: 300000}
    - {policy: cnf_ti_yxz_ars, at_most: 300000}
    - {policy: cnf_ti_gains_ars, at_most: 300000}
    - {policy: cnf_ti_gz100_ars, at_most: 300000}
    - {policy: cnf_ti_gz100s_ars, at_most: 300000}
    - {policy: cnf_ti_gz100s_sched_ars, at_most: 300000}
    - {policy: cnf_ti_gz100w_ars, at_most: 300000}
    - {policy: cnf_ti_fixed_gains_ars, at_most: 300000}
    - {policy: cnf_ti_fixed_kz150_ars, at_most: 300000}
  offsets:            # Table I of the best run: successful trials of the 60 (12 cells x 5)
    - {policy: cnf_ti_ars, at_least: 55}
    - {policy: cnf_n_ars, at_least: 35}
    - {policy: cnf_n_yxz_ars, at_least: 35}
    - {policy: cnf_ti_yxz_ars, at_least: 55}
    - {policy: cnf_ti_gains_ars, at_least: 55}
    - {policy: cnf_ti_gz100_ars, at_least: 55}
    - {policy: cnf_ti_gz100s_ars, at_least: 55}
    - {policy: cnf_ti_gz100s_sched_ars, at_least: 55}
    - {policy: cnf_ti_gz100w_ars, at_least: 55}
    - {policy: cnf_ti_fixed_gains_ars, at_least: 55}
    - {policy: cnf_ti_fixed_kz150_ars, at_least: 55}
  offsets_pooled:     # Table I pooled over every run: success rate of all trials
    - {policy: cnf_ti_ars, at_least: 0.85}
    - {policy: cnf_ti_yxz_ars, at_least: 0.85}
    - {policy: cnf_ti_gains_ars, at_least: 0.85}
    - {policy: cnf_ti_gz100_ars, at_least: 0.85}
    - {policy: cnf_ti_gz100s_ars, at_least: 0.85}
    - {policy: cnf_ti_gz100s_sched_ars, at_least: 0.85}
    - {policy: cnf_ti_gz100w_ars, at_least: 0.85}
    - {policy: cnf_ti_fixed_gains_ars, at_least: 0.85}
    - {policy: cnf_ti_fixed_kz150_ars, at_least: 0.85}
  heldout_mean:       # mean over the finished runs of final.json's heldout_success_rate
    - {policy: cnf_ti_ars, at_least: 0.90}
    - {policy: cnf_ti_yxz_ars, at_least: 0.90}
    - {policy: cnf_ti_gains_ars, at_least: 0.90}
    - {policy: cnf_ti_gz100_ars, at_least: 0.90}
    - {policy: cnf_ti_gz100s_ars, at_least: 0.90}
    - {policy: cnf_ti_gz100s_sched_ars, at_least: 0.90}
    - {policy: cnf_ti_gz100w_ars, at_least: 0.90}
    - {policy: cnf_ti_fixed_gains_ars, at_least: 0.90}
    - {policy: cnf_ti_fixed_kz150_ars, at_least: 0.90}
