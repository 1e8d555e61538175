"""The typed config: one dataclass schema per config group, registered with Hydra's ConfigStore
as the schema the YAML of conf/ fills (the defaults stay in conf/, one truth per fact).

Composition (:func:`cnfctl.config.compose`) types every value as it merges: ``flow.layers=x``
is refused there. :func:`parse` then turns a composed config, or a run's saved one, into the
typed object the code is handed (:class:`TrainConfig`: ``cfg.flow.layers``, ``cfg.algo.n_delta``)
and checks every range, choice and what one group asks of another, as one-line
:class:`~cnfctl.errors.ConfigError`\\ s. A schema field carries its help text and unit
(:func:`~cnfctl.schema.fields.help_of`), which ``--help`` and the docs read. The other
commands' configs have their schemas too (:mod:`cnfctl.schema.commands`), typed and checked
by :func:`command_config`.

>>> from cnfctl.config import compose
>>> cfg = parse(compose("train", ["algo=ars", "flow.layers=1"]))
>>> type(cfg.algo).__name__, cfg.flow.layers, cfg.algo.episodes_per_update()
('ARSSettings', 1, 32)
>>> parse(compose("train", ["algo=ars", "algo.n_top=99"]))
Traceback (most recent call last):
    ...
cnfctl.errors.ConfigError: algo.n_top=99 must not exceed algo.n_delta=16
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from cnfctl.errors import ConfigError, did_you_mean, first_line
from cnfctl.schema import commands
from cnfctl.schema.env import EnvSettings
from cnfctl.schema.learners import ARSSettings, CMASettings, PPOSettings, SearchSettings
from cnfctl.schema.policy import ControllerSettings, FlowSettings, PolicySettings
from cnfctl.schema.train import LauncherSettings, LoopSettings, TrackingSettings, TrainConfig

__all__ = [
    "ALGO_SCHEMAS",
    "ARSSettings",
    "CMASettings",
    "ControllerSettings",
    "EnvSettings",
    "FlowSettings",
    "LauncherSettings",
    "LoopSettings",
    "PPOSettings",
    "PolicySettings",
    "SearchSettings",
    "TrackingSettings",
    "TrainConfig",
    "as_dict",
    "command_config",
    "parse",
    "register",
    "settings_of",
]

#: The schema of each learner's settings, by ``algo.name`` (conf/algo/NAME.yaml names it in its
#: defaults list: ``/schema/algo@algo: NAME``).
ALGO_SCHEMAS: dict[str, type] = {"ppo": PPOSettings, "ars": ARSSettings, "cma": CMASettings}
#: The primary configs' schemas, by config name (conf/NAME.yaml names it: ``NAME_schema``).
PRIMARY_SCHEMAS: dict[str, type] = {
    "train": TrainConfig,
    "pointmass": commands.PointmassConfig,
    "dualarm": commands.DualArmDemoConfig,
    "play": commands.PlayConfig,
    "eval_offsets": commands.EvalOffsetsConfig,
    "eval_heldout": commands.EvalHeldoutConfig,
    "report": commands.ReportConfig,
    "study": commands.StudyConfig,
    "levers": commands.LeversConfig,
    "tune": commands.TuneConfig,
    "verify": commands.VerifyConfig,
    "ui": commands.UIConfig,
    "references": commands.ReferencesConfig,
}


def register() -> None:
    """Register every schema with Hydra's ConfigStore (idempotent): ``<name>_schema`` for each
    primary config and ``schema/algo/<name>`` for each learner."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    for name, node in PRIMARY_SCHEMAS.items():
        store.store(name=f"{name}_schema", node=node)
    for name, node in ALGO_SCHEMAS.items():
        store.store(group="schema/algo", name=name, node=node)


def parse(cfg: Any) -> TrainConfig:
    """The typed, checked training config of a composed config or of a run's saved config (a
    plain mapping, or one typed already), a one-line ConfigError at the first problem."""
    typed = cfg if isinstance(cfg, TrainConfig) else typed_config(cfg)
    typed.check()
    return typed


def command_config(cfg: Any) -> Any:
    """A composed config of conf/ (``compose(NAME, overrides)``: its YAML names its schema,
    :data:`PRIMARY_SCHEMAS`) as its typed, checked object, a one-line ConfigError at the first
    problem (:mod:`cnfctl.schema.commands`)."""
    from omegaconf import OmegaConf

    schema = OmegaConf.get_type(cfg)
    if schema is None or schema not in PRIMARY_SCHEMAS.values():
        raise ConfigError(f"a config of conf/ that names its schema, not {type(cfg).__name__}")
    if issubclass(schema, TrainConfig):  # cnfctl tune's: a training config, its algo by name
        typed = typed_config(cfg, schema)
    else:
        typed = settings_of(schema, cfg)
    typed.check()
    return typed


def typed_config(cfg: Any, schema: type = TrainConfig) -> Any:
    """``cfg`` as a :class:`TrainConfig` (or ``schema``, a TrainConfig with more: ``cnfctl
    tune``'s), types checked, ranges not yet."""
    from omegaconf import DictConfig, OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    data = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    if not isinstance(data, Mapping):
        raise ConfigError(f"a training config is a mapping, not {type(cfg).__name__}")
    data = dict(data)
    algo = dict(data.pop("algo", None) or {})
    name = algo.get("name")
    if name not in ALGO_SCHEMAS:
        hint = did_you_mean(str(name), list(ALGO_SCHEMAS))
        raise ConfigError(
            f"algo.name={name!r} is unknown{hint} (choose from: {', '.join(ALGO_SCHEMAS)})"
        )
    try:
        node = OmegaConf.merge(OmegaConf.structured(schema), data)
        node.algo = OmegaConf.merge(OmegaConf.structured(ALGO_SCHEMAS[name]), algo)
        typed = OmegaConf.to_object(node)
    except OmegaConfBaseException as exc:
        raise ConfigError(_schema_error(exc)) from None
    assert isinstance(typed, schema)
    return typed


def _schema_error(exc: Any) -> str:
    """One line for a value the schema refuses (``flow.layers='x' must be an int``)."""
    key, value = getattr(exc, "full_key", "") or "", getattr(exc, "value", None)
    kind = getattr(exc, "msg", "") or first_line(exc)
    if key and "not in" in kind:
        return f"unknown config key '{key}' ({first_line(exc)})"
    return f"{key}={value!r}: {first_line(exc)}" if key else first_line(exc)


def settings_of(schema: type, data: Any, prefix: str = "") -> Any:
    """``data`` (a mapping or DictConfig) as a ``schema`` object: types checked (a one-line
    ConfigError naming ``<prefix><key>``), ranges not yet (:func:`~cnfctl.schema.fields.
    check_fields`). Settings typed already are returned as they are."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(data, schema):
        return data
    try:
        typed = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(schema), data))
    except OmegaConfBaseException as exc:
        line = _schema_error(exc)
        raise ConfigError(prefix + line if "=" in line.split(" ")[0] else line) from None
    return typed


def as_dict(settings: Any) -> dict[str, Any]:
    """Typed settings as plain dicts and lists (for config.yaml, MLflow params, JSON); a
    training config without ``presets`` (composition drops it), as a run's config.yaml is."""
    import dataclasses

    data = dataclasses.asdict(settings)
    if isinstance(settings, TrainConfig) and data.get("presets") is None:
        data.pop("presets", None)
    return data
