"""The policies' means: observation (12) -> forces ``[f_s, f_p]`` (6), as CNF controllers or an
MLP (docs/learning.md), and :class:`MeanPolicy`, the deterministic policy parameter-space search
perturbs (ARS, CMA-ES; :mod:`cnfctl.learners.search.population` evaluates it for a population).

The CNF settings are one frozen record, :class:`CNFSpec` (``policy.kind``, ``flow.*``,
``controller.*``), built from a training config; a model saved without some of them (by an older
cnfctl) gets the values of ``conf/`` for those (:meth:`CNFSpec.from_kwargs`): conf/ is the only
home of the defaults. The values the settings may take, and their checks, are the schema's
(:mod:`cnfctl.schema.policy`, no torch).

>>> spec = CNFSpec.from_kwargs("cnf_ti", {"flow_layers": 0})
>>> spec.flow_layers, spec.stiffness, spec.damping        # the rest: conf/flow, conf/controller
(0, 100.0, 10.0)
>>> mean = build_cnf_mean("cnf_ti", flow_layers=0)
>>> mean(torch.tensor([[0.0, 0, 0, 0, 0, 0, 0.1, 0, 0, 0, 0, 0]])) + 0.0
tensor([[ 10.,   0.,   0., -10.,   0.,   0.]])
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from functools import lru_cache
from typing import Any

import torch
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from torch import nn

from cnfctl.config import load_defaults
from cnfctl.core import controllers, graphs
from cnfctl.core.axis_scale import AxisScaledFlow, LengthScaledFlow, is_axis_scale
from cnfctl.core.flows import Flow
from cnfctl.errors import ConfigError, require_choice
from cnfctl.schema import ControllerSettings, FlowSettings, TrainConfig
from cnfctl.schema.learners import SEARCHES
from cnfctl.schema.policy import ACTIVATION_NAMES, AXES, CNF_KINDS, axis_log_scale, check_order

#: The torch class of each activation name of the config (:data:`ACTIVATION_NAMES`, in order).
ACTIVATIONS: dict[str, type[nn.Module]] = dict(
    zip(ACTIVATION_NAMES, (nn.ReLU, nn.Tanh, nn.ELU, nn.SELU), strict=True)
)


def reorder_axes(a: Any, perm: list[int] | None) -> Any:
    """``a`` (..., 3k), torch or numpy, with each 3-vector's components taken in the order
    ``perm`` (``None``: ``a`` itself) — the observation or forces on the flow's axes (F6)."""
    if perm is None:
        return a
    return a.reshape(*a.shape[:-1], -1, 3)[..., perm].reshape(a.shape)


def axis_permutation(order: str) -> list[int] | None:
    """The indices ``perm`` with ``x_flow = x[perm]`` for ``flow.order`` (docs/method.md, F6), or
    ``None`` for the observation's own order.

    >>> axis_permutation("yxz"), axis_permutation("xyz")
    ([1, 0, 2], None)
    """
    perm = [AXES.index(a) for a in order]
    return None if perm == list(range(len(AXES))) else perm


def activation(name: str) -> type[nn.Module]:
    """The torch activation class for a config name (``relu``, ``tanh``, ``elu``, ``selu``)."""
    if name not in ACTIVATIONS:
        raise ConfigError(f"unknown activation '{name}' (choose from: {', '.join(ACTIVATIONS)})")
    return ACTIVATIONS[name]


