"""Policies for the dual-arm task (docs/learning.md): Gaussian mean = a CNF controller, or an MLP.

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
from pathlib import Path
from typing import Any

import torch
from gymnasium import spaces
from stable_baselines3.common.distributions import StateDependentNoiseDistribution
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from cnfctl.core import controllers, graphs
from cnfctl.core.axis_scale import AxisScaledFlow, LengthScaledFlow
from cnfctl.core.flows import Flow
from cnfctl.errors import ConfigError, is_int, is_number, require

#: ``policy.kind`` values whose Gaussian mean is a CNF controller.
CNF_KINDS = ("cnf_n", "cnf_ti")
#: ``policy.kind`` values: the CNF policies and the NN baseline (an MLP mean).
POLICY_KINDS = (*CNF_KINDS, "mlp")
KINDS = POLICY_KINDS
#: What gSDE's noise depends on (``algo.sde_features``): SB3's latent (the observation), or
#: the objects' relative position (:func:`relative_position`).
SDE_FEATURES = ("latent", "relative")
#: Activation names of the config (``policy.activation``, ``algo.value_activation``).
ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "selu": nn.SELU,
}
ACTIVATION_NAMES = tuple(ACTIVATIONS)
#: ``flow.init`` values (:class:`cnfctl.core.flows.Flow`).
FLOW_INITS = ("identity", "xavier")


_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)

#: Adam settings of every policy: SB3's eps, and torch's fused CPU kernel (one kernel for all
#: parameter tensors instead of ~10 small ops per tensor; the flows have ~25 tensors).
OPTIMIZER_KWARGS = {"eps": 1e-5, "fused": True}


def activation(name: str) -> type[nn.Module]:
    """The torch activation class for a config name (``relu``, ``tanh``, ``elu``, ``selu``)."""
    if name not in ACTIVATIONS:
        raise ConfigError(f"unknown activation '{name}' (choose from: {', '.join(ACTIVATIONS)})")
    return ACTIVATIONS[name]


def split_agents(obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``obs (..., 12) = [p_s, v_s, p_p, v_p]`` -> ``x, xdot`` of shape ``(..., 2, 3)``."""
    o = obs.reshape(*obs.shape[:-1], 4, 3)
    return o[..., 0::2, :], o[..., 1::2, :]


