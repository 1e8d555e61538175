# Run the jobs of a sweep one after the other in this process.
name: serial
jobs: 1
