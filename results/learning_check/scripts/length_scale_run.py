# Exploration only (EXPLORATION.md, session 3, run S7): the CNF policies' flow acting on coordinates in units of ELL metres,
# phi_l(x) = ELL * phi(x / ELL), J_l(x) = J(x / ELL) (identity stays identity; odd stays odd).
# Usage: ELL=0.05 python length_scale_run.py train policy=cnf_ti ...
import os
import sys

import torch
from torch import nn

import cnfctl.policies as P

ELL = float(os.environ.get("ELL", "0.05"))


class Rescaled(nn.Module):
    def __init__(self, flow, ell):
        super().__init__()
        self.flow, self.ell = flow, ell
        self.d, self.odd, self.layers = flow.d, flow.odd, flow.layers

    def forward(self, x):
        phi, jac = self.flow(x * (1.0 / self.ell))
        return phi * self.ell, jac

    def phi(self, x):
        return self.flow.phi(x * (1.0 / self.ell)) * self.ell


_build = P.CNFPolicy._build


def build(self, lr_schedule):
    _build(self, lr_schedule)
    self.action_net.flow = Rescaled(self.action_net.flow, ELL)


P.CNFPolicy._build = build
from cnfctl.cli import app  # noqa: E402

app(sys.argv[1:])
