"""Checking the settings a policy is built from: ``policy.*``, ``flow.*`` and ``controller.*``
of a resolved training config (one-line :class:`~cnfctl.errors.ConfigError` at the first problem).
"""

from __future__ import annotations

from typing import Any

from cnfctl.core import controllers
from cnfctl.errors import is_int, is_number, require
from cnfctl.learners.means import ACTIVATION_NAMES, FLOW_INITS, POLICY_KINDS, check_order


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
    check_order(flow["order"])
