# `cnfctl study` (`make study`): the study's main plan (docs/experiments.md) — the paper's experiment
# and our answer side by side: every entry below x its seeds, exported run by run into the committed
# `results` tree, then `cnfctl eval-offsets` on the best run of each entry, then results/README.md.
# The levers that led to the answer are the second plan, conf/levers.yaml (`plan=levers`).
# cnfctl/experiments/study/.
#
#   cnfctl study                                    # launcher=local launcher.jobs=2 (below)
#   cnfctl study plan=levers                        # the levers' plan: results/LEVERS.md
#   cnfctl study algo.use_sde=true                  # any other KEY=VALUE goes to every training run
#   cnfctl study only=[cnf_ti,linear] seeds=0..2    # a subset in this sitting
#   cnfctl study --dry-run                          # what would be skipped, exported, resumed, started
#   cnfctl study --report-only                      # regenerate every plan's page from results/ only
#
# Restartable: a run whose results/runs/<name>/seed<k>/final.json exists is skipped; a run folder
# in runs/train/<experiment>/ with the same config is exported (finished) or resumed (checkpoint).
# Runs are started seed by seed across all entries (seed 0 of every entry, then seed 1, ...).
defaults:
  - study_schema   # the typed schema every value is checked against (cnfctl/schema/commands.py)
  - launcher: local   # the training launcher (local: launcher.jobs=2 parallel runs) | serial | slurm
  - plans@_global_: common   # tracking, results, seeds, Table I, references, targets
  - _self_

record: study.json    # <results>/<record>: the plan and its sittings (commands, commits, machines)
page: README.md       # <results>/<page>: the generated page (`--report-only`)
curves: learning_curves.png   # <results>/<curves>: its learning-curve figure
# name -> a preset (conf/experiment/, `cnfctl train --help`), the `policy` it trains, optional
# `seeds` and at most two `overrides`. The name is the run's policy.name: its folder
# results/runs/<name>/ and its row in the tables.
entries:
  # The paper's experiment: its learner (PPO) at the published settings.
  cnf_ti: {preset: paper, policy: cnf_ti}
  cnf_n: {preset: paper, policy: cnf_n}
  nn: {preset: tuned_nn, policy: nn}   # PPO with the tuned settings, which beat nn's defaults (results/tune/)
  linear: {preset: linear, policy: cnf_ti, seeds: 0..2}   # ablation: identity flow
  # Our answer: the best verified setting of each policy, what `cnfctl train policy=NAME` trains.
  cnf_ti_fixed_kz150_ars: {preset: recipe, policy: cnf_ti}
  cnf_n_yxz_fixed_kz150_ars: {preset: recipe_yxz, policy: cnf_n}
  nn_recipe_ars: {preset: recipe_nn, policy: nn}
  # The paper's learner (PPO) from the recipe's start with exploration held per episode.
  cnf_ti_fixed_kz150_gains_ppo: {preset: ppo_fixed_gains, policy: cnf_ti}
  # Parameter-space search (ARS) at the paper's start (k = 100), with and without the flow.
  cnf_ti_ars: {preset: ars, policy: cnf_ti}
  linear_ars: {preset: linear_ars, policy: cnf_ti, seeds: 0..2}
# The page's settings, in order: the headline (a line per group flagged `headline`), the entry x
# target table, Fig. 6 (a row per group: at most 6 curves) and Table I follow them. Each entry maps
# to the note its curve adds to the policy's display name (null: none; cnfctl/experiments/drawing/palette.py).
groups:
  - title: the paper's setting (PPO)
    headline: true
    entries: {cnf_ti: null, cnf_n: null, nn: tuned, linear: null}
  - title: the recipe (ARS, fixed K)
    headline: true
    entries: {cnf_ti_fixed_kz150_ars: null, cnf_n_yxz_fixed_kz150_ars: "split y | x, z",
              nn_recipe_ars: null}
  - title: PPO from the recipe's start
    headline: true
    entries: {cnf_ti_fixed_kz150_gains_ppo: null}
  - title: ARS from the paper's start
    entries: {cnf_ti_ars: null, linear_ars: null}
# Groups of entries shown side by side in the page (same learner and budget).
ablations:
  - [linear, cnf_ti]          # PPO: identity flow vs the RealNVP flow
  - [linear_ars, cnf_ti_ars]  # ARS: identity flow vs the RealNVP flow
