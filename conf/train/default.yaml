# The training loop of `cnfctl train` (cnfctl/train.py). Defaults = the published budget:
# 200 epochs x 20 episodes x 250 steps (env.horizon) = 10^6 env steps per run.
epochs: 200
episodes_per_epoch: 20    # one epoch = one PPO rollout + update of episodes_per_epoch * horizon steps
# Parallel envs in one process (DummyVecEnv; the policy forward is batched over them). Must divide
# episodes_per_epoch, so every epoch holds whole episodes (PPO n_steps = episodes * horizon / n_envs).
n_envs: 4
checkpoint_every: 5       # epochs; model + optimizer + RNG states + metrics so far. MLflow metrics
                          # are flushed at each checkpoint (so a resumed run never logs an epoch twice)
eval_every: 10            # epochs; deterministic evaluation (mean action), and always at the end
eval_episodes: 20
# Evaluation episode j starts from env.reset(seed=eval_seed + j): the same held-out starts for every
# run, policy and epoch. Training: env i of a run with seed s is seeded from (s * 1000 + i, epoch).
eval_seed: 1000000
torch_threads: 1          # per job: tiny nets, batch n_envs; more threads only add contention
progress: true            # a tqdm bar per run (stderr)
out: runs/train           # run folders: <out>/<experiment>/<run_id>/
