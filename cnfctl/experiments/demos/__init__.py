"""The demos (``cnfctl demo``): :mod:`~cnfctl.experiments.demos.pointmass_demo` (point-mass
consensus under a CNF controller, paper Figs. 4-5) and
:mod:`~cnfctl.experiments.demos.dualarm_demo` (rollouts of a hand-written controller on the
dual-arm task)."""
