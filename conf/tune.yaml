# `cnfctl tune policy=cnf_ti [OVERRIDES...]`: an Optuna study of short training runs (cnfctl/experiments/tune/tune.py).
#
#   cnfctl tune policy=cnf_ti                      # 24 trials x 10^5 env steps, TPE + median pruner
#   cnfctl tune policy=nn launcher=local launcher.jobs=2
#   cnfctl tune policy=cnf_ti tune.trials=32       # rerun: continues the study, runs 8 more trials
#   cnfctl train tuned=cnf_ti                      # train with the best trial's settings
#   cnfctl tune algo=ars policy=cnf_ti             # parameter-space search: space conf/tune/ars_cnf_ti.yaml
#
# The search space of a policy is conf/tune/<policy>.yaml (ars_<policy>.yaml with algo=ars). Every other key is
# the training config: the same groups as conf/train.yaml (keep the two lists in step; a test
# checks), so any training override (env.horizon=..., algo.batch_size=...) applies to every trial.
# Fairness: trials and budget live here, never in a policy's search space, so every policy gets
# the same number of trials of the same budget.
defaults:
  - tune_schema   # the typed schema every value is checked against (cnfctl/schema/commands.py)
  - flow: default
  - controller: default
  - policy: cnf_ti
  - env: dual_arm
  - train: default
  - algo: ppo
  - exploration: white
  - tracking: default
  - launcher: serial
  - _self_

seed: 0              # every trial trains with this seed (same env starts: trials differ only by settings)
experiment: tune     # MLflow experiment of the study's parent run and its trial runs

train:
  progress: false    # no progress bar per trial; `cnfctl tune` prints one line per trial
  checkpoint_every: 1000  # trials are short: a checkpoint only at the end
  gif: false         # no rollout.gif per trial (the job would draw one at each trial's end)

tune:
  trials: 24                 # COMPLETE + PRUNED trials of the study; a rerun only runs the missing ones
  budget: 100000             # env steps per trial, rounded up to whole epochs (train.epochs is set from it)
  space: null                # search space: conf/tune/<space>.yaml, or a path to a YAML file;
                             # null = <policy.name> with PPO, ars_<policy.name> with algo=ars
  study: null                # Optuna study name (a rerun continues it); null = the same name as space
  out: runs/tune             # <out>/<study>/: summary.md, importance.png, tuned.yaml
  storage: ${tune.out}/optuna.db   # the Optuna SQLite file (all studies)
  write_to: null             # where the best settings go; null = conf/tuned/<study>.yaml (cnfctl train tuned=<study>)
  seed: 0                    # TPE sampler seed (trial k samples with seed + k)
  startup_trials: 8          # TPE: random trials before it models the objective
  # Objective (maximized): mean training success rate over the last `objective_epochs` epochs
  # (with exploration noise; 20 episodes per epoch at the published settings, so 100 episodes),
  # plus return_weight x their mean episode return as a tie-break (1e-6: a return of -500 weighs
  # 5e-4, less than one more success in 100 episodes). Deterministic evaluations are logged, not
  # optimized; Table I (eval-offsets) is never an objective.
  objective_epochs: 5
  return_weight: 1.0e-6
  # Median pruner on the per-epoch value (that epoch's success rate + return_weight x return):
  # a trial is stopped when it is below the median of earlier trials at the same epoch.
  pruner:
    startup_trials: 5        # no pruning until this many trials are done
    warmup_epochs: 5         # no pruning in a trial's first epochs
  top: 5                     # trials listed in the summary
