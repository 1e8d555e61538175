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
>>> require_choice("select", "bets", ["last", "best"])
Traceback (most recent call last):
    ...
cnfctl.errors.ConfigError: select='bets' is unknown — did you mean 'best'? (choose from: last, best)
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Sequence
from typing import Any

__all__ = [
    "ConfigError",
    "GraphError",
    "did_you_mean",
    "first_line",
    "is_int",
    "is_number",
    "require",
    "require_choice",
]


class ConfigError(ValueError):
    """A configuration mistake; its one-line message names the bad value and what is allowed."""


class GraphError(ConfigError):
    """A graph that is malformed or violates a theorem's assumption (one-line message)."""


def require(condition: bool, message: str) -> None:
    """Raise :class:`ConfigError` with ``message`` unless ``condition`` holds (for value checks)."""
    if not condition:
        raise ConfigError(message)


def did_you_mean(word: str, choices: Sequence[str]) -> str:
    """`` — did you mean 'x'?`` for the closest of ``choices`` ('' if none is close).

    >>> did_you_mean("polcy", ["policy", "seed"])
    " — did you mean 'policy'?"
    """
    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.5)
    return f" — did you mean '{close[0]}'?" if close else ""


def require_choice(name: str, value: Any, choices: Sequence[Any]) -> None:
    """Raise ``name='value' is unknown — did you mean …? (choose from: …)`` unless ``value`` is
    one of ``choices``."""
    choices = list(choices)
    if value not in choices:
        hint = did_you_mean(value, choices) if isinstance(value, str) else ""
        listed = ", ".join(str(c) for c in choices)
        raise ConfigError(f"{name}={value!r} is unknown{hint} (choose from: {listed})")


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
