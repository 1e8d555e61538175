"""Checking the settings a policy is built from: ``policy.*``, ``flow.*`` and ``controller.*``
of a resolved training config (one-line :class:`~cnfctl.errors.ConfigError` at the first problem).
"""

from __future__ import annotations

import math
from typing import Any

from cnfctl.core import controllers
from cnfctl.errors import is_int, is_number, require, require_choice
from cnfctl.learners.means import (
    ACTIVATION_NAMES,
    FLOW_INITS,
    POLICY_KINDS,
    axis_log_scale,
    check_order,
)


def validate(cfg: dict[str, Any]) -> None:
    """Check the keys a policy is built from: ``policy.*``, ``flow.*`` and ``controller.*`` of a
    resolved training config (a one-line ConfigError at the first problem)."""
    kind = cfg["policy"]["kind"]
    require_choice("policy.kind", kind, POLICY_KINDS)
    validate_flow(cfg["flow"])
    controllers.check_settings(cfg["controller"])
    validate_axis_gains(cfg["flow"], cfg["controller"]["stiffness"])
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


def validate_flow(flow: dict[str, Any]) -> None:
    """Check the ``flow`` group (the settings of :func:`build_flow`)."""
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
