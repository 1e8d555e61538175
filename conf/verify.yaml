# `cnfctl verify RUN...` (docs/experiments.md, "Checking a run"): retrain a finished run's first
# `epochs` epochs from its config.yaml, as `cnfctl train` would, in a scratch folder with its own
# MLflow store (both removed afterwards), compare them with its metrics.csv, then re-evaluate its
# model.zip on the evaluation starts and compare with final.json (cnfctl/experiments/inspection/verify.py).
#
#   cnfctl verify results/runs/cnf_ti_ars/seed3            # an exported run of the study
#   cnfctl verify runs/train/train/<run_id> epochs=3       # a run folder of `cnfctl train`
#   cnfctl verify --study epochs=3 --out results/verify    # seed 0 of every entry of both plans
defaults:
  - verify_schema   # the typed schema every value is checked against (cnfctl/schema/commands.py)
  - tracking: default   # only read: the store holding a runs/train/... run's recorded commit
  - _self_

epochs: 10            # epochs retrained (at most the run's): ARS ~4 s, PPO ~8 s per epoch alone on 2 cores
runs_dir: runs/train  # where a run given by its id is looked up (recursively)
results: results      # --study: <results>/runs/<entry>/seed<first seed> of every entry of both plans (conf/study.yaml, conf/levers.yaml)
progress: true        # the retrain's progress bar (stderr)
trust: false          # true: also load a model.zip only unpickling can (SB3's load: runs any code in it)
scratch: null         # where the scratch folder is created (null: the system's temporary folder)
# metrics.csv columns compared within a relative tolerance instead of bit for bit (column: rtol).
# Measured (docs/experiments.md): on the machine type a run was trained on, at a commit whose
# training code is the same, every column but the timing ones is bit-identical, so none is listed.
tolerance: {}
# On another machine type than the run's (its recorded CPU model and cores), the policy's float
# arithmetic (torch, the numba kernels) rounds differently and contacts amplify that: numeric
# differences are then shown as `differs` and do not fail (true: they are mismatches). The
# files' consistency (final.json against metrics.csv, model.zip intact) is checked on any machine.
strict: false
# final.json's eval_return (the mean return of the re-evaluated model.zip): relative tolerance
# (0 = bit-identical, as measured).
eval_rtol: 0.0
# Files whose changes since the run's commit can change its numbers: named in the output.
code:
  - cnfctl/core
  - cnfctl/envs
  - cnfctl/learners
  - cnfctl/runs.py
  - conf/algo
  - conf/controller
  - conf/env
  - conf/exploration
  - conf/flow
  - conf/policy
  - conf/train
  - conf/tuned
  - pyproject.toml
