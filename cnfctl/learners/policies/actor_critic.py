"""PPO's policies for the dual-arm task (docs/learning.md): Gaussian mean = a CNF controller, or an
MLP. The means themselves and parameter-space search's policy:
:mod:`cnfctl.learners.policies.means`.

- :class:`CNFPolicy` — an SB3 :class:`~stable_baselines3.common.policies.ActorCriticPolicy` whose
  Gaussian mean is the CNF-N (Theorem 1) or CNF-TI (Theorem 2) controller of
  :mod:`cnfctl.core.controllers` on the two object points, with a learned flow
  (:class:`cnfctl.core.flows.Flow`, odd for CNF-TI) and a learned state-independent log-std. The
  value function is SB3's MLP on the observation. The policy "latent" is the raw observation
  (``net_arch["pi"] == []``); SB3's linear ``action_net`` is replaced by :class:`CNFMean` and the
  optimizer rebuilt, so every optimized parameter is used (flow, log-std, value net).
- The NN baseline is SB3's own ``MlpPolicy`` (:func:`policy_spec` with ``policy.kind=mlp``).

Observation ``[p_s, v_s, p_p, v_p]`` (12) -> agents ``x = (p_s, p_p)``, ``xdot = (v_s, v_p)``
(agent 0 = socket, agent 1 = peg, ``n = 2``, ``d = 3``); action ``[f_s, f_p]`` (6). Gravity is
compensated by the environment, so the mean is the consensus and damping part of the controller.

With an identity flow (``flow.init=identity`` at the start, or ``flow.layers=0``) both reduce to
linear consensus, the gains convention of the whole code base:

>>> import torch, gymnasium as gym
>>> obs_space = gym.spaces.Box(-10, 10, (12,)); act_space = gym.spaces.Box(-10, 10, (6,))
>>> pol = CNFPolicy(obs_space, act_space, lambda _: 3e-4, kind="cnf_ti", flow_layers=0,
...                 stiffness=100.0, damping=10.0)
>>> obs = torch.tensor([[0.0, 0, 0, 0, 0, 0, 0.1, 0, 0, 0, 0, 0]])
>>> pol.mean_actions(obs) + 0.0                 # f_s = +k * 0.1, f_p = -k * 0.1 along x
tensor([[ 10.,   0.,   0., -10.,   0.,   0.]])
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import torch
from gymnasium import spaces
from stable_baselines3.common.distributions import StateDependentNoiseDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from cnfctl.config import load_defaults
from cnfctl.core.axis_scale import is_axis_scale
from cnfctl.errors import ConfigError
from cnfctl.learners.policies.means import (
    CNF_KEYS,
    CNFMean,
    CNFSpec,
    activation,
    build_cnf_mean,
)
from cnfctl.schema import TrainConfig
from cnfctl.schema.learners import SDE_FEATURES
from cnfctl.schema.policy import CNF_KINDS, POLICY_KINDS

__all__ = ["CNFMean", "CNFPolicy", "GainNoise", "policy_spec"]

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)

#: Adam settings of every policy: SB3's eps, and torch's fused CPU kernel (one kernel for all
#: parameter tensors instead of ~10 small ops per tensor; the flows have ~25 tensors).
OPTIMIZER_KWARGS = {"eps": 1e-5, "fused": True}


@lru_cache(maxsize=1)
def _sde_defaults() -> dict[str, Any]:
    """gSDE's settings of ``conf/algo/ppo.yaml`` (for a model saved without them)."""
    algo = load_defaults("algo/ppo")
    return {k: algo[k] for k in ("sde_features", "sde_feature_scale", "sde_white_std")}


def _value_net() -> list[int]:
    """The value net of ``conf/algo/ppo.yaml``."""
    return [int(w) for w in load_defaults("algo/ppo")["value_net"]]


def relative_position(obs: torch.Tensor, scale: float) -> torch.Tensor:
    """``(p_s − p_p) / scale`` (..., 3) from ``obs (..., 12) = [p_s, v_s, p_p, v_p]``: the
    consensus error of the two objects, the gSDE features of ``sde_features="relative"``."""
    return (obs[..., 0:3] - obs[..., 6:9]) * (1.0 / scale)


