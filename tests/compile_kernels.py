"""Compile the numba kernels the test suite uses into numba's cache, once, before it starts.

On a fresh clone the cache (``cnfctl/core/__pycache__``) is empty, and every pytest worker and
every CLI subprocess that reaches a kernel first compiles it itself (tens of seconds per kernel
and hidden width, cnfctl/core/flow_kernels.py), several of them at once. tests/conftest.py runs
this script before the workers start; it compiles in three processes (:data:`PARTS`: the float32
flows, the float64 flows, the population means; about 110, 100 and 60 CPU seconds), so that
every later process loads the kernels instead. Only speed depends on it: a kernel it misses is
compiled where it is first called, as without it.

    python tests/compile_kernels.py            # every part, each in its own process
    python tests/compile_kernels.py float32    # one part (float32 | float64 | population)
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import torch

from cnfctl.core.flows import Flow

#: (hidden width, differentiable) of the flows the tests and their CLI runs build, per dtype:
#: the conf/ default 16, the tests' 8, and 32 of the tune space (conf/tune/) and tuned=cnf_ti.
FLOWS = {
    "float32": [(8, True), (16, True), (32, True)],
    "float64": [(8, True), (16, False)],
}
#: hidden widths of the population kernels (parameter-space search, float64)
POPULATION = [8, 16]


def compile_flows(dtype: torch.dtype, widths: list[tuple[int, bool]]) -> None:
    """Row-by-row and lane φ, J of each width; with ``grad`` the tape and backward kernels too."""
    for hidden, grad in widths:
        flow = Flow(3, layers=1, hidden=hidden, odd=True, init="xavier").to(dtype)
        with torch.no_grad():
            flow(torch.zeros(2, 3, dtype=dtype))  # rows
            flow(torch.zeros(40, 3, dtype=dtype))  # lanes
        if grad:
            phi, jac = flow(torch.zeros(40, 3, dtype=dtype, requires_grad=True))
            (phi.sum() + jac.sum()).backward()


def compile_population() -> None:
    """The population means of CNF-TI (each width) and of an MLP."""
    from cnfctl.learners.policies.means import MLPMean, build_cnf_mean
    from cnfctl.learners.search.population import PopulationMean

    means = [build_cnf_mean("cnf_ti", flow_layers=1, flow_hidden=h) for h in POPULATION]
    for mean in [*means, MLPMean(12, 6, [8], "tanh")]:
        pop = PopulationMean(mean.double())
        pop(np.zeros((2, pop.n_params)), np.zeros((2, 1, 12)))


#: what each of the three processes compiles
PARTS = {
    "float32": lambda: compile_flows(torch.float32, FLOWS["float32"]),
    "float64": lambda: compile_flows(torch.float64, FLOWS["float64"]),
    "population": compile_population,
}


def main(part: str | None = None) -> None:
    """Compile ``part``, or every part of :data:`PARTS` in a process of its own."""
    if part is not None:
        PARTS[part]()
        return
    procs = [subprocess.Popen([sys.executable, __file__, name]) for name in PARTS]
    for proc in procs:
        proc.wait()


if __name__ == "__main__":
    main(*sys.argv[1:2])
