# `cnfctl eval-offsets`: generalization to untrained start positions (docs/experiments.md, "Table I"; the paper's Table I).
# The best finished training run of each policy (highest final eval success rate, ties by eval
# return) is rolled out deterministically (mean action) with both start targets displaced along z
# by direction * offset; cells of the table are successes / trials. cnfctl/experiments/evaluation/evaluate.py.
#
#   cnfctl eval-offsets                                   # best run per policy in runs/train
#   cnfctl eval-offsets runs=ID1,ID2 trials=10
#   cnfctl eval-offsets runs_dir=results/learning_check env.horizon=250
#   cnfctl eval-offsets launcher=local launcher.jobs=4   # cells (policy, direction, offset) in parallel
#   cnfctl eval-offsets pool=true runs_dir=results/runs   # every run of each policy, pooled
#   cnfctl eval-offsets env.start=exact                    # only exactly reachable starts (+z: n/a)
#   cnfctl eval-offsets controller=[scripted,linear_best]  # + rows of the reference controllers
#   cnfctl eval-offsets learned=false controller=scripted env.horizon=500  # a reference alone
#   cnfctl eval-offsets start_rule=relative               # the socket lowered by the peg's shortfall
#
# The environment of the evaluation is the `env` group below (not the training runs' own env
# config), so `env.horizon=...` etc. apply to every evaluated policy alike.
defaults:
  - eval_offsets_schema   # the typed schema every value is checked against (cnfctl/schema/commands.py)
  - env: dual_arm
  - tracking: default
  - launcher: serial   # cells in parallel: launcher=local launcher.jobs=4 | launcher=slurm
  - _self_

runs: null            # null = best finished run per policy; or run ids: a list or "ID,ID"
runs_dir: runs/train  # folder searched (recursively) for finished run folders (also results/ trees)
offsets: [0.05, 0.10, 0.15, 0.20, 0.25, 0.30]  # |z displacement| of both start targets [m]
directions: [1, -1]   # signs of the displacement: +1 = up (+z), -1 = down (-z)
trials: 5             # episodes per cell; episode j starts from reset(seed=seed + j)
seed: 0               # seed of the first episode of every cell
out: null             # output folder; null = runs/eval_offsets/<timestamp>/
experiment: eval-offsets  # MLflow experiment of the evaluation run
trust: false          # true: also load a model.zip only unpickling can (SB3's load: runs any code in it)
torch_threads: 1      # torch threads for the policy forward (tiny nets)
# pool: false = one run per policy (the best, or those of `runs`), 5 trials a cell as the paper;
# true = every finished run of each policy, pooled (runs x trials a cell), with 95 % Wilson
# intervals, so that one lucky seed does not decide the table; with `runs`, just those runs,
# pooled per policy.
pool: false
# Reference controllers (conf/references.yaml: scripted, linear_best), rows of the same table:
# null = none; a name or a list. They are hand-written, not learned (docs/environment.md).
controller: null
learned: true         # false: only the reference controllers (no training runs needed)
# How a displacement z sets the start targets (docs/experiments.md, "Table I"):
#   paper    = both start targets displaced by z (best-effort where an arm cannot reach; Table I);
#   relative = the same, then the socket target is lowered by what the peg arm could not reach,
#              so the peg starts where training put it relative to the socket.
start_rule: paper
# true: where `out` already holds a table written with the same settings (its config.yaml; only
# the chosen runs may differ), the cells of the runs it holds are read back from its episodes.csv
# instead of rolled out again, and only new runs and cells are evaluated (a run id names one
# model.zip; reference controllers are always rolled out). cnfctl/experiments/evaluation/offsets_reuse.py.
reuse: false
env:
  # Starts the arms cannot reach exactly are best-effort, as the paper's +z column was measured
  # (the table shows the displacement reached); env.start=exact makes them n/a instead.
  start: best_effort