class GainNoise(StateDependentNoiseDistribution):
    """gSDE (SB3's :class:`StateDependentNoiseDistribution`) plus white per-step noise of fixed
    std ``white_std`` [N]: ``a = μ(s) + θ^T z(s) + white_std · ε_t`` with θ the held exploration
    matrix, ε_t ~ N(0, I) drawn every step. Log-probabilities use the per-step Gaussian of variance
    ``(z² @ σ²) + white_std²`` (as gSDE itself treats θ's part: independent across steps).

    With ``z = (p_s − p_p) / scale`` (``relative_position``) θ is a random linear feedback, a
    perturbation of the consensus gains that vanishes at consensus; the white part keeps the
    likelihood finite there."""

    def __init__(self, action_dim: int, white_std: float = 0.0, **kwargs: Any) -> None:
        super().__init__(action_dim, **kwargs)
        self.white_var = float(white_std) ** 2

    def proba_distribution(
        self, mean_actions: torch.Tensor, log_std: torch.Tensor, latent_sde: torch.Tensor
    ) -> GainNoise:
        super().proba_distribution(mean_actions, log_std, latent_sde)
        if self.white_var > 0:
            var = torch.mm(self._latent_sde**2, self.get_std(log_std) ** 2)
            self.distribution = torch.distributions.Normal(
                mean_actions, torch.sqrt(var + self.white_var)
            )
        return self

    def sample(self) -> torch.Tensor:
        actions = super().sample()
        if self.white_var > 0:
            actions = actions + math.sqrt(self.white_var) * torch.randn_like(actions)
        return actions


class CNFPolicy(ActorCriticPolicy):
    """SB3 actor-critic policy with a CNF controller as Gaussian mean (docs/learning.md).

    Extra keyword arguments (all plain values, so ``PPO.save``/``PPO.load`` round-trip them):
    ``kind`` (``cnf_n`` | ``cnf_ti``) and the settings of its
    :class:`~cnfctl.learners.policies.means.CNFSpec`
    (:data:`~cnfctl.learners.policies.means.CNF_KEYS`: ``flow_layers``, ..., ``stiffness``,
    ``damping``, ``damping_kind``, ``saturation``); with gSDE (``use_sde=True``) ``sde_features``
    (``latent``: SB3's, the raw observation; ``relative``: the objects' relative position /
    ``sde_feature_scale``) and ``sde_white_std`` (N, see :class:`GainNoise`). A setting not given
    (a model saved by an older cnfctl) has its value of conf/. The rest goes to
    :class:`ActorCriticPolicy`; ``net_arch`` must keep ``pi=[]`` (the mean needs the raw
    observation) and sets the value net with ``vf=[...]``. Trainable parameters: the flow,
    ``log_std`` ((6,), or gSDE's (features, 6)) and the value net; nothing else.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        *,
        kind: str,
        **kwargs: Any,
    ) -> None:
        cnf = {k: kwargs.pop(k) for k in CNF_KEYS if k in kwargs}
        sde = {k: kwargs.pop(k, v) for k, v in _sde_defaults().items()}
        fixed_axis_scale = bool(kwargs.pop("fixed_axis_scale", False))
        if sde["sde_features"] not in SDE_FEATURES:
            raise ConfigError(
                f"CNFPolicy sde_features '{sde['sde_features']}' is unknown "
                f"(choose from: {', '.join(SDE_FEATURES)})"
            )
        if kind not in CNF_KINDS:
            raise ConfigError(f"CNFPolicy kind '{kind}' is unknown (choose cnf_n or cnf_ti)")
        if observation_space.shape != (12,) or action_space.shape != (6,):
            raise ConfigError(
                f"CNFPolicy needs observations (12,) and actions (6,), got "
                f"{observation_space.shape} and {action_space.shape}"
            )
        net_arch = kwargs.pop("net_arch", None) or {"pi": [], "vf": _value_net()}
        if not isinstance(net_arch, dict) or net_arch.get("pi"):
            raise ConfigError(f"CNFPolicy net_arch must be dict(pi=[], vf=[...]), got {net_arch}")
        self._cnf_kwargs = {
            "kind": kind,
            **CNFSpec.from_kwargs(kind, cnf).kwargs(),
            "sde_features": str(sde["sde_features"]),
            "sde_feature_scale": float(sde["sde_feature_scale"]),
            "sde_white_std": float(sde["sde_white_std"]),
            "fixed_axis_scale": fixed_axis_scale,
        }
        super().__init__(observation_space, action_space, lr_schedule, net_arch=net_arch, **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)  # value net (orthogonal init), log_std, a Linear action_net
        c = self._cnf_kwargs
        self.action_net = build_cnf_mean(c["kind"], **{k: c[k] for k in CNF_KEYS})
        if self.use_sde and (c["sde_features"] == "relative" or c["sde_white_std"] > 0):
            dist = self.action_dist
            self.action_dist = GainNoise(
                dist.action_dim,
                white_std=c["sde_white_std"],
                full_std=dist.full_std,
                use_expln=dist.use_expln,
                squash_output=dist.bijector is not None,
                learn_features=dist.learn_features,
            )
            n_features = 3 if c["sde_features"] == "relative" else self.features_dim
            _, self.log_std = self.action_dist.proba_distribution_net(
                latent_dim=self.features_dim,
                latent_sde_dim=n_features,
                log_std_init=self.log_std_init,
            )
        for p in self.fixed_parameters():
            p.requires_grad_(False)
        # The optimizer built by super() holds the discarded Linear: rebuild it over what is
        # used and learned.
        fixed = {id(p) for p in self.fixed_parameters()}
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            [p for p in self.parameters() if id(p) not in fixed],
            lr=lr_schedule(1),
            **self.optimizer_kwargs,
        )

    def fixed_parameters(self) -> list[nn.Parameter]:
        """Parameters no update changes: the flow's per-axis scale with ``algo.search=couplings``
        (``fixed_axis_scale``; fixed consensus gains ``K = diag(flow.axis_gains)``), else none."""
        if not self._cnf_kwargs["fixed_axis_scale"]:
            return []
        return [p for n, p in self.action_net.named_parameters() if is_axis_scale(n)]

    def forward(
        self, obs: torch.Tensor, deterministic: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Action, value and log-probability (the rollout hot path, batch ``n_envs``, no grad).

        Same distribution as SB3's (diagonal Gaussian, state-independent ``log_std``), with the
        Gaussian written out instead of building a ``torch.distributions.Normal`` every step:
        ``a = mean + std * eps``, ``log p(a) = sum(-eps^2 / 2 - log_std - log sqrt(2 pi))``.
        With gSDE (``algo.use_sde``) SB3's own forward runs (its noise depends on the state).
        """
        if self.use_sde:
            return super().forward(obs, deterministic)
        features = self.extract_features(obs)
        mean = self.action_net(features)
        values = self.value_net(self.mlp_extractor.forward_critic(features))
        log_std = self.log_std
        if deterministic:
            actions = mean
            log_prob = (-log_std - _LOG_SQRT_2PI).sum().expand(mean.shape[0])
        else:
            eps = torch.randn_like(mean)
            actions = torch.addcmul(mean, eps, log_std.exp())
            log_prob = (eps.square().mul(-0.5) - log_std - _LOG_SQRT_2PI).sum(-1)
        return actions, values, log_prob

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Any:
        if self.use_sde and self._cnf_kwargs["sde_features"] == "relative":
            # latent_pi is the raw observation (net_arch pi=[]): noise on the relative position
            mean = self.action_net(latent_pi)
            z = relative_position(latent_pi, self._cnf_kwargs["sde_feature_scale"])
            return self.action_dist.proba_distribution(mean, self.log_std, z)
        return super()._get_action_dist_from_latent(latent_pi)

    @property
    def flow(self) -> nn.Module:
        """The learned flow phi of the mean."""
        return self.action_net.flow

    def mean_actions(self, obs: torch.Tensor) -> torch.Tensor:
        """The (unclipped) Gaussian mean for a batch of observations."""
        return self.action_net(self.extract_features(obs))  # type: ignore[arg-type]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(self._cnf_kwargs)
        return data


