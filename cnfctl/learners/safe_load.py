"""A saved model read without unpickling anything (docs/learning.md, "Loading a run without
unpickling it").

An SB3 ``model.zip`` holds ``data`` (JSON; what SB3 could not write as JSON it stores as a
base64 cloudpickle under ``:serialized:``: spaces, schedules, the policy class, buffers),
``policy.pth`` and ``policy.optimizer.pth`` (state dicts) and ``pytorch_variables.pth``.
:func:`read` reads the JSON entries and the tensors (``torch.load(weights_only=True)``, which
refuses anything but tensors and plain containers) and never decodes a ``:serialized:`` entry;
the learner rebuilds its model from the run's config (its own ``build``: spaces,
schedules, policy) and :func:`restore` puts the state dicts and the counters back. What a
resumed search needs beyond that is saved as JSON beside the pickles (``selection_state``,
``cma_history``); :func:`check_resumable` refuses a checkpoint that has only the pickle.
"""

from __future__ import annotations

import io
import json
import pickle
import warnings
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cnfctl import runs, trust
from cnfctl.schema import TrainConfig

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env import VecEnv

__all__ = [
    "Saved",
    "check_last_checkpoint",
    "check_loadable",
    "check_resumable",
    "config_of",
    "read",
    "restore",
    "spaces_env",
]

#: The counters of ``data`` put back on a rebuilt model (plain numbers only).
COUNTERS = (
    "num_timesteps",
    "_n_updates",
    "_episode_num",
    "_current_progress_remaining",
    "_total_timesteps",
    "_num_timesteps_at_start",
)
SERIALIZED = ":serialized:"


@dataclass(frozen=True)
class Saved:
    """What :func:`read` takes of a model.zip: nothing of it was unpickled."""

    path: Path
    data: dict[str, Any]  # the JSON entries of ``data`` (the pickled ones left out)
    pickled: frozenset[str]  # the names of the entries stored as pickles (never decoded)
    params: dict[str, Any]  # state dicts by object name: ``policy``, ``policy.optimizer``
    variables: dict[str, Any]  # ``pytorch_variables.pth``: tensors by attribute name


def read_data(path: Path) -> tuple[dict[str, Any], frozenset[str]]:
    """The JSON entries of ``path``'s ``data`` and the names of its pickled ones."""
    runs.check_zip(path)
    with zipfile.ZipFile(path) as z:
        raw = json.loads(z.read("data"))
    if not isinstance(raw, dict):
        raise ValueError("its data is not a JSON object")
    pickled = frozenset(k for k, v in raw.items() if isinstance(v, dict) and SERIALIZED in v)
    return {k: v for k, v in raw.items() if k not in pickled}, pickled


def read(path: Path) -> Saved:
    """The JSON entries and the tensors of the model.zip ``path``; a tensor file that holds
    other objects is refused (:func:`cnfctl.trust.refusal`)."""
    data, pickled = read_data(path)
    with zipfile.ZipFile(path) as z:
        tensors = {n: _tensors(path, n, z.read(n)) for n in z.namelist() if n.endswith(".pth")}
    variables = tensors.pop("pytorch_variables.pth", None) or {}
    params = {name[: -len(".pth")]: value for name, value in tensors.items()}
    return Saved(path, data, pickled, params, dict(variables))


def _tensors(path: Path, name: str, raw: bytes) -> Any:
    import torch

    try:
        with warnings.catch_warnings():  # e.g. "Detected pickle protocol 4": not for the user
            warnings.simplefilter("ignore")
            return torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise trust.refusal(path, f"its {name} holds more than tensors") from None


def restore(model: Any, saved: Saved) -> Any:
    """Put ``saved``'s state dicts, torch variables and counters on the rebuilt ``model``."""
    from stable_baselines3.common.save_util import recursive_getattr

    objects, variables = model._get_torch_save_params()
    if set(saved.params) != set(objects):
        raise ValueError(f"it holds {sorted(saved.params)}, a model of this learner {objects}")
    model.set_parameters(saved.params, exact_match=True, device="cpu")
    for name, value in saved.variables.items():
        if name not in variables:
            raise ValueError(f"its pytorch_variables hold {name!r}, not one of {variables}")
        recursive_getattr(model, name).data = value.data
    for key in COUNTERS:
        value = saved.data.get(key)
        if isinstance(value, int | float) and not isinstance(value, bool):
            setattr(model, key, value)
    return model


def config_of(path: Path, cfg: TrainConfig | None) -> TrainConfig:
    """``cfg``, the run's config a model is rebuilt from; without one, a refusal."""
    if cfg is None:
        raise trust.refusal(path, "no run config to rebuild the model from")
    return cfg


def spaces_env(cfg: TrainConfig) -> VecEnv:
    """A one-env VecEnv with the task's spaces and nothing else (no physics): what a model is
    built with to be played or evaluated in environments of its own."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    from cnfctl.envs.dual_arm import env_spaces

    obs, act = env_spaces(cfg.env.force_limit)

    class Spaces(gym.Env):
        """The task's spaces; never stepped."""

        observation_space, action_space = obs, act

    return DummyVecEnv([Spaces])


def check_loadable(path: Path) -> None:
    """Refuse, before any work, a model.zip whose tensors only unpickling could read (unless
    ``trust=true``); a damaged one is left to the loading to name."""
    if trust.trusted():
        return
    try:
        read(path)
    except trust.Untrusted:
        raise
    except Exception:  # noqa: BLE001, S110 - damage: named where the model is loaded
        pass


def check_last_checkpoint(checkpoints: Path, needs: Mapping[str, str]) -> None:
    """Refuse, before a run is resumed, a last checkpoint under ``checkpoints`` that only
    unpickling could load (its RNG states or, :func:`check_resumable`, its model's training
    state); a damaged one is left to the resume, which falls back to the one before."""
    last = runs.last_checkpoint(checkpoints)
    if last is None or trust.trusted():
        return
    for check in (lambda: runs.read_rng(last), lambda: check_resumable(last / runs.MODEL, needs)):
        try:
            check()
        except trust.Untrusted:
            raise
        except Exception:  # noqa: BLE001, S110 - damage: the resume names it and goes back
            pass


def check_resumable(path: Path, needs: Mapping[str, str]) -> None:
    """Refuse a checkpoint's model.zip whose training state is only a pickle: ``needs`` maps
    each pickled entry resuming needs to its JSON copy (:attr:`Learner.resume_state`)."""
    if trust.trusted():
        return
    data, pickled = read_data(path)
    for entry, plain in needs.items():
        if entry in pickled and data.get(plain) is None:
            raise trust.refusal(path, f"its {entry} is saved as a pickle only")
