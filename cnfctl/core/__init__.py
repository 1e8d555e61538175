"""The math core: the flow φ, graphs, the CNF controllers and the point-mass closed loop.

Plain torch and numpy; the only project module it uses is :mod:`cnfctl.errors` (no
configuration files, no simulator, no learner, no tracking store). What it computes is
docs/method.md.
"""
