"""Search spaces of ``cnfctl tune``: ``conf/tune/<name>.yaml`` read and checked.

A search space holds only ``params``: one entry per training key under ``algo``,
``controller``, ``flow`` or ``policy`` (never the task, the budget or the policy itself), each a
range ``{low: A, high: B}`` (``type: int``, ``log: true``, ``step: S``) or a list
``{choices: [...]}``. Every range must be non-empty (``low < high``, ``low > 0`` when ``log``),
every choice list non-empty, and every bound and every choice must pass the training config's
validation (:func:`cnfctl.schema.parse`) — all before a study, a run or a trial
exists.

>>> p = Param("algo.learning_rate", "float", low=1e-5, high=1e-3, log=True)
>>> p.corners()
[1e-05, 0.001]
>>> set_values({"algo": {"learning_rate": 3e-4}}, {"algo.learning_rate": 1e-4})
{'algo': {'learning_rate': 0.0001}}
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cnfctl.config import CONF_DIR, group_options, known_keys
from cnfctl.errors import ConfigError, did_you_mean, first_line, is_number, require
from cnfctl.schema import TrainConfig, parse
from cnfctl.schema.commands import TuneSettings

__all__ = [
    "FIXED",
    "RANGE_FIELDS",
    "TUNABLE",
    "Param",
    "Setup",
    "load_space",
    "set_values",
    "space_file",
]

TUNABLE = ("algo", "controller", "flow", "policy")
#: Keys that are never tuned (they pick the policy itself).
FIXED = ("policy.name", "policy.kind")
#: The fields of one entry of ``params``.
RANGE_FIELDS = {"low", "high", "log", "step", "type", "choices"}


@dataclass
class Param:
    """One dimension of a search space: a float or int range, or a list of choices."""

    key: str
    kind: str  # float | int | categorical
    low: float | int | None = None
    high: float | int | None = None
    log: bool = False
    step: float | int | None = None
    choices: list[Any] = field(default_factory=list)

    def distribution(self) -> Any:
        """The Optuna distribution (choices that are lists are encoded as JSON strings)."""
        from optuna.distributions import (
            CategoricalDistribution,
            FloatDistribution,
            IntDistribution,
        )

        if self.kind == "categorical":
            return CategoricalDistribution([_encode(c) for c in self.choices])
        if self.kind == "int":
            return IntDistribution(int(self.low), int(self.high), log=self.log, step=self.step or 1)
        return FloatDistribution(float(self.low), float(self.high), log=self.log, step=self.step)

    def decode(self, value: Any) -> Any:
        """A sampled value as the config value (JSON-encoded choices back to lists)."""
        if self.kind == "categorical" and isinstance(value, str):
            for c in self.choices:
                if _encode(c) == value:
                    return c
        return value

    def corners(self) -> list[Any]:
        """The values that bound this dimension (range ends, or every choice)."""
        return list(self.choices) if self.kind == "categorical" else [self.low, self.high]


@dataclass
class Setup:
    """A validated study: the base training config of its trials (typed), the ``tune`` block, the
    search space and where the study is stored (``cnfctl.experiments.tune.tune.prepare``)."""

    cfg: TrainConfig
    tune: TuneSettings
    space: list[Param]
    space_file: Path
    storage: str
    epochs: int
    overrides: list[str]


def _encode(choice: Any) -> Any:
    if choice is None or isinstance(choice, bool | int | float | str):
        return choice
    return json.dumps(choice)


def space_file(name: str) -> Path:
    """``conf/tune/<name>.yaml``, or ``name`` itself if it is a path to a YAML file."""
    if name.endswith((".yaml", ".yml")) or "/" in name:
        path = Path(name)
    else:
        path = CONF_DIR / "tune" / f"{name}.yaml"
    if not path.is_file():
        options = group_options("tune")
        raise ConfigError(
            f"no search space {path} (tune.space={name!r}; in conf/tune/: "
            f"{', '.join(options) or 'none'}{did_you_mean(name, options)})"
        )
    return path


def load_space(path: Path, cfg: dict[str, Any]) -> list[Param]:
    """Read and check a search space against the training config ``cfg`` (one-line errors)."""
    from omegaconf import OmegaConf

    try:
        data = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    except Exception as exc:  # noqa: BLE001 - YAML syntax etc.
        raise ConfigError(f"search space {path}: cannot read it ({first_line(exc)})") from None
    where = f"search space {path}"
    require(isinstance(data, dict), f"{where}: must be a mapping with a 'params' key")
    extra = sorted(set(data) - {"params"})
    require(
        not extra,
        f"{where}: unknown top-level key '{extra[0] if extra else ''}' (only 'params'; trials and "
        "budget are set in conf/tune.yaml, the same for every policy)",
    )
    params = data.get("params")
    require(isinstance(params, dict) and params, f"{where}: 'params' must be a non-empty mapping")
    known = [k for k in known_keys(OmegaConf.create(cfg)) if k.split(".")[0] in TUNABLE]
    space = [_param(str(key), spec, cfg, known, where) for key, spec in params.items()]
    _check_corners(space, cfg, where)
    return space


def _param(key: str, spec: Any, cfg: dict[str, Any], known: list[str], where: str) -> Param:
    from omegaconf import OmegaConf

    require(
        key.split(".")[0] in TUNABLE and key not in FIXED,
        f"{where}: '{key}' cannot be tuned (only keys under {', '.join(TUNABLE)}, "
        f"not {', '.join(FIXED)}; the task and the budget are the same for every trial)",
    )
    value = OmegaConf.select(OmegaConf.create(cfg), key, default=None, throw_on_missing=False)
    exists = key in known
    require(exists, f"{where}: unknown config key '{key}'{did_you_mean(key, known)}")
    require(
        not OmegaConf.is_dict(value),
        f"{where}: '{key}' is a group of keys; tune its leaves (e.g. '{key}.…')",
    )
    require(
        isinstance(spec, dict),
        f"{where}: '{key}' must be {{low: A, high: B}} or {{choices: [...]}}, got {spec!r}",
    )
    unknown = sorted(set(spec) - RANGE_FIELDS)
    require(
        not unknown,
        f"{where}: '{key}' has an unknown field '{unknown[0] if unknown else ''}'"
        f"{did_you_mean(unknown[0], sorted(RANGE_FIELDS)) if unknown else ''} "
        f"(allowed: {', '.join(sorted(RANGE_FIELDS))})",
    )
    if "choices" in spec:
        choices = spec["choices"]
        other = sorted(set(spec) - {"choices"})
        require(not other, f"{where}: '{key}' has choices and {', '.join(other)}: give one")
        require(
            isinstance(choices, list) and len(choices) > 0,
            f"{where}: '{key}' has no choices (give a non-empty list)",
        )
        encoded = [_encode(c) for c in choices]
        require(len(set(map(str, encoded))) == len(encoded), f"{where}: '{key}' repeats a choice")
        return Param(key, "categorical", choices=list(choices))
    return _range_param(key, spec, where)


def _range_param(key: str, spec: dict[str, Any], where: str) -> Param:
    require(
        "low" in spec and "high" in spec,
        f"{where}: '{key}' needs low and high (a range) or choices (a list)",
    )
    low, high, log, step = spec["low"], spec["high"], spec.get("log", False), spec.get("step")
    kind = spec.get("type", "float")
    require(kind in ("float", "int"), f"{where}: '{key}' type={kind!r} (choose float or int)")
    numbers = (low, high) + (() if step is None else (step,))
    require(all(map(is_number, numbers)), f"{where}: '{key}' bounds must be numbers")
    if kind == "int":
        ints = all(isinstance(v, int) or float(v).is_integer() for v in numbers)
        require(ints, f"{where}: '{key}' has type int but non-integer bounds")
        low, high = int(low), int(high)
        step = None if step is None else int(step)
    require(
        low <= high,
        f"{where}: '{key}' has low={low} > high={high} (the range is empty)",
    )
    require(
        low < high, f"{where}: '{key}' has low = high = {low} (an empty range: nothing to tune)"
    )
    require(isinstance(log, bool), f"{where}: '{key}' log={log!r} must be true or false")
    require(not log or low > 0, f"{where}: '{key}' is log-uniform but low={low} is not > 0")
    require(step is None or step > 0, f"{where}: '{key}' step={step} must be > 0")
    require(step is None or not log, f"{where}: '{key}' cannot have both step and log")
    return Param(key, kind, low=low, high=high, log=log, step=step)


def _check_corners(space: list[Param], cfg: dict[str, Any], where: str) -> None:
    """Every range end and every choice, one at a time, must be a valid training config."""
    for p in space:
        for value in p.corners():
            trial = set_values(cfg, {p.key: value})
            try:
                parse(trial)
            except ConfigError as exc:
                raise ConfigError(f"{where}: '{p.key}' = {value!r} is not allowed: {exc}") from None


def set_values(cfg: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """A deep copy of ``cfg`` with ``{"a.b": v}`` set (keys must exist)."""
    out = copy.deepcopy(cfg)
    for key, value in values.items():
        *head, last = key.split(".")
        node = out
        for part in head:
            node = node[part]
        node[last] = copy.deepcopy(value)
    return out
