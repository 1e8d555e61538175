# `cnfctl study plan=levers`: the levers' plan (results/levers/README.md tells their story) — every
# setting between the paper's and the recipe that was trained on the 10 study seeds, exported into
# the same results/runs/ as the main plan (conf/study.yaml), its page results/LEVERS.md. The same
# commands and options as `cnfctl study`.
defaults:
  - levers_schema   # the typed schema every value is checked against (cnfctl/schema/commands.py)
  - launcher: local
  - plans@_global_: common
  - _self_

record: levers.json
page: LEVERS.md
curves: levers/learning_curves.png   # beside the levers' story, results/levers/README.md
entries:
  # ARS on CNF-N and NN at the paper's start; NN with ARS V2's observation statistics.
  cnf_n_ars: {preset: ars, policy: cnf_n}
  nn_ars: {preset: ars_normalized, policy: nn}
  # The flow's parts under ARS: the per-axis scale alone (diagonal gains), and with the couplings.
  diag_ars: {preset: diag_ars, policy: cnf_ti, seeds: 0..2}
  axis_ars: {preset: axis_ars, policy: cnf_ti, seeds: 0..2}
  # CNF-N's one layer with the split (y | x, z) instead of (x | y, z) (flow.order=yxz, docs/method.md
  # F6), from the paper's start; and CNF-TI's two layers with it: it does not help CNF-TI.
  cnf_n_yxz_ars: {preset: yxz_ars, policy: cnf_n}
  cnf_ti_yxz_ars: {preset: yxz_ars, policy: cnf_ti}
  # The per-axis scale starting at the gains of a reference, then stratified starts, schedules,
  # wide selection, and the gains fixed: the road to the recipe (results/levers/README.md).
  cnf_ti_gains_ars: {preset: gains_ars, policy: cnf_ti}
  cnf_ti_gz100_ars: {preset: gz100_ars, policy: cnf_ti}
  cnf_ti_gz100s_ars: {preset: gz100s_ars, policy: cnf_ti}
  cnf_ti_gz100s_sched_ars: {preset: gz100s_sched_ars, policy: cnf_ti}
  cnf_ti_gz100w_ars: {preset: gz100w_ars, policy: cnf_ti}
  cnf_ti_fixed_gains_ars: {preset: fixed_gains_ars, policy: cnf_ti}
# The page's settings (conf/study.yaml says how they are used), at most 6 entries each.
groups:
  - title: ARS from the paper's start
    entries: {cnf_n_ars: null, cnf_n_yxz_ars: "split y | x, z", cnf_ti_yxz_ars: "split y | x, z",
              nn_ars: null}
  - title: the flow's parts (ARS)
    entries: {diag_ars: null, axis_ars: "learned per-axis gains"}
  - title: from hand-set gains (ARS)
    entries: {cnf_ti_gains_ars: "from K = diag(1000, 1000, 50)",
              cnf_ti_gz100_ars: "from K = diag(1000, 1000, 100)",
              cnf_ti_gz100s_ars: "+ stratified starts"}
  - title: the selection, then fixed gains (ARS)
    entries: {cnf_ti_gz100s_sched_ars: "+ step-size schedule", cnf_ti_gz100w_ars: "+ wide selection",
              cnf_ti_fixed_gains_ars: "fixed K = diag(1000, 1000, 100)"}
ablations:
  - [diag_ars, axis_ars]   # ARS: the per-axis scale alone vs with the couplings
