# The training loop of `cnfctl train` (cnfctl/learners/loop.py). Defaults = the published budget:
# 200 epochs x 20 episodes x 250 steps (env.horizon) = 10^6 env steps per run.
epochs: 200
episodes_per_epoch: 20    # one epoch = one PPO rollout + update of episodes_per_epoch * horizon steps
# Parallel envs of PPO in one process (DummyVecEnv; one batched policy call per step for all of
# them). Must divide episodes_per_epoch, so every epoch holds whole episodes (PPO n_steps =
# episodes * horizon / n_envs). One env per episode of the epoch collects the same data (same
# episodes per epoch, GAE over whole episodes, same minibatches) in the fewest policy calls: about
# twice as fast as 4 envs. (ARS runs one env per candidate episode, see conf/algo/ars.yaml.)
n_envs: ${train.episodes_per_epoch}
checkpoint_every: 5       # epochs; model + optimizer + RNG states + metrics so far. MLflow metrics
                          # are flushed at each checkpoint (so a resumed run never logs an epoch twice)
eval_every: 10            # epochs; deterministic evaluation (mean action), and always at the end
eval_episodes: 20
# Evaluation episode j starts from env.reset(seed=eval_seed + j): the same held-out starts for every
# run, policy and epoch. Training: env i of a run with seed s is seeded from (s * 1000 + i, epoch).
eval_seed: 1000000
# The precise final evaluation of a finished run (final.json: heldout_success_rate,
# heldout_episodes, heldout_ci95 = 95 % Wilson interval): episode j from reset(seed=heldout_seed + j),
# offset 0, disjoint from the training, evaluation, validation and Table I starts
# (cnfctl/learners/heldout.py; docs/experiments.md, "Held-out starts").
heldout_episodes: 100
heldout_seed: 3000000
torch_threads: 1          # per job: tiny nets, batch n_envs; more threads only add contention
# Processes that step one run's envs (cnfctl/envs/workers.py): env i in process i mod workers (0 =
# the run's own), for ARS/CMA-ES the candidates of an update and for PPO its n_envs, each lockstep
# step one round trip per worker; the episodes and metrics are bit for bit those of workers=1.
# auto: this machine's cores shared by launcher.jobs (serial: all of them; local jobs=2 on 2 cores:
# 1); in a Slurm task (launcher=slurm) the task's launcher.cpus. An integer asks Slurm for that
# many cpus per task. Workers run torch on one thread and ignore the signals the run handles.
# Default 1: two workers on 2 cores gave 0.96-1.04x the one-process rate on a machine other jobs
# shared and ~1.6x only while both cores were free (results/bench/workers.md); auto or 2 on a
# machine whose cores are yours.
workers: 1
progress: true            # a tqdm bar per run (stderr)
# At the end of a finished run: learning_curve.png always; gif=true also renders rollout.gif, one
# deterministic episode from reset(seed=eval_seed) in gif_frames frames (a few seconds per run).
gif: true
gif_frames: 12
out: runs/train           # run folders: <out>/<experiment>/<run_id>/
