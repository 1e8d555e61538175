"""The settings a policy is built from (docs/method.md, docs/learning.md): ``flow.*`` (the
learned flow φ), ``controller.*`` (the gains of the CNF controllers) and ``policy.*``; the
schemas that conf/flow/, conf/controller/ and conf/policy/ fill.

>>> from cnfctl.schema.fields import check_fields
>>> check_fields(FlowSettings(layers=1, hidden=8, init="xavier", scale_bound=2.0,
...     axis_scale=False, axis_gains=None, length_scale=1.0, order="xzz"), "flow.")
Traceback (most recent call last):
    ...
cnfctl.errors.ConfigError: flow.order='xzz' is invalid; it must be a permutation of 'xyz' (e.g. yxz)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from cnfctl.core.controller_settings import DAMPING_KINDS
from cnfctl.errors import require
from cnfctl.schema.fields import (
    Settings,
    at_least,
    boolean,
    choice,
    list_of_positive_ints,
    optional,
    positive,
    positive_int,
    setting,
)

__all__ = [
    "ACTIVATION_NAMES",
    "AXES",
    "CNF_KINDS",
    "FLOW_INITS",
    "POLICY_KINDS",
    "ControllerSettings",
    "FlowSettings",
    "PolicySettings",
    "axis_log_scale",
    "check_order",
]

#: ``policy.kind`` values whose Gaussian mean is a CNF controller.
CNF_KINDS = ("cnf_n", "cnf_ti")
#: ``policy.kind`` values: the CNF policies and the NN baseline (an MLP mean).
POLICY_KINDS = (*CNF_KINDS, "mlp")
#: Activation names of the config (``policy.activation``, ``algo.value_activation``).
ACTIVATION_NAMES = ("relu", "tanh", "elu", "selu")
#: ``flow.init`` values (:class:`cnfctl.core.flows.Flow`).
FLOW_INITS = ("identity", "xavier")
#: The workspace axes, in the observation's order; ``flow.order`` is a permutation of them.
AXES = "xyz"


def _order(v: Any) -> str | None:
    if isinstance(v, str) and sorted(v) == list(AXES):
        return None
    return f"is invalid; it must be a permutation of {AXES!r} (e.g. yxz)"


def check_order(order: Any) -> None:
    """A one-line ConfigError unless ``order`` is a permutation of :data:`AXES` (``flow.order``
    of a model's saved settings, which no schema typed)."""
    wrong = _order(order)
    require(wrong is None, f"flow.order={order!r} {wrong}")


def _gains(v: Any) -> str | None:
    if v is None:
        return None
    if not (isinstance(v, list | tuple) and len(v) == 3 and all(positive(g) is None for g in v)):
        return "must be null or 3 positive gains [N/m] (x, y, z), e.g. [1000,1000,50]"
    return None


def axis_log_scale(gains: list[float] | None, stiffness: float) -> list[float] | None:
    """The per-axis log-scales ``a_i = ½ ln(K_i / k)`` at which the CNF policy with identity
    couplings is linear consensus with gains ``K = diag(gains)`` (``k``: ``stiffness``;
    docs/method.md, F4: ``K_i = k e^{2 a_i}``). ``None``: no start value.

    >>> [round(a, 4) for a in axis_log_scale([1000.0, 1000.0, 50.0], 100.0)]
    [1.1513, 1.1513, -0.3466]
    """
    return None if gains is None else [0.5 * math.log(g / stiffness) for g in gains]


@dataclass(eq=False)
class FlowSettings(Settings):
    """The learned flow φ: R³ → R³ of the CNF policies (docs/method.md, "The flow φ")."""

    layers: int = setting(
        "flow depth K (pairs of RealNVP couplings); 0 = identity", "", at_least(0)
    )
    hidden: int = setting("width of the coupling MLPs s and t", "", positive_int)
    init: str = setting("identity (zeroed last layers) or xavier", "", choice(*FLOW_INITS))
    scale_bound: float = setting("bound b of the log-scales, b tanh(raw / b)", "", positive)
    axis_scale: bool = setting("a learned per-axis scale in front of the couplings", "", boolean)
    axis_gains: list[float] | None = setting(
        "the gains K the per-axis scale starts at (x, y, z); null = k", "N/m", _gains
    )
    length_scale: float = setting("the length unit the flow sees", "m", positive)
    order: str = setting("the order of the axes the flow sees", "", _order)

    def check_with(self, stiffness: float) -> None:
        """``axis_gains`` needs the per-axis scale, within its bound of ``stiffness``."""
        if self.axis_gains is None:
            return
        gains = list(self.axis_gains)
        require(
            self.axis_scale is True,
            f"flow.axis_gains={gains} sets the start of the per-axis scale: it needs "
            "flow.axis_scale=true",
        )
        b, k = self.scale_bound, stiffness
        for g, a in zip(gains, axis_log_scale(gains, k) or [], strict=True):
            require(
                abs(a) < b,
                f"flow.axis_gains: {g} is too far from controller.stiffness={k} for "
                f"flow.scale_bound={b} (allowed: k e^(±2 bound), i.e. "
                f"{k * math.exp(-2 * b):.3g} to {k * math.exp(2 * b):.3g} N/m)",
            )


def _axis_damping(v: Any) -> str | None:
    ok = v is None or (
        isinstance(v, list | tuple) and len(v) == 3 and all(positive(c) is None for c in v)
    )
    return None if ok else "must be null or 3 positive dampings [N s/m] (x, y, z), e.g. [10,10,20]"


def _damping(v: Any) -> str | None:
    return None if positive(v) is None else "must be a positive number (D > 0)"


@dataclass(eq=False)
class ControllerSettings(Settings):
    """The gains of the CNF controllers (docs/method.md, "Controllers")."""

    stiffness: float = setting("k of linear consensus u = -k (x_i - x_j) - c ẋ_i", "N/m", positive)
    damping: float = setting("c of that law", "N s/m", _damping)
    damping_kind: str = setting("constant c I, or flow J^T c J", "", choice(*DAMPING_KINDS))
    saturation: float | None = setting(
        "smooth saturation b tanh(u / b) of the mean force",
        "N",
        optional(positive, "none"),
    )
    axis_damping: list[float] | None = setting(
        "constant damping per world axis, diag(c_x, c_y, c_z); null = c I",
        "N s/m",
        _axis_damping,
        absent=None,
    )

    def check(self) -> None:
        """A damping per axis is a constant damping."""
        require(
            self.axis_damping is None or self.damping_kind == "constant",
            f"controller.axis_damping={list(self.axis_damping or [])} is a constant damping per "
            "axis: it needs controller.damping_kind=constant",
        )


def _activation(v: Any) -> str | None:
    return None if v is None else choice(*ACTIVATION_NAMES)(v)


@dataclass(eq=False)
class PolicySettings(Settings):
    """The policy: its name (in run names and tables) and kind; the NN's net."""

    name: str = setting("the policy's name in runs and tables")
    kind: str = setting("cnf_n | cnf_ti | mlp", "", choice(*POLICY_KINDS))
    net_arch: list[int] | None = setting("the NN's hidden layer widths", absent=None)
    activation: str | None = setting("the NN's activation", "", _activation, absent=None)

    def check(self) -> None:
        """The NN needs its net."""
        if self.kind == "mlp":
            wrong = list_of_positive_ints(self.net_arch) if self.net_arch is not None else "x"
            require(
                wrong is None,
                f"policy.net_arch={self.net_arch!r} must be a list of positive layer widths",
            )
            choice_wrong = choice(*ACTIVATION_NAMES)(self.activation)
            require(not choice_wrong, f"policy.activation={self.activation!r} {choice_wrong}")
