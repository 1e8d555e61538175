"""Whether this process may unpickle a run's files (``trust=true``), and the refusal when not.

Loading a run never unpickles by default (docs/learning.md, "Loading a run without unpickling
it"): a model is rebuilt from its config and its tensors, a checkpoint's RNG states are JSON. A
file that only unpickling could load (a checkpoint written before, a ``model.zip`` whose tensors
are pickles of other objects) is refused in one line, :class:`Untrusted`, unless the command was
given ``trust=true``: then SB3's own loading is used, which unpickles. The choice lives in the
environment variable :data:`ENV`, so the worker processes a command starts inherit it.

>>> str(refusal(Path("run/model.zip"), "its CMA-ES state is a pickle"))  # doctest: +ELLIPSIS
'run/model.zip can only be loaded by unpickling it (its CMA-ES state is a pickle), ...'
"""

from __future__ import annotations

import os
from pathlib import Path

from cnfctl.errors import ConfigError, require

__all__ = ["ENV", "Untrusted", "allow", "apply", "refusal", "trusted"]

#: Set to ``1`` by a command given ``trust=true``; inherited by its workers.
ENV = "CNFCTL_TRUST_PICKLES"


class Untrusted(ConfigError):
    """A run's file that only unpickling could load, and no ``trust=true``."""


def allow(trust: bool) -> None:
    """Let this process (and the processes it starts) unpickle run files if ``trust``."""
    if trust:
        os.environ[ENV] = "1"


def apply(value: object) -> None:
    """A command's ``trust`` setting: checked (true or false, else one line) and applied."""
    require(isinstance(value, bool), f"trust={value!r} must be true or false")
    allow(bool(value))


def trusted() -> bool:
    """Whether unpickling run files was allowed (:func:`allow`)."""
    return os.environ.get(ENV) == "1"


def refusal(path: Path, why: str) -> Untrusted:
    """The one-line refusal of ``path``, saying why it needs unpickling and what allows it."""
    return Untrusted(
        f"{path} can only be loaded by unpickling it ({why}), which runs any code put in it: "
        "add trust=true to load it anyway if you trust whoever made it"
    )
