# Exploration only: gSDE whose noise features are the relative state of the two objects,
# [(p_s - p_p) / E0, (v_s - v_p) / V0, 1] (7 features), so a held exploration matrix is a random
# perturbation of the feedback gains plus a constant force bias. Usage:
#   E0=0.05 V0=0.5 .venv/bin/python results/learning_check/scripts/relative_gsde_run.py train \
#       algo.use_sde=true algo.sde_sample_freq=250 ...
"""Experiment: gain-space exploration through gSDE on relative features."""
import os
import sys

import torch

import cnfctl.policies as P

E0 = float(os.environ.get("E0", "0.05"))
V0 = float(os.environ.get("V0", "0.5"))


def features(obs):
    o = obs.reshape(*obs.shape[:-1], 4, 3)
    e = (o[..., 0, :] - o[..., 2, :]) / E0
    ed = (o[..., 1, :] - o[..., 3, :]) / V0
    return torch.cat([e, ed, torch.ones_like(e[..., :1])], -1)


_build = P.CNFPolicy._build


def build(self, lr_schedule):
    _build(self, lr_schedule)
    if self.use_sde:
        _, self.log_std = self.action_dist.proba_distribution_net(
            latent_dim=12, latent_sde_dim=7, log_std_init=self.log_std_init
        )
        self.optimizer = self.optimizer_class(
            self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )


def dist(self, latent_pi):
    mean = self.action_net(latent_pi)
    if not self.use_sde:
        return self.action_dist.proba_distribution(mean, self.log_std)
    return self.action_dist.proba_distribution(mean, self.log_std, features(latent_pi))


P.CNFPolicy._build = build
P.CNFPolicy._get_action_dist_from_latent = dist
from cnfctl.cli import app  # noqa: E402

app(sys.argv[1:])
