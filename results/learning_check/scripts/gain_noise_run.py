# Exploration only (EXPLORATION.md, session 3; what became `exploration=gains`): gSDE whose noise
# features are chosen from the relative state of the two objects, FEATS=e|ed|1 (comma list:
# (p_s - p_p) / E0, (v_s - v_p) / V0, a constant 1), plus WHITE [N] of white per-step noise and
# WARMUP value-only epochs. Usage (from a checkout of commit 703d15a):
#   FEATS=e WHITE=0.5 WARMUP=2 .venv/bin/python results/learning_check/scripts/gain_noise_run.py \
#       train policy=cnf_ti seed=1 train.epochs=40 train.eval_every=5 \
#       algo.use_sde=true algo.sde_sample_freq=250 ...
"""Experiment: gain-space exploration through gSDE on relative features."""
import os
import sys

import torch

import cnfctl.policies as P

E0 = float(os.environ.get("E0", "0.05"))
V0 = float(os.environ.get("V0", "0.5"))
FEATS = os.environ.get("FEATS", "e,ed,1").split(",")
NF = sum(1 if k == "1" else 3 for k in FEATS)


def features(obs):
    o = obs.reshape(*obs.shape[:-1], 4, 3)
    e = (o[..., 0, :] - o[..., 2, :]) / E0
    ed = (o[..., 1, :] - o[..., 3, :]) / V0
    parts = {"e": e, "ed": ed, "1": torch.ones_like(e[..., :1])}
    return torch.cat([parts[k] for k in FEATS], -1)


WHITE = float(os.environ.get("WHITE", "0"))  # std [N] of an extra white (per-step) noise floor
from stable_baselines3.common.distributions import StateDependentNoiseDistribution as _SDE
from torch.distributions import Normal


class _SDEWhite(_SDE):
    def proba_distribution(self, mean_actions, log_std, latent_sde):
        super().proba_distribution(mean_actions, log_std, latent_sde)
        if WHITE > 0:
            var = torch.mm(self._latent_sde ** 2, self.get_std(log_std) ** 2)
            self.distribution = Normal(mean_actions, torch.sqrt(var + WHITE ** 2))
        return self

    def sample(self):
        a = super().sample()
        return a + WHITE * torch.randn_like(a) if WHITE > 0 else a


_build = P.CNFPolicy._build


def build(self, lr_schedule):
    _build(self, lr_schedule)
    if self.use_sde:
        if WHITE > 0:
            self.action_dist.__class__ = _SDEWhite
        _, self.log_std = self.action_dist.proba_distribution_net(
            latent_dim=12, latent_sde_dim=NF, log_std_init=self.log_std_init
        )
        self.optimizer = self.optimizer_class(
            self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )


def dist(self, latent_pi):
    mean = self.action_net(latent_pi)
    if not self.use_sde:
        return self.action_dist.proba_distribution(mean, self.log_std)
    return self.action_dist.proba_distribution(mean, self.log_std, features(latent_pi))


WARMUP = int(os.environ.get("WARMUP", "0"))  # epochs of value-only updates (policy frozen)
import cnfctl.train as T

_run_epoch = T.run_epoch


def run_epoch(model, vec_env, seed, epoch, per_epoch):
    frozen = epoch <= WARMUP
    for p in [*model.policy.action_net.parameters(), model.policy.log_std]:
        p.requires_grad_(not frozen)
    return _run_epoch(model, vec_env, seed, epoch, per_epoch)


T.run_epoch = run_epoch
P.CNFPolicy._build = build
P.CNFPolicy._get_action_dist_from_latent = dist
from cnfctl.cli import app  # noqa: E402

app(sys.argv[1:])