@dataclass(frozen=True)
class CNFSpec:
    """The settings of a CNF policy's mean, one record (``policy.kind``, ``flow.*``,
    ``controller.*``; docs/learning.md). The field names are the keyword arguments models are
    saved with."""

    kind: str  # cnf_n | cnf_ti
    flow_layers: int
    flow_hidden: int
    flow_init: str
    scale_bound: float
    flow_axis_scale: bool
    flow_axis_gains: list[float] | None
    flow_length_scale: float
    flow_order: str
    stiffness: float
    damping: float
    damping_kind: str
    saturation: float | None
    axis_damping: list[float] | None = None

    def __post_init__(self) -> None:
        check_order(self.flow_order)

    @classmethod
    def from_config(cls, cfg: TrainConfig) -> CNFSpec:
        """The spec of a training config (its ``policy.kind``, ``flow`` and ``controller``)."""
        return cls.from_settings(cfg.policy.kind, cfg.flow, cfg.controller)

    @classmethod
    def from_settings(cls, kind: str, flow: FlowSettings, ctrl: ControllerSettings) -> CNFSpec:
        """The spec of policy ``kind`` with the ``flow`` and ``controller`` settings."""
        return cls(
            kind=str(kind),
            flow_layers=int(flow.layers),
            flow_hidden=int(flow.hidden),
            flow_init=str(flow.init),
            scale_bound=float(flow.scale_bound),
            flow_axis_scale=bool(flow.axis_scale),
            flow_axis_gains=_gains(flow.axis_gains),
            flow_length_scale=float(flow.length_scale),
            flow_order=str(flow.order),
            stiffness=float(ctrl.stiffness),
            damping=float(ctrl.damping),
            damping_kind=str(ctrl.damping_kind),
            saturation=None if ctrl.saturation is None else float(ctrl.saturation),
            axis_damping=_gains(ctrl.axis_damping),
        )

    @classmethod
    def from_kwargs(cls, kind: str, kwargs: dict[str, Any]) -> CNFSpec:
        """The spec of saved keyword arguments (:data:`CNF_KEYS`); a key they lack has the value
        of ``conf/flow/default.yaml`` / ``conf/controller/default.yaml``."""
        unknown = sorted(set(kwargs) - set(CNF_KEYS))
        if unknown:
            raise ConfigError(f"unknown CNF policy setting {unknown[0]!r} (known: {CNF_KEYS})")
        return cls(**{**_conf_kwargs(), **kwargs, "kind": kind})

    def kwargs(self) -> dict[str, Any]:
        """The keyword arguments of the mean (every field but ``kind``)."""
        out = asdict(self)
        del out["kind"]
        return out


#: The keyword arguments of a CNF mean (the fields of :class:`CNFSpec` but ``kind``).
CNF_KEYS = tuple(f.name for f in fields(CNFSpec) if f.name != "kind")


@lru_cache(maxsize=1)
def _conf_kwargs() -> dict[str, Any]:
    """The CNF settings of conf/ (the flow and controller groups' defaults), as kwargs."""
    flow = FlowSettings(**load_defaults("flow/default"))
    ctrl = ControllerSettings(**load_defaults("controller/default"))
    return CNFSpec.from_settings(CNF_KINDS[0], flow, ctrl).kwargs()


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
        damping_kind: str,
        saturation: float | None,
        order: str,
        axis_damping: list[float] | None = None,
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
        self.order = order
        self.perm = axis_permutation(order)  # the flow's axes (F6); None: the observation's
        self.inverse_perm = None if self.perm is None else [self.perm.index(i) for i in range(3)]
        self.axis_damping = None if axis_damping is None else [float(c) for c in axis_damping]
        if self.axis_damping is not None:  # diag(c_x, c_y, c_z) on the flow's axes (F6)
            axes = [self.axis_damping[i] for i in self.perm or range(3)]
            self.register_buffer("damping_axes", torch.tensor(axes), persistent=False)
        if kind == "cnf_n":
            lap = graphs.laplacian(graphs.adjacency("complete", 2))
            self.register_buffer(
                "laplacian", torch.as_tensor(lap, dtype=torch.float32), persistent=False
            )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        obs = reorder_axes(obs, self.perm)  # the law on the flow's axes (F6), forces back after
        x, xdot = split_agents(obs)
        c = self.damping if self.axis_damping is None else self.damping_axes
        if self.kind == "cnf_ti":
            u = self._law(self.flow, x, xdot, self.stiffness, c, self.damping_kind)
        else:
            u = self._law(self.flow, x, xdot, self.laplacian, self.stiffness, c, self.damping_kind)
        u = u.reshape(*obs.shape[:-1], 6)
        u = reorder_axes(u, self.inverse_perm)
        if self.saturation is not None:
            b = self.saturation
            u = torch.tanh(u * (1.0 / b)) * b
        return u

    def extra_repr(self) -> str:
        return (
            f"kind={self.kind}, stiffness={self.stiffness}, damping={self.damping}, "
            f"damping_kind={self.damping_kind}, saturation={self.saturation}, order={self.order}"
            + ("" if self.axis_damping is None else f", axis_damping={self.axis_damping}")
        )


