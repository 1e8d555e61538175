"""The global RNG states a run draws from, as plain JSON (a checkpoint's ``rng.json``).

torch (PPO's action sampling, ARS's directions), numpy's legacy global generator (minibatch
order) and python's ``random``: captured at the end of an epoch by :func:`rng_state`, restored
on resume by :func:`set_rng_state`, bit for bit. Lists of integers and floats only, so a
checkpoint is read without unpickling anything (:mod:`cnfctl.trust`).

>>> import json
>>> state = rng_state()
>>> first = np.random.rand()
>>> set_rng_state(json.loads(json.dumps(state)))
>>> bool(np.random.rand() == first)
True
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np

__all__ = ["rng_state", "set_rng_state"]


def rng_state() -> dict[str, Any]:
    """The global RNG states (torch, numpy, python) as JSON-serialisable lists."""
    import torch

    name, keys, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss = random.getstate()
    return {
        "torch": torch.get_rng_state().tolist(),
        "numpy": [str(name), keys.tolist(), int(pos), int(has_gauss), float(cached)],
        "python": [int(version), list(internal), gauss],
    }


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` captured (also its arrays and tuples, as a checkpoint
    written before the states were JSON holds them)."""
    import torch

    torch.set_rng_state(torch.tensor(np.asarray(state["torch"], dtype=np.uint8)))
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state(
        (str(name), np.asarray(keys, dtype=np.uint32), int(pos), int(has_gauss), float(cached))
    )
    version, internal, gauss = state["python"]
    random.setstate((int(version), tuple(int(x) for x in internal), gauss))
