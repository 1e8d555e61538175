# Submit every job of a sweep to Slurm through submitit (one array task per job; same job function
# as the other launchers). `cluster: local` runs the same path through submitit's LocalExecutor
# (subprocesses on this machine; what the tests use). A local one-node Slurm cluster to try it:
# scripts/slurm-local.sh up. Jobs that reach their time limit, are preempted or requeued checkpoint
# and resume in the same MLflow run (cnfctl/experiments/launch/slurm.py).
name: slurm
jobs: 16              # max array tasks running at once (slurm_array_parallelism)
cluster: slurm        # slurm | local
partition: null       # Slurm partition (null = the cluster's default)
time: 240             # minutes per job (timeout_min); the published budget takes ~20-40 min
cpus: 1               # cpus per task (= train.torch_threads plus the env); at least train.workers
# train.workers of the jobs (auto: launcher.cpus), so that a task asks for a core per worker process
workers: ${oc.select:train.workers,auto}
mem_gb: 4
folder: runs/submitit # submitit's pickles and logs (%j = job id); on a cluster: a shared filesystem
signal_delay_s: 90    # USR2 this long before the time limit: checkpoint, requeue (at most time/4)
max_timeouts: 3       # time limits a run may reach (requeued each time) before it ends KILLED
max_runs: 1000        # a sweep of more runs is refused (its size is printed at once); raise it to run one