def policy_spec(cfg: TrainConfig) -> tuple[type[ActorCriticPolicy] | str, dict[str, Any]]:
    """``(policy, policy_kwargs)`` for ``PPO(policy, env, policy_kwargs=...)`` from a training
    config.

    Reads ``policy.kind``, ``flow.*``, ``controller.*``, ``algo.log_std_init``, ``algo.value_net``
    and ``algo.value_activation`` (and ``policy.net_arch``/``policy.activation`` for ``mlp``; the NN
    baseline uses the value activation for its mean net too when they agree, else its own).
    """
    kind, pol, algo = cfg.policy.kind, cfg.policy, cfg.algo
    vf = [int(w) for w in algo.value_net]
    if kind == "mlp":
        act = activation(pol.activation)
        if act is not activation(algo.value_activation):
            raise ConfigError(
                f"policy.activation={pol.activation} must equal "
                f"algo.value_activation={algo.value_activation} (SB3's MlpPolicy has one)"
            )
        pi = [int(w) for w in pol.net_arch]
        return "MlpPolicy", {
            "net_arch": {"pi": pi, "vf": vf},
            "activation_fn": act,
            "log_std_init": float(algo.log_std_init),
            "optimizer_kwargs": dict(OPTIMIZER_KWARGS),
            **({"full_std": algo.sde_full_std} if algo.use_sde else {}),
        }
    if kind not in POLICY_KINDS:
        raise ConfigError(f"unknown policy.kind '{kind}' (choose from: {', '.join(POLICY_KINDS)})")
    sde = {"full_std": algo.sde_full_std} if algo.use_sde else {}
    return CNFPolicy, {
        **sde,
        "kind": kind,
        **CNFSpec.from_config(cfg).kwargs(),
        "sde_features": algo.sde_features,
        "sde_feature_scale": float(algo.sde_feature_scale),
        "sde_white_std": float(algo.sde_white_std),
        "fixed_axis_scale": algo.search == "couplings",
        "net_arch": {"pi": [], "vf": vf},
        "activation_fn": activation(algo.value_activation),
        "log_std_init": float(algo.log_std_init),
        "optimizer_kwargs": dict(OPTIMIZER_KWARGS),
    }
