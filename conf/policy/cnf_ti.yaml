# @package _global_
# CNF-TI policy (docs/method.md Theorem 2, docs/learning.md): Gaussian mean = translation-invariant CNF controller on
# x = (p_socket, p_peg) with a learned ODD flow; state-independent learned log-std.
policy:
  name: cnf_ti
  kind: cnf_ti     # cnf_n | cnf_ti | mlp
flow:
  layers: 2        # published: 2 flow layers of width 16
  hidden: 16
