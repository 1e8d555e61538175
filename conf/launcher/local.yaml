# Run the jobs of a sweep in parallel worker processes on this machine (ProcessPoolExecutor).
# Each job uses train.torch_threads threads; jobs = number of cores is a good choice.
name: local
jobs: 2
start_method: spawn   # spawn | forkserver (never fork: torch and PyBullet do not survive it)
max_runs: 1000       # a sweep of more runs is refused (its size is printed at once); raise it to run one
