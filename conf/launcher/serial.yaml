# Run the jobs of a sweep one after the other in this process.
name: serial
jobs: 1
max_runs: 1000       # a sweep of more runs is refused (its size is printed at once); raise it to run one
