# @package _global_
# CNF-N policy (docs/method.md Theorem 1, docs/learning.md): Gaussian mean = CNF-N controller on the complete graph of
# the two object points (unnormalized Laplacian) with a learned flow; learned log-std.
policy:
  name: cnf_n
  kind: cnf_n      # cnf_n | cnf_ti | mlp
flow:
  layers: 1        # published: 1 flow layer of width 16
  hidden: 16
