"""The configured gains of the CNF controllers: :data:`DAMPING_KINDS` and :func:`check_settings`.

Plain Python (no torch), so a configuration is checked before the math is imported; the
controllers themselves (:mod:`cnfctl.core.controllers`) take their damping kinds from here.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from cnfctl.errors import is_number, require, require_choice

__all__ = ["DAMPING_KINDS", "check_settings"]

#: Allowed values of ``damping_kind``.
DAMPING_KINDS = ("constant", "flow")


def check_settings(ctrl: Mapping[str, Any], prefix: str = "controller.") -> None:
    """Check the gains of a configuration (the ``controller`` group of a training config):
    ``stiffness`` and ``damping`` positive numbers, ``damping_kind`` one of
    :data:`DAMPING_KINDS`; a one-line ConfigError naming ``<prefix><key>`` otherwise.

    >>> check_settings({"stiffness": 100.0, "damping": 0, "damping_kind": "constant"})
    Traceback (most recent call last):
        ...
    cnfctl.errors.ConfigError: controller.damping=0 must be a positive number (D > 0)
    """
    k, c, kind = ctrl["stiffness"], ctrl["damping"], ctrl["damping_kind"]
    require(is_number(k) and k > 0, f"{prefix}stiffness={k!r} must be a positive number")
    require(is_number(c) and c > 0, f"{prefix}damping={c!r} must be a positive number (D > 0)")
    require_choice(f"{prefix}damping_kind", kind, DAMPING_KINDS)
