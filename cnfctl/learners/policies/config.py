"""The settings a policy is built from, checked: ``policy.*``, ``flow.*`` and ``controller.*`` of
a resolved training config (one-line :class:`~cnfctl.errors.ConfigError` at the first problem),
and the values they may take.

Plain Python (no torch, no Stable-Baselines3), so a bad setting is refused before the policies'
modules are imported; :mod:`cnfctl.learners.policies.means` and
:mod:`cnfctl.learners.policies.actor_critic` take the values from here.

>>> validate_flow({"layers": 1, "hidden": 8, "init": "xavier", "scale_bound": 2.0,
...                "axis_scale": False, "length_scale": 1.0, "order": "xzz"})
Traceback (most recent call last):
    ...
cnfctl.errors.ConfigError: flow.order='xzz' is invalid; it must be a permutation of 'xyz' (e.g. yxz)
"""

from __future__ import annotations

import math
from typing import Any

from cnfctl.core.controller_settings import check_settings
from cnfctl.errors import ConfigError, is_int, is_number, require, require_choice

__all__ = [
    "ACTIVATION_NAMES",
    "AXES",
    "CNF_KINDS",
    "FLOW_INITS",
    "POLICY_KINDS",
    "axis_log_scale",
    "check_order",
    "check_search_scale",
    "validate",
    "validate_axis_gains",
    "validate_flow",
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


def check_order(order: Any) -> None:
    """Raise a one-line ConfigError unless ``flow.order`` is a permutation of :data:`AXES`."""
    if not (isinstance(order, str) and sorted(order) == list(AXES)):
        raise ConfigError(
            f"flow.order={order!r} is invalid; it must be a permutation of {AXES!r} (e.g. yxz)"
        )


def check_search_scale(cfg: dict[str, Any], search: str) -> None:
    """The policy side of ``algo.search`` (every learner's): a value other than ``all`` names
    parts of the flow, and ``couplings`` (every parameter but the per-axis scale, i.e. fixed
    consensus gains ``K = diag(flow.axis_gains)``) needs that scale."""
    require(
        search == "all" or cfg["policy"]["kind"] != "mlp",
        f"algo.search={search} needs a CNF policy (it names parts of the flow)",
    )
    require(
        search != "couplings" or cfg["flow"]["axis_scale"] is True,
        "algo.search=couplings keeps the per-axis scale fixed: it needs flow.axis_scale=true "
        "(without the scale every parameter is a coupling's: use algo.search=all)",
    )


def axis_log_scale(gains: list[float] | None, stiffness: float) -> list[float] | None:
    """The per-axis log-scales ``a_i = ½ ln(K_i / k)`` at which the CNF policy with identity
    couplings is linear consensus with gains ``K = diag(gains)`` (``k``: ``stiffness``;
    docs/method.md, F4: ``K_i = k e^{2 a_i}``). ``None``: no start value.

    >>> [round(a, 4) for a in axis_log_scale([1000.0, 1000.0, 50.0], 100.0)]
    [1.1513, 1.1513, -0.3466]
    """
    return None if gains is None else [0.5 * math.log(g / stiffness) for g in gains]


def validate(cfg: dict[str, Any]) -> None:
    """Check the keys a policy is built from: ``policy.*``, ``flow.*`` and ``controller.*`` of a
    resolved training config (a one-line ConfigError at the first problem)."""
    kind = cfg["policy"]["kind"]
    require_choice("policy.kind", kind, POLICY_KINDS)
    validate_flow(cfg["flow"])
    check_settings(cfg["controller"])
    validate_axis_gains(cfg["flow"], cfg["controller"]["stiffness"])
    _check_axis_damping(cfg["controller"])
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
        require_choice("policy.activation", act, ACTIVATION_NAMES)


def _check_axis_damping(ctrl: dict[str, Any]) -> None:
    """``controller.axis_damping``: null, or 3 positive dampings [N s/m] with constant damping."""
    axes = ctrl.get("axis_damping")
    if axes is None:
        return
    require(
        isinstance(axes, list | tuple)
        and len(axes) == 3
        and all(is_number(c) for c in axes)
        and all(c > 0 for c in axes),
        f"controller.axis_damping={axes!r} must be null or 3 positive dampings [N s/m] (x, y, z), "
        "e.g. [10,10,20]",
    )
    require(
        ctrl["damping_kind"] == "constant",
        f"controller.axis_damping={list(axes)} is a constant damping per axis: it needs "
        "controller.damping_kind=constant",
    )


def validate_flow(flow: dict[str, Any]) -> None:
    """Check the ``flow`` group (the settings of
    :func:`cnfctl.learners.policies.means.build_flow`)."""
    layers, hidden, bound = flow["layers"], flow["hidden"], flow["scale_bound"]
    require(
        is_int(layers) and layers >= 0,
        f"flow.layers={layers!r} must be an integer >= 0 (0 = identity flow)",
    )
    require(is_int(hidden) and hidden > 0, f"flow.hidden={hidden!r} must be a positive integer")
    require_choice("flow.init", flow["init"], FLOW_INITS)
    require(is_number(bound) and bound > 0, f"flow.scale_bound={bound!r} must be a positive number")
    require(
        isinstance(flow["axis_scale"], bool),
        f"flow.axis_scale={flow['axis_scale']!r} must be true/false",
    )
    require(
        is_number(flow["length_scale"]) and flow["length_scale"] > 0,
        f"flow.length_scale={flow['length_scale']!r} must be a positive length [m]",
    )
    check_order(flow["order"])


def validate_axis_gains(flow: dict[str, Any], stiffness: float) -> None:
    """Check ``flow.axis_gains``: null, or 3 positive gains [N/m] the per-axis scale can start at
    (``flow.axis_scale=true``; ``|½ ln(K_i / k)| < flow.scale_bound``)."""
    gains = flow.get("axis_gains")
    if gains is None:
        return
    require(
        isinstance(gains, list | tuple) and len(gains) == 3 and all(is_number(g) for g in gains),
        f"flow.axis_gains={gains!r} must be null or 3 gains [N/m] (x, y, z), e.g. [1000,1000,50]",
    )
    require(
        all(g > 0 for g in gains), f"flow.axis_gains={list(gains)} must be positive gains [N/m]"
    )
    require(
        flow["axis_scale"] is True,
        f"flow.axis_gains={list(gains)} sets the start of the per-axis scale: it needs "
        "flow.axis_scale=true",
    )
    bound = flow["scale_bound"]
    for g, a in zip(gains, axis_log_scale(list(gains), stiffness), strict=True):
        require(
            abs(a) < bound,
            f"flow.axis_gains: {g} is too far from controller.stiffness={stiffness} for "
            f"flow.scale_bound={bound} (allowed: k e^(±2 bound), i.e. "
            f"{stiffness * math.exp(-2 * bound):.3g} to {stiffness * math.exp(2 * bound):.3g} N/m)",
        )