class CNFMean(nn.Module):
    """The Gaussian mean of a CNF policy: observation (..., 12) -> forces ``[f_s, f_p]`` (..., 6).

    ``kind="cnf_ti"``: ``u = controllers.cnf_ti(flow, x, xdot, stiffness, damping, damping_kind)``
    (docs/method.md, "Controllers", Theorem 2; the flow must be odd). ``kind="cnf_n"``: ``u =
    controllers.cnf_n(flow, x, xdot, L, ...)`` with ``L`` the unnormalized Laplacian of the complete
    graph on 2 agents (Theorem 1). Gains follow the shared convention (identity flow -> ``u_i = -k
    (x_i - x_j) - c xdot_i``); they are constants, only the flow is learned.

    ``saturation`` (N, optional): the mean becomes ``b tanh(u / b)`` per component, a smooth
    version of the clipping the environment applies anyway (``|f| <= force_limit``). Without it,
    a mean beyond the bound is clipped by the env, so the return does not depend on it and its
    policy gradient is noise; with it the mean stays in the action box and keeps a gradient.
    """

    def __init__(
        self,
        kind: str,
        flow: nn.Module,
        stiffness: float,
        damping: float,
        damping_kind: str = "constant",
        saturation: float | None = None,
    ) -> None:
        super().__init__()
        if kind not in CNF_KINDS:
            raise ConfigError(f"CNFMean kind '{kind}' is not a CNF policy (choose cnf_n or cnf_ti)")
        self.kind = kind
        self.flow = flow
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self.damping_kind = damping_kind
        self.saturation = None if saturation is None else float(saturation)
        self._law = controllers.cnf_ti if kind == "cnf_ti" else controllers.cnf_n
        if kind == "cnf_n":
            lap = graphs.laplacian(graphs.adjacency("complete", 2))
            self.register_buffer(
                "laplacian", torch.as_tensor(lap, dtype=torch.float32), persistent=False
            )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x, xdot = split_agents(obs)
        if self.kind == "cnf_ti":
            u = self._law(self.flow, x, xdot, self.stiffness, self.damping, self.damping_kind)
        else:
            u = self._law(
                self.flow, x, xdot, self.laplacian, self.stiffness, self.damping, self.damping_kind
            )
        u = u.reshape(*obs.shape[:-1], 6)
        if self.saturation is not None:
            b = self.saturation
            u = torch.tanh(u * (1.0 / b)) * b
        return u

    def extra_repr(self) -> str:
        return (
            f"kind={self.kind}, stiffness={self.stiffness}, damping={self.damping}, "
            f"damping_kind={self.damping_kind}, saturation={self.saturation}"
        )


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
    ``kind`` (``cnf_n`` | ``cnf_ti``), ``flow_layers``, ``flow_hidden``, ``flow_init``
    (``identity`` | ``xavier``), ``scale_bound``, ``flow_axis_scale`` (a learned per-axis scale in
    front of the flow, :class:`cnfctl.core.axis_scale.AxisScaledFlow`), ``stiffness``, ``damping``,
    ``damping_kind``,
    ``saturation`` (None or N, see :class:`CNFMean`); with gSDE (``use_sde=True``)
    ``sde_features`` (``latent``: SB3's, the raw observation; ``relative``: the objects' relative
    position / ``sde_feature_scale``) and ``sde_white_std`` (N, see :class:`GainNoise`).
    The rest goes to :class:`ActorCriticPolicy`; ``net_arch`` must keep ``pi=[]`` (the mean needs
    the raw observation) and sets the value net with ``vf=[...]``.
    Trainable parameters: the flow, ``log_std`` ((6,), or gSDE's (features, 6)) and the value
    net; nothing else.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        *,
        kind: str = "cnf_ti",
        flow_layers: int = 2,
        flow_hidden: int = 16,
        flow_init: str = "identity",
        scale_bound: float = 2.0,
        flow_axis_scale: bool = False,
        flow_length_scale: float = 1.0,
        stiffness: float = 100.0,
        damping: float = 10.0,
        damping_kind: str = "constant",
        saturation: float | None = None,
        sde_features: str = "latent",
        sde_feature_scale: float = 0.05,
        sde_white_std: float = 0.0,
        **kwargs: Any,
    ) -> None:
        if sde_features not in SDE_FEATURES:
            raise ConfigError(
                f"CNFPolicy sde_features '{sde_features}' is unknown "
                f"(choose from: {', '.join(SDE_FEATURES)})"
            )
        if kind not in CNF_KINDS:
            raise ConfigError(f"CNFPolicy kind '{kind}' is unknown (choose cnf_n or cnf_ti)")
        if observation_space.shape != (12,) or action_space.shape != (6,):
            raise ConfigError(
                f"CNFPolicy needs observations (12,) and actions (6,), got "
                f"{observation_space.shape} and {action_space.shape}"
            )
        net_arch = kwargs.pop("net_arch", None) or {"pi": [], "vf": [32, 32]}
        if not isinstance(net_arch, dict) or net_arch.get("pi"):
            raise ConfigError(f"CNFPolicy net_arch must be dict(pi=[], vf=[...]), got {net_arch}")
        self._cnf_kwargs = {
            "kind": kind,
            "flow_layers": int(flow_layers),
            "flow_hidden": int(flow_hidden),
            "flow_init": flow_init,
            "scale_bound": float(scale_bound),
            "flow_axis_scale": bool(flow_axis_scale),
            "flow_length_scale": float(flow_length_scale),
            "stiffness": float(stiffness),
            "damping": float(damping),
            "damping_kind": damping_kind,
            "saturation": None if saturation is None else float(saturation),
            "sde_features": sde_features,
            "sde_feature_scale": float(sde_feature_scale),
            "sde_white_std": float(sde_white_std),
        }
        super().__init__(observation_space, action_space, lr_schedule, net_arch=net_arch, **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)  # value net (orthogonal init), log_std, a Linear action_net
        c = self._cnf_kwargs
        mean_keys = (
            "flow_layers",
            "flow_hidden",
            "flow_init",
            "scale_bound",
            "flow_axis_scale",
            "flow_length_scale",
            "stiffness",
            "damping",
            "damping_kind",
            "saturation",
        )
        self.action_net = build_cnf_mean(c["kind"], **{k: c[k] for k in mean_keys})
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
        # The optimizer built by super() holds the discarded Linear: rebuild it over what is used.
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )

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


