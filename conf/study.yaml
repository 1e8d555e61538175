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
seeds: 0..9           # seeds of every policy entry without its own `seeds` ("a..b" inclusive, or a list)
only: null            # null = every entry of `policies`; or a list of names to train in this sitting
extra: []             # overrides applied to every training run (e.g. exploration settings)
# name -> `policy` (a file of conf/policy/), optional `seeds` and `overrides` for that entry only.
# The name is the run's policy.name: its folder results/runs/<name>/ and its row in the tables.
policies:
  cnf_ti: {policy: cnf_ti}
  cnf_n: {policy: cnf_n}
  nn: {policy: nn, overrides: [tuned=nn]}  # the tuned settings beat nn's defaults (results/tune/)
  linear: {policy: cnf_ti, seeds: 0..2, overrides: [flow.layers=0]}  # ablation: identity flow
offsets: []           # overrides of `cnfctl eval-offsets` (conf/eval_offsets.yaml), e.g. [trials=5]
# What the generated README checks (docs/experiments.md, "The study"). "Above" a threshold: final eval success > it.
targets:
  threshold: 0.9      # success level of the targets (final eval success; training success reached)
  seeds_above: {policies: [cnf_ti, cnf_n], at_least: 8, of: 10}
  offsets: {policy: cnf_ti, at_least: 50, of: 60}
  steps_to_threshold: {policy: cnf_ti, below: 500000}