def build_cnf_mean(kind: str, **kwargs: Any) -> CNFMean:
    """A :class:`CNFMean` with its flow (:func:`build_flow`) of the :class:`CNFSpec` ``kind`` and
    ``kwargs`` (:meth:`CNFSpec.from_kwargs`: the settings not given are conf/'s)."""
    s = CNFSpec.from_kwargs(kind, kwargs)
    flow = build_flow(
        kind,
        s.flow_layers,
        s.flow_hidden,
        s.flow_init,
        s.scale_bound,
        s.flow_axis_scale,
        s.flow_length_scale,
        axis_log_scale(s.flow_axis_gains, s.stiffness),
    )
    return CNFMean(
        kind,
        flow,
        s.stiffness,
        s.damping,
        s.damping_kind,
        s.saturation,
        s.flow_order,
        s.axis_damping,
    )


def _gains(value: Any) -> list[float] | None:
    """``flow.axis_gains`` as a list of floats (``None``: not set)."""
    return None if value is None else [float(g) for g in value]


def build_flow(
    kind: str,
    layers: int,
    hidden: int,
    init: str,
    scale_bound: float,
    axis_scale: bool,
    length_scale: float,
    axis_start: list[float] | None = None,
) -> nn.Module:
    """The flow φ: R^3 -> R^3 of a CNF policy (the ``flow`` group): odd for CNF-TI, behind a
    learned per-axis scale with ``axis_scale`` (starting at the log-scales ``axis_start``,
    default 0), on coordinates in units of ``length_scale`` [m] (docs/method.md, "The flow φ",
    F4 and F5)."""
    flow: nn.Module = Flow(
        3,
        layers=int(layers),
        hidden=int(hidden),
        odd=kind == "cnf_ti",
        init=init,
        scale_bound=float(scale_bound),
    )
    if axis_scale:
        flow = AxisScaledFlow(flow, axis_start)
    if float(length_scale) != 1.0:
        flow = LengthScaledFlow(flow, float(length_scale))
    return flow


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


class MeanPolicy(BasePolicy):
    """A deterministic SB3 policy whose action is a mean module (parameter-space search, ARS).

    ``kind`` ``cnf_ti`` | ``cnf_n``: :class:`CNFMean` of the :class:`CNFSpec` given by the
    keyword arguments (:data:`CNF_KEYS`, as
    :class:`~cnfctl.learners.policies.actor_critic.CNFPolicy`'s), starting at its identity flow
    (linear consensus); ``kind="mlp"``: :class:`MLPMean` (``net_arch``, ``activation``). The
    trainable parameters are the mean's and nothing else: the vector that
    :func:`torch.nn.utils.parameters_to_vector` lays out and the search perturbs.

    ``normalize_observations`` (NN only): the mean sees ``(obs − μ) / σ``, with the running
    statistics ``obs_mean``, ``obs_var``, ``obs_count`` (buffers, not searched) that the learner
    updates after every update from the observations it collected (ARS V2).

    ``search`` (:data:`SEARCHES`): ``all`` searches every parameter of the mean; ``heads`` only
    the output layers of the flow's conditioner networks (``W3``, ``b3``) and the per-axis scale:
    the hidden layers keep their initial (random) weights, so the searched ``s`` and ``t`` are
    linear in fixed random features — a 14x smaller search space for the 2 x 16 flow;
    ``couplings`` every parameter but the per-axis scale (``flow.axis_scale=true``), which keeps
    its start ``flow.axis_gains``: the paper's couplings in fixed per-axis-scaled coordinates,
    i.e. fixed consensus gains ``K = diag(axis_gains)`` at the identity flow. What
    :meth:`parameters` yields (and the search perturbs); every tensor is still in the state dict.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        kind: str,
        net_arch: list[int] | None = None,
        activation: str | None = None,
        normalize_observations: bool = False,
        search: str = "all",
        **cnf_kwargs: Any,
    ) -> None:
        super().__init__(observation_space, action_space, squash_output=False)
        obs_dim, act_dim = observation_space.shape[0], action_space.shape[0]
        require_choice("search", search, SEARCHES)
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
            self.mean = MLPMean(obs_dim, act_dim, list(net_arch or []), str(activation))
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
        if self.search == "couplings":
            return [n for n in names if not is_axis_scale(n)]
        return [n for n in names if n.endswith(("_W3", "_b3")) or is_axis_scale(n)]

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