def policy_spec(cfg: Any) -> tuple[type[ActorCriticPolicy] | str, dict[str, Any]]:
    """``(policy, policy_kwargs)`` for ``PPO(policy, env, policy_kwargs=...)`` from a config dict.

    Reads ``policy.kind``, ``flow.*``, ``controller.*``, ``algo.log_std_init``, ``algo.value_net``
    and ``algo.value_activation`` (and ``policy.net_arch``/``policy.activation`` for ``mlp``; the NN
    baseline uses the value activation for its mean net too when they agree, else its own).
    """
    kind = cfg["policy"]["kind"]
    algo = cfg["algo"]
    vf = [int(w) for w in algo["value_net"]]
    if kind == "mlp":
        act = activation(cfg["policy"]["activation"])
        if act is not activation(algo["value_activation"]):
            raise ConfigError(
                f"policy.activation={cfg['policy']['activation']} must equal "
                f"algo.value_activation={algo['value_activation']} (SB3's MlpPolicy has one)"
            )
        pi = [int(w) for w in cfg["policy"]["net_arch"]]
        return "MlpPolicy", {
            "net_arch": {"pi": pi, "vf": vf},
            "activation_fn": act,
            "log_std_init": float(algo["log_std_init"]),
            "optimizer_kwargs": dict(OPTIMIZER_KWARGS),
            **({"full_std": bool(algo["sde_full_std"])} if algo["use_sde"] else {}),
        }
    if kind not in KINDS:
        raise ConfigError(f"unknown policy.kind '{kind}' (choose from: {', '.join(KINDS)})")
    flow, ctrl = cfg["flow"], cfg["controller"]
    sde = {"full_std": bool(algo["sde_full_std"])} if algo["use_sde"] else {}
    return CNFPolicy, {
        **sde,
        "kind": kind,
        "flow_layers": int(flow["layers"]),
        "flow_hidden": int(flow["hidden"]),
        "flow_init": str(flow["init"]),
        "scale_bound": float(flow["scale_bound"]),
        "flow_axis_scale": bool(flow["axis_scale"]),
        "flow_length_scale": float(flow["length_scale"]),
        "stiffness": float(ctrl["stiffness"]),
        "damping": float(ctrl["damping"]),
        "damping_kind": str(ctrl["damping_kind"]),
        "saturation": None if ctrl["saturation"] is None else float(ctrl["saturation"]),
        "sde_features": str(algo["sde_features"]),
        "sde_feature_scale": float(algo["sde_feature_scale"]),
        "sde_white_std": float(algo["sde_white_std"]),
        "net_arch": {"pi": [], "vf": vf},
        "activation_fn": activation(algo["value_activation"]),
        "log_std_init": float(algo["log_std_init"]),
        "optimizer_kwargs": dict(OPTIMIZER_KWARGS),
    }


# ----------------------------------------------------------------------------- parameter search


class MLPMean(nn.Module):
    """The NN baseline's mean for parameter-space search: an MLP observation (12) -> forces (6).

    ``net_arch`` hidden widths, ``activation`` (``tanh`` | ``relu`` | ``elu`` | ``selu``) between
    the layers, none after the last. The last layer starts at zero (zero force, the arms hold
    still), the others with PyTorch's default init. Parameters ``layers.{i}.weight`` (out, in),
    ``layers.{i}.bias``.
    """

    kind = "mlp"

    def __init__(self, obs_dim: int, act_dim: int, net_arch: list[int], activation: str) -> None:
        super().__init__()
        widths = [obs_dim, *[int(w) for w in net_arch], act_dim]
        pairs = zip(widths[:-1], widths[1:], strict=True)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in pairs)
        self.activation_name = activation
        self.act = ACTIVATIONS[activation]() if activation in ACTIVATIONS else None
        if self.act is None:
            raise ConfigError(
                f"unknown activation '{activation}' (choose from: {', '.join(ACTIVATIONS)})"
            )
        with torch.no_grad():
            self.layers[-1].weight.zero_()
            self.layers[-1].bias.zero_()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = obs
        for i, layer in enumerate(self.layers):
            h = layer(h)
            if i < len(self.layers) - 1:
                h = self.act(h)
        return h


#: ``algo.search`` values of parameter-space search (see :class:`MeanPolicy`).
SEARCHES = ("all", "heads")


