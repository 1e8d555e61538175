"""One-line errors and the value checks that raise them; imports nothing (the math core uses it).

Every mistake in a configuration or an argument is a :class:`ConfigError` whose message is one
line naming the bad value and what is allowed; the command line prints it as ``error: …`` and
exits with code 2. :class:`GraphError` is the same for a graph the consensus guarantees need
(docs/method.md, "Agents, graphs and consensus").

>>> require(is_int(3) and not is_int(True) and is_number(0.5) and not is_number(float("nan")), "")
>>> require(False, "seed=-1 must be a non-negative integer")
Traceback (most recent call last):
    ...
cnfctl.errors.ConfigError: seed=-1 must be a non-negative integer
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["ConfigError", "GraphError", "first_line", "is_int", "is_number", "require"]


class ConfigError(ValueError):
    """A configuration mistake; its one-line message names the bad value and what is allowed."""


class GraphError(ConfigError):
    """A graph that is malformed or violates a theorem's assumption (one-line message)."""


def require(condition: bool, message: str) -> None:
    """Raise :class:`ConfigError` with ``message`` unless ``condition`` holds (for value checks)."""
    if not condition:
        raise ConfigError(message)


def is_int(v: Any) -> bool:
    """An integer that is not a bool (YAML ``true`` is not a count)."""
    return isinstance(v, int) and not isinstance(v, bool)


def is_number(v: Any) -> bool:
    """A finite int or float that is not a bool."""
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message (its type's name if it has none)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
