# Exploration only (EXPLORATION.md, session 3): the RealNVP couplings of a flow.axis_scale=true
# policy train at FACTOR x the learning rate of everything else (Adam param groups; SB3 resets every
# group's lr each update, so the factor is re-applied after it). Usage:
#   FACTOR=0.1 python coupling_lr_run.py train policy=cnf_ti exploration=gains flow.axis_scale=true ...
import os
import sys

from stable_baselines3 import PPO

import cnfctl.policies as P

FACTOR = float(os.environ.get("FACTOR", "0.1"))
_build = P.CNFPolicy._build


def build(self, lr_schedule):
    _build(self, lr_schedule)
    inner = {id(p) for p in self.flow.flow.parameters()}
    couplings = [p for p in self.parameters() if id(p) in inner]
    rest = [p for p in self.parameters() if id(p) not in inner]
    self.optimizer = self.optimizer_class(
        [{"params": rest}, {"params": couplings, "name": "couplings"}],
        lr=lr_schedule(1), **self.optimizer_kwargs,
    )


_upd = PPO._update_learning_rate


def update_lr(self, optimizers):
    _upd(self, optimizers)
    for g in self.policy.optimizer.param_groups:
        if g.get("name") == "couplings":
            g["lr"] *= FACTOR


P.CNFPolicy._build = build
PPO._update_learning_rate = update_lr
from cnfctl.cli import app  # noqa: E402

app(sys.argv[1:])