class MeanPolicy(BasePolicy):
    """A deterministic SB3 policy whose action is a mean module (parameter-space search, ARS).

    ``kind`` ``cnf_ti`` | ``cnf_n``: :class:`CNFMean` with the same keyword arguments as
    :class:`CNFPolicy` (``flow_layers``, ``flow_hidden``, ``flow_init``, ``scale_bound``,
    ``flow_axis_scale``, ``stiffness``, ``damping``, ``damping_kind``, ``saturation``), starting
    at its identity flow (linear consensus); ``kind="mlp"``: :class:`MLPMean` (``net_arch``,
    ``activation``). The trainable parameters are the mean's and nothing else: the vector that
    :func:`torch.nn.utils.parameters_to_vector` lays out and the search perturbs.

    ``normalize_observations`` (NN only): the mean sees ``(obs − μ) / σ``, with the running
    statistics ``obs_mean``, ``obs_var``, ``obs_count`` (buffers, not searched) that the learner
    updates after every update from the observations it collected (ARS V2).

    ``search`` (:data:`SEARCHES`): ``all`` searches every parameter of the mean; ``heads`` only
    the output layers of the flow's conditioner networks (``W3``, ``b3``) and the per-axis scale:
    the hidden layers keep their initial (random) weights, so the searched ``s`` and ``t`` are
    linear in fixed random features — a 14x smaller search space for the 2 x 16 flow. What
    :meth:`parameters` yields (and the search perturbs); every tensor is still in the state dict.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        kind: str = "cnf_ti",
        net_arch: list[int] | None = None,
        activation: str = "tanh",
        normalize_observations: bool = False,
        search: str = "all",
        **cnf_kwargs: Any,
    ) -> None:
        super().__init__(observation_space, action_space, squash_output=False)
        obs_dim, act_dim = observation_space.shape[0], action_space.shape[0]
        if search not in SEARCHES:
            raise ConfigError(f"search={search!r} is unknown (choose from: {', '.join(SEARCHES)})")
        self.search = search
        self._kwargs = {
            "kind": kind,
            "net_arch": list(net_arch or []),
            "activation": activation,
            "normalize_observations": bool(normalize_observations),
            "search": search,
            **cnf_kwargs,
        }
        if kind == "mlp":
            self.mean = MLPMean(obs_dim, act_dim, list(net_arch or []), activation)
        else:
            self.mean = build_cnf_mean(kind, **cnf_kwargs)
        self.normalize_observations = bool(normalize_observations)
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_var", torch.ones(obs_dim))
        self.register_buffer("obs_count", torch.zeros(()))

    def searched(self) -> list[str]:
        """Names (within :attr:`mean`) of the parameters the search perturbs, in order."""
        names = [name for name, _ in self.mean.named_parameters()]
        if self.search == "all":
            return names
        return [n for n in names if n.endswith(("_W3", "_b3", ".raw", "raw"))]

    def parameters(self, recurse: bool = True) -> Any:  # noqa: ARG002
        """The searched parameters of the mean (see ``search``)."""
        own = dict(self.mean.named_parameters())
        return iter([own[n] for n in self.searched()])

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        """``(obs − μ) / σ`` with ``normalize_observations``, else ``obs``."""
        if not self.normalize_observations:
            return obs
        return (obs - self.obs_mean) / torch.sqrt(self.obs_var + 1e-8)

    def forward(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:  # noqa: ARG002
        return self.mean(self.normalize(obs))

    def _predict(self, observation: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        return self.forward(observation)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {
            "observation_space": self.observation_space,
            "action_space": self.action_space,
            **self._kwargs,
        }


def build_cnf_mean(
    kind: str,
    *,
    flow_layers: int = 2,
    flow_hidden: int = 16,
    flow_init: str = "identity",
    scale_bound: float = 2.0,
    flow_axis_scale: bool = False,
    flow_length_scale: float = 1.0,
    stiffness: float = 100.0,
    damping: float = 10.0,
    damping_kind: str = "constant",
    saturation: float | None = None,
) -> CNFMean:
    """A :class:`CNFMean` with its flow (:func:`build_flow`)."""
    flow = build_flow(
        kind, flow_layers, flow_hidden, flow_init, scale_bound, flow_axis_scale, flow_length_scale
    )
    return CNFMean(kind, flow, float(stiffness), float(damping), damping_kind, saturation)


def build_flow(
    kind: str,
    layers: int,
    hidden: int,
    init: str = "identity",
    scale_bound: float = 2.0,
    axis_scale: bool = False,
    length_scale: float = 1.0,
) -> nn.Module:
    """The flow φ: R^3 -> R^3 of a CNF policy (the ``flow`` group): odd for CNF-TI, behind a
    learned per-axis scale with ``axis_scale``, on coordinates in units of ``length_scale`` [m]
    (docs/method.md, "The flow φ", F4 and F5)."""
    flow: nn.Module = Flow(
        3,
        layers=int(layers),
        hidden=int(hidden),
        odd=kind == "cnf_ti",
        init=init,
        scale_bound=float(scale_bound),
    )
    if axis_scale:
        flow = AxisScaledFlow(flow)
    if float(length_scale) != 1.0:
        flow = LengthScaledFlow(flow, float(length_scale))
    return flow


# ----------------------------------------------------------------------------- configuration


def validate(cfg: dict[str, Any]) -> None:
    """Check the keys a policy is built from: ``policy.*``, ``flow.*`` and ``controller.*`` of a
    resolved training config (a one-line ConfigError at the first problem)."""
    kind = cfg["policy"]["kind"]
    require(
        kind in POLICY_KINDS,
        f"policy.kind={kind!r} is unknown (choose from: {', '.join(POLICY_KINDS)})",
    )
    validate_flow(cfg["flow"])
    controllers.check_settings(cfg["controller"])
    sat = cfg["controller"]["saturation"]
    require(
        sat is None or (is_number(sat) and sat > 0),
        f"controller.saturation={sat!r} must be null (none) or a positive force [N]",
    )
    if kind == "mlp":
        arch = cfg["policy"].get("net_arch")
        require(
            isinstance(arch, list) and all(is_int(w) and w > 0 for w in arch),
            f"policy.net_arch={arch!r} must be a list of positive layer widths",
        )
        act = cfg["policy"].get("activation")
        require(
            act in ACTIVATION_NAMES,
            f"policy.activation={act!r} is unknown (choose from: {', '.join(ACTIVATION_NAMES)})",
        )


def validate_flow(flow: dict[str, Any]) -> None:
    """Check the ``flow`` group (the settings of :func:`build_flow`)."""
    layers, hidden, bound = flow["layers"], flow["hidden"], flow["scale_bound"]
    require(
        is_int(layers) and layers >= 0,
        f"flow.layers={layers!r} must be an integer >= 0 (0 = identity flow)",
    )
    require(is_int(hidden) and hidden > 0, f"flow.hidden={hidden!r} must be a positive integer")
    require(
        flow["init"] in FLOW_INITS,
        f"flow.init={flow['init']!r} is unknown (choose from: {', '.join(FLOW_INITS)})",
    )
    require(is_number(bound) and bound > 0, f"flow.scale_bound={bound!r} must be a positive number")
    require(
        isinstance(flow["axis_scale"], bool),
        f"flow.axis_scale={flow['axis_scale']!r} must be true/false",
    )
    require(
        is_number(flow["length_scale"]) and flow["length_scale"] > 0,
        f"flow.length_scale={flow['length_scale']!r} must be a positive length [m]",
    )


# ----------------------------------------------------------------------------- saved models


def custom_objects(model_zip: Path) -> dict[str, Any]:
    """What ``PPO.load`` / ``ARS.load`` must be given to load ``model_zip``: the policy class if
    the zip names it by the module path of an older cnfctl (``cnfctl.policies.CNFPolicy``, before
    the policies moved here), else nothing. The class name is read from the zip's ``data``
    without unpickling anything.
    """
    import base64
    import json
    import pickletools
    import zipfile

    with zipfile.ZipFile(model_zip) as z:
        data = json.loads(z.read("data"))
    serialized = (data.get("policy_class") or {}).get(":serialized:")
    if not serialized:
        return {}
    ops = pickletools.genops(base64.b64decode(serialized))
    strings = [arg for _, arg, _ in ops if isinstance(arg, str)]
    if len(strings) < 2 or strings[0] != "cnfctl.policies":
        return {}
    cls = {"CNFPolicy": CNFPolicy, "MeanPolicy": MeanPolicy}.get(strings[1])
    return {} if cls is None else {"policy_class": cls}
