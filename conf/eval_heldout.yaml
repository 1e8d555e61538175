# `cnfctl eval-heldout`: the precise final evaluation (docs/experiments.md, "Held-out starts") of
# finished runs that do not have it yet (runs trained before it existed), and of the reference
# controllers. cnfctl/experiments/evaluation/heldout_eval.py.
#
#   cnfctl eval-heldout                                   # every finished run below results/runs
#   cnfctl eval-heldout runs_dir=results/runs/cnf_ti_ars launcher=local launcher.jobs=2
#   cnfctl eval-heldout learned=false controller=[scripted,linear_best]   # the references alone
#   cnfctl eval-heldout learned=false controller=scripted env.horizon=500  # ... at a longer horizon
#
# Each run is evaluated in the environment of its own config.yaml; the references in `env` below.
# The starts are train.heldout_seed + j, j < train.heldout_episodes (conf/train/default.yaml),
# and for the references also the evaluation starts train.eval_seed + j, j < train.eval_episodes.
defaults:
  - eval_heldout_schema   # the typed schema every value is checked against (cnfctl/schema/commands.py)
  - env: dual_arm
  - train: default
  - tracking: default
  - launcher: serial   # runs in parallel: launcher=local launcher.jobs=2
  - _self_

runs_dir: results/runs  # folder searched (recursively) for finished run folders
learned: true           # false: no runs, only the reference controllers
redo: false             # true: evaluate again runs whose final.json already has the held-out keys
controller: null        # reference controllers (conf/references.yaml): null, a name or a list
out: null               # output folder; null = runs/eval_heldout/<timestamp>/
experiment: eval-heldout  # MLflow experiment of the evaluation run
trust: false          # true: also load a model.zip only unpickling can (SB3's load: runs any code in it)
torch_threads: 1
