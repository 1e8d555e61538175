# Exploration only (EXPLORATION.md runs I, K, M, N, O): a CNF-TI policy whose flow is preceded by a
# learned per-axis log-scale. Usage: .venv/bin/python results/learning_check/scripts/scaled_flow_run.py
#   train policy=cnf_ti flow.layers=0 algo.learning_rate=1e-3 experiment=explore-K
"""Experiment: CNF-TI flow preceded by a learned per-axis log-scale (ActNorm-like, odd, identity init)."""
import sys, torch
from torch import nn
import cnfctl.policies as P

class ScaledFlow(nn.Module):
    def __init__(self, flow):
        super().__init__()
        self.inner = flow
        self.log_scale = nn.Parameter(torch.zeros(flow.d))
        self.d, self.odd, self.layers = flow.d, flow.odd, flow.layers
    def forward(self, x):
        a = torch.exp(self.log_scale)
        if self.inner.layers == 0:
            phi = x * a
            jac = torch.diag_embed(a.expand_as(x))
            return phi, jac
        phi, jac = self.inner(x * a)
        return phi, jac * a
    def phi(self, x):
        return self.forward(x)[0]

orig_init = P.CNFMean.__init__
def init(self, kind, flow, *a, **k):
    orig_init(self, kind, ScaledFlow(flow), *a, **k)
P.CNFMean.__init__ = init
from cnfctl.cli import app
app(sys.argv[1:])
