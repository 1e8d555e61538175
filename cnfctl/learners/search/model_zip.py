"""What a parameter-space search's ``model.zip`` holds, written and read back (docs/learning.md,
"Loading a run without unpickling it").

The zip is Stable-Baselines3's format, as sb3-contrib's ARS wrote it for the committed runs:
``data`` (JSON), ``policy.pth`` (the policy's state dict: the search point and the observation
statistics) and an empty ``pytorch_variables.pth``. ``data`` holds the counters
(``num_timesteps``, ``_n_updates``), the selection (``selection_state``) and the strategy's own
state (CMA-ES: ``cma_history``) as JSON, beside the pickles SB3 writes of what JSON cannot hold
(the policy's class, its keyword arguments, the spaces), which only ``trust=true`` reads: the
safe read (:func:`read_safe`, :mod:`cnfctl.learners.safe_load`) rebuilds the model from the run's
config and never decodes them.
"""

from __future__ import annotations

import base64
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cnfctl.learners import safe_load

__all__ = ["decode_selection", "encode_selection", "read_safe", "read_trusted", "restore", "save"]

#: The state dicts of a search's zip (and of sb3-contrib's ARS): the policy's, nothing else.
STATE = "policy"
#: Pickled entries of older zips -> their JSON copy: with the copy there, the pickle is not read
#: even with ``trust=true`` (it may name a class by a module path of an older cnfctl).
JSON_COPIES = {"selection": "selection_state", "es": "cma_history"}


def save(model: Any, path: Path) -> None:
    """Write ``model`` (a :class:`~cnfctl.learners.search.loop.SearchModel`) to the zip
    ``path``."""
    from stable_baselines3.common.save_util import save_to_zip_file

    policy = model.policy
    data = {
        "num_timesteps": int(model.num_timesteps),
        "_n_updates": int(model.n_updates),
        "run_seed": int(model.run_seed),
        "n_delta": int(model.n_delta),
        "n_eval_episodes": int(model.episodes),
        "starts": str(model.starts),
        "selection_state": encode_selection(model.selection),
        **(model.strategy.saved() if model.strategy is not None else {}),
        # pickled by SB3 (only trust=true reads them): a model rebuilt without the run's config
        "policy_class": type(policy),
        "policy_kwargs": dict(model.policy_kwargs),
        "observation_space": policy.observation_space,
        "action_space": policy.action_space,
    }
    save_to_zip_file(path, data=data, params={STATE: policy.state_dict()}, pytorch_variables={})


def read_safe(path: Path) -> tuple[dict[str, Any], safe_load.Saved]:
    """The JSON entries of ``path``'s ``data`` and its tensors, nothing unpickled."""
    saved = safe_load.read(path)
    return saved.data, saved


def read_trusted(path: Path) -> tuple[dict[str, Any], safe_load.Saved]:
    """``path``'s ``data`` as SB3 reads it (unpickling; ``trust=true`` only) and its tensors."""
    from stable_baselines3.common.save_util import load_from_zip_file

    from cnfctl.learners.compat import custom_objects

    plain, pickled = safe_load.read_data(path)
    copied = {k: None for k, copy in JSON_COPIES.items() if k in pickled and plain.get(copy)}
    data, params, variables = load_from_zip_file(
        path, device="cpu", custom_objects={**custom_objects(path), **copied}
    )
    saved = safe_load.Saved(Path(path), {}, frozenset(), params, dict(variables or {}))
    return data or {}, saved


def restore(model: Any, data: dict[str, Any], saved: safe_load.Saved) -> None:
    """Put the policy's state dict, the counters and the selection of a read zip on the
    rebuilt ``model``; the search point is the policy's parameters."""
    if set(saved.params) != {STATE}:
        raise ValueError(f"it holds {sorted(saved.params)}, a search model ['{STATE}']")
    if saved.variables:
        raise ValueError(f"its pytorch_variables hold {sorted(saved.variables)}, none expected")
    model.policy.load_state_dict(saved.params[STATE], strict=True)
    params = list(model.policy.parameters())
    if params:
        model.weights = torch.nn.utils.parameters_to_vector(params).detach()
    for attr, key in (("num_timesteps", "num_timesteps"), ("n_updates", "_n_updates")):
        value = data.get(key)
        if isinstance(value, int | float) and not isinstance(value, bool):
            setattr(model, attr, value)
    if data.get("selection_state") is not None:
        model.selection = decode_selection(data["selection_state"])


def encode_selection(selection: dict[str, Any] | None) -> dict[str, Any] | None:
    """``algo.select``'s state (snapshots, the best validated one) as plain JSON: saved as a
    model's ``selection_state`` and read back without unpickling (:func:`decode_selection`).

    >>> sel = {"snapshots": [(5, torch.tensor([0.1, -2.0]))], "best": None}
    >>> back = decode_selection(encode_selection(sel))
    >>> back["snapshots"][0][0], bool((back["snapshots"][0][1] == sel["snapshots"][0][1]).all())
    (5, True)
    """
    if selection is None:
        return None
    out: dict[str, Any] = {}
    if "snapshots" in selection:
        out["snapshots"] = [[int(e), _tensor_json(w)] for e, w in selection["snapshots"]]
    if "best" in selection:
        best = selection["best"]
        out["best"] = best and {**best, "weights": _tensor_json(best["weights"])}
    return out


def decode_selection(state: dict[str, Any] | None) -> dict[str, Any] | None:
    """The selection :func:`encode_selection` wrote, bit for bit."""
    if state is None:
        return None
    out: dict[str, Any] = {}
    if "snapshots" in state:
        out["snapshots"] = [(int(e), _json_tensor(w)) for e, w in state["snapshots"]]
    if "best" in state:
        best = state["best"]
        out["best"] = best and {**best, "weights": _json_tensor(best["weights"])}
    return out


_DTYPES = {"float32": torch.float32, "float64": torch.float64}
_LITTLE_ENDIAN = {"float32": "<f4", "float64": "<f8"}


def _tensor_json(t: torch.Tensor) -> dict[str, Any]:
    """A tensor as JSON, bit for bit: its little-endian bytes in base64 (a list of decimal
    floats was 8 times the size: 20 snapshots made a 2.5 MB model.zip).

    >>> t = torch.tensor([0.1, -2.0, 1e-300], dtype=torch.float64)
    >>> bool((_json_tensor(_tensor_json(t)) == t).all())
    True
    >>> _json_tensor({"dtype": "float32", "values": [0.5, 1.0]})  # zips written before base64
    tensor([0.5000, 1.0000])
    """
    name = str(t.dtype).removeprefix("torch.")
    raw = t.detach().cpu().contiguous().numpy().astype(_LITTLE_ENDIAN[name]).tobytes()
    return {"dtype": name, "shape": list(t.shape), "base64": base64.b64encode(raw).decode("ascii")}


def _json_tensor(d: dict[str, Any]) -> torch.Tensor:
    if "values" in d:
        return torch.tensor(d["values"], dtype=_DTYPES[d["dtype"]])
    raw = np.frombuffer(base64.b64decode(d["base64"]), dtype=_LITTLE_ENDIAN[d["dtype"]])
    return torch.from_numpy(raw.astype(raw.dtype.newbyteorder("=")).reshape(d["shape"]))
