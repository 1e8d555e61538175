"""The pieces every schema is made of: :func:`setting` (a field with its help text, unit and
check), the checks themselves, and :func:`check_fields`, which walks a settings object and raises
a one-line :class:`~cnfctl.errors.ConfigError` at the first bad value.

A schema holds no default: the defaults live in conf/ (one truth per fact), which the schema
types. A field's check is a function of its value that returns what is wrong (the words after
``key=value``) or None:

>>> positive_int(0), positive_int(3), choice("last", "best")("bets")
('must be a positive integer', None, "is unknown — did you mean 'best'? (choose from: last, best)")
"""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Callable, Iterator, MutableMapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import MISSING

from cnfctl.errors import ConfigError, did_you_mean, is_int, is_number

__all__ = [
    "CONF_DIR",
    "Check",
    "Settings",
    "at_least",
    "boolean",
    "check_fields",
    "choice",
    "help_of",
    "in_range",
    "integer_in",
    "list_of_positive_ints",
    "non_negative",
    "number",
    "optional",
    "positive",
    "positive_int",
    "refused_type",
    "setting",
    "vector",
]

#: The configuration tree, whose YAML the schemas type (``cnfctl.config.CONF_DIR``). Override
#: with the environment variable ``CNFCTL_CONF``.
CONF_DIR = Path(os.environ.get("CNFCTL_CONF", Path(__file__).resolve().parents[2] / "conf"))

#: A field's check: its value -> what is wrong with it ("must be …"), or None.
Check = Callable[[Any], str | None]


def setting(help: str, unit: str = "", check: Check | None = None, absent: Any = MISSING) -> Any:
    """A schema field: no default (conf/ has it), its ``help`` text and ``unit`` for ``--help``
    and the docs, and its ``check``. ``absent``: the value of a key only some options of its
    group have (``policy.net_arch`` of the NN), where it is not set."""
    meta = {"help": help, "unit": unit, "check": check}
    return dataclasses.field(default=absent, metadata=meta)


def help_of(schema: type, name: str) -> tuple[str, str]:
    """The help text and unit of field ``name`` of ``schema``."""
    meta = {f.name: f.metadata for f in dataclasses.fields(schema)}[name]
    return meta.get("help", ""), meta.get("unit", "")


def check_fields(obj: Any, prefix: str = "") -> None:
    """Check every field of the settings ``obj`` (and of the settings it holds) with its own
    check; a one-line ConfigError ``<prefix><key>=<value> must be …`` at the first bad one."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            check_fields(value, f"{prefix}{f.name}.")
            continue
        check = f.metadata.get("check")
        wrong = check(value) if check is not None else None
        if wrong:
            raise ConfigError(f"{prefix}{f.name}={value!r} {wrong}")


def positive(v: Any) -> str | None:
    return None if is_number(v) and v > 0 else "must be a positive number"


def non_negative(v: Any) -> str | None:
    return None if is_number(v) and v >= 0 else "must be a non-negative number"


def number(v: Any) -> str | None:
    return None if is_number(v) else "must be a finite number"


def positive_int(v: Any) -> str | None:
    return None if is_int(v) and v > 0 else "must be a positive integer"


def boolean(v: Any) -> str | None:
    return None if isinstance(v, bool) else "must be true or false"


def at_least(lo: float, what: str = "an integer") -> Check:
    """An integer (``what``) >= ``lo``."""

    def check(v: Any) -> str | None:
        return None if is_int(v) and v >= lo else f"must be {what} >= {lo}"

    return check


def integer_in(lo: int, hi: int, unit: str = "") -> Check:
    """An integer in ``[lo, hi]``."""

    def check(v: Any) -> str | None:
        return None if is_int(v) and lo <= v <= hi else f"must be an integer in [{lo}, {hi}]{unit}"

    return check


def in_range(lo: float, hi: float, open_lo: bool = False, unit: str = "") -> Check:
    """A number in ``[lo, hi]`` (``(lo, hi]`` with ``open_lo``)."""

    def check(v: Any) -> str | None:
        ok = is_number(v) and (lo < v if open_lo else lo <= v) and v <= hi
        return None if ok else f"must be in {'(' if open_lo else '['}{lo}, {hi}]{unit}"

    return check


def choice(*choices: Any) -> Check:
    """One of ``choices`` (with a did-you-mean for a close string)."""

    def check(v: Any) -> str | None:
        if v in choices:
            return None
        hint = did_you_mean(v, [str(c) for c in choices]) if isinstance(v, str) else ""
        return f"is unknown{hint} (choose from: {', '.join(str(c) for c in choices)})"

    return check


def vector(n: int) -> Check:
    """A list of ``n`` finite numbers."""

    def check(v: Any) -> str | None:
        ok = isinstance(v, Sequence) and len(v) == n and all(map(is_number, v))
        return None if ok else f"must be a list of {n} finite numbers"

    return check


def list_of_positive_ints(v: Any) -> str | None:
    ok = isinstance(v, Sequence) and not isinstance(v, str) and all(is_int(w) and w > 0 for w in v)
    return None if ok else "must be a list of positive layer widths"


def optional(check: Check, none_means: str) -> Check:
    """``null`` (``none_means`` says what it means) or a value ``check`` accepts."""

    def checked(v: Any) -> str | None:
        wrong = None if v is None else check(v)
        return None if wrong is None else f"must be null ({none_means}) or {wrong[8:]}"

    return checked


#: What a value of each schema type must be (OmegaConf's names of the types, and Python's).
_KINDS = {
    "Integer": "an integer",
    "int": "an integer",
    "Float": "a number",
    "float": "a number",
    "Boolean": "true or false",
    "bool": "true or false",
    "str": "a string",
    "ListConfig": "a list",
}
_REFUSED = re.compile(
    r"could not be converted to (\w+)|not a valid (bool)|field of type '(\w+)'"
    r"|is not a (ListConfig)"
)


def refused_type(key: str, value: Any, exc: BaseException) -> str | None:
    """The one line for a value the type of its schema field refuses (OmegaConf's error
    ``exc``); None for other failures.

    >>> from omegaconf.errors import ValidationError
    >>> refused_type("env.horizon", "x", ValidationError("... could not be converted to Integer"))
    "env.horizon='x' must be an integer (its type in cnfctl/schema/)"
    """
    match = _REFUSED.search(str(exc))
    kind = match and next(g for g in match.groups() if g)
    if kind not in _KINDS:
        return None
    return f"{key}={value!r} must be {_KINDS[kind]} (its type in cnfctl/schema/)"


class Settings(MutableMapping):
    """The base of every schema: a dataclass read by attribute (``cfg.flow.layers``). It also
    reads and writes by key (``cfg["flow"]["layers"]``) for code at the edges that handles a
    config as a mapping (saved runs, sweeps, JSON), so one object serves both."""

    def __getitem__(self, key: str) -> Any:
        if key not in self._names():
            raise KeyError(key)
        return getattr(self, key)

    def __setitem__(self, key: str, value: Any) -> None:
        if key not in self._names():
            raise KeyError(f"{key} is not a key of {type(self).__name__}")
        setattr(self, key, value)

    def __delitem__(self, key: str) -> None:
        raise TypeError(f"the keys of {type(self).__name__} are fixed by its schema")

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())

    @classmethod
    def _names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))  # type: ignore[arg-type]
