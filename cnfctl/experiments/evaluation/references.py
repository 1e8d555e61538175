"""Reference controllers as "policies" (docs/environment.md, "Reference ceilings").

The hand-written controllers of :mod:`cnfctl.envs.scripted`, configured by ``conf/references.yaml``
(``scripted``: the two-phase inserter tuned for speed on training starts; ``linear_best``: the best
hand-set linear consensus), behind the interface the evaluations use for a trained model:
``predict(obs, deterministic=True) -> (action, None)`` and ``reset_episode()`` at every start.
They are references for the tables, not learners: nothing about them is trained.

>>> sorted(reference_names())
['linear_best', 'scripted']
>>> ref = load_reference("linear_best")
>>> import numpy as np
>>> obs = np.zeros(12, np.float32); obs[6:9] = (0.001, 0.0, 0.1)  # peg 10 cm above, 1 mm in x
>>> ref.predict(obs)[0][[3, 5]]         # peg's x and z force: K = diag(1000, 1000, 50)
array([-1., -5.], dtype=float32)
"""

from __future__ import annotations

from typing import Any

import numpy as np
from omegaconf import OmegaConf

from cnfctl.config import load_defaults
from cnfctl.envs.scripted import LinearConsensus, ScriptedInserter
from cnfctl.errors import ConfigError

#: What the ``kind`` of a reference builds.
KINDS = {"scripted": ScriptedInserter, "linear": LinearConsensus}


class Reference:
    """A hand-written controller with a trained model's ``predict``."""

    def __init__(self, name: str, controller: Any) -> None:
        self.name = name
        self.controller = controller

    def reset_episode(self) -> None:
        """A new episode starts (the scripted inserter goes back to hovering)."""
        self.controller.reset()

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        """The controller's action for ``obs`` (it is deterministic either way)."""
        return self.controller(obs), None


def reference_names() -> list[str]:
    """The references of ``conf/references.yaml``."""
    return list(load_defaults("references"))


def controller_names(value: Any) -> list[str]:
    """``controller`` of an evaluation config as a list of reference names (null: none);
    accepts a name, a list or ``"a,b"``. One-line error naming an unknown one."""
    if value is None:
        return []
    if OmegaConf.is_config(value):
        value = OmegaConf.to_container(value)
    items = [s.strip() for s in value.split(",")] if isinstance(value, str) else list(value)
    known = reference_names()
    for name in items:
        if name not in known:
            raise ConfigError(
                f"controller={name!r} is no reference controller (choose from: "
                f"{', '.join(known)}; conf/references.yaml)"
            )
    return [str(s) for s in items]


def load_reference(name: str) -> Reference:
    """The reference ``name`` of ``conf/references.yaml``."""
    spec = dict(load_defaults("references")[controller_names(name)[0]])
    kind = spec.pop("kind")
    return Reference(name, KINDS[kind](**spec))
