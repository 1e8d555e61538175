"""Configuration: compose `conf/` with Hydra, expand sweeps, and turn mistakes into one-line errors.

All defaults live in the YAML files under `conf/` (one truth per fact); code reads them from there.

Two entry points:

- :func:`compose` builds one resolved config from a primary config name (``train``,
  ``pointmass``, …) and Hydra overrides (``key=value``, ``group=option``).
- :func:`expand_sweep` turns sweep syntax into the list of plain override lists, one per job:
  ``seed=0..9`` is an inclusive integer range, ``policy=cnf_n,cnf_ti`` a comma list, and several of
  them give their cross product.

>>> expand_sweep(["seed=0..1", "policy=cnf_n,nn"])  # doctest: +NORMALIZE_WHITESPACE
[['seed=0', 'policy=cnf_n'], ['seed=0', 'policy=nn'],
 ['seed=1', 'policy=cnf_n'], ['seed=1', 'policy=nn']]

:func:`load_defaults` reads one group file without Hydra, for code at the edges (the environment)
that needs its defaults when constructed directly, e.g. by ``gymnasium.make``.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict

from cnfctl.errors import ConfigError, did_you_mean, first_line, require
from cnfctl.schema.fields import CONF_DIR, refused_type  # CONF_DIR: CNFCTL_CONF overrides it

__all__ = [
    "CONF_DIR",
    "ConfigError",
    "GROUP_KEY",
    "KEPT_GROUPS",
    "completed",
    "compose",
    "defaults_of",
    "default_choices",
    "expand_sweep",
    "first_point",
    "group_options",
    "known_keys",
    "load_defaults",
    "require",
    "sweep_size",
    "to_flat_dict",
    "with_new_keys",
]


_RANGE = re.compile(r"^(?P<a>[^.,\[\]]*)\.\.(?P<b>[^.,\[\]]*)$")


def yaml_syntax_error(root: Path | None = None) -> str | None:
    r"""The first YAML syntax error in the files of ``root`` (default :data:`CONF_DIR`), as one
    line naming the file, line and column; None if every file parses.

    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp()); _ = (d / "a.yaml").write_text("x: 1\ny: [2\n")
    >>> yaml_syntax_error(d)  # doctest: +ELLIPSIS
    "...a.yaml, line 3, column 1: YAML syntax error (while parsing a flow sequence...)"
    >>> import shutil; shutil.rmtree(d)
    """
    import yaml

    root = root or CONF_DIR
    for path in sorted(root.rglob("*.yaml")):
        try:
            yaml.safe_load(path.read_text())
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            where = f", line {mark.line + 1}, column {mark.column + 1}" if mark else ""
            what = " ".join(str(x) for x in (exc.context, exc.problem) if x)
            shown = path.relative_to(root.parent) if root.parent in path.parents else path
            return f"{shown}{where}: YAML syntax error ({what})"
        except (yaml.YAMLError, OSError, UnicodeDecodeError) as exc:
            return f"{path}: cannot be read as YAML ({first_line(exc)})"
    return None


def _yaml_checked(fn: Any) -> Any:
    """``fn`` with any failure first checked against the YAML of conf/: a syntax error there is
    reported as one :class:`ConfigError` naming file, line and column (not yaml's traceback)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except Exception:
            found = yaml_syntax_error()
            if found is not None:
                raise ConfigError(found) from None
            raise

    return wrapper


@_yaml_checked
def load_defaults(group_file: str) -> dict[str, Any]:
    """The resolved contents of ``conf/<group_file>.yaml`` as a plain dict (no Hydra).

    >>> load_defaults("tracking/default")["uri"].startswith(("sqlite:", "file:", "http"))
    True
    """
    path = CONF_DIR / f"{group_file}.yaml"
    if not path.is_file():
        raise ConfigError(f"no config file {path}")
    cfg = OmegaConf.load(path)
    data = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(data, dict)
    data.pop("defaults", None)
    return data


def group_options(group: str) -> list[str]:
    """The options of a config group, e.g. ``["cnf_n", "cnf_ti", "nn"]`` for ``"policy"``."""
    folder = CONF_DIR / group
    return sorted(p.stem for p in folder.glob("*.yaml")) if folder.is_dir() else []


def _primary_groups(config_name: str) -> set[str]:
    """The config groups named in the defaults list of ``conf/<config_name>.yaml``."""
    path = CONF_DIR / f"{config_name}.yaml"
    if not path.is_file():
        raise ConfigError(f"no config named '{config_name}' in {CONF_DIR}")
    defaults = OmegaConf.load(path).get("defaults", []) or []
    groups = set()
    for item in defaults:
        if isinstance(item, Mapping) or OmegaConf.is_dict(item):
            groups.update(str(k).removeprefix("override ").split("@")[0].strip() for k in item)
    return groups


def _split_override(override: str) -> tuple[str, str]:
    if "=" not in override:
        raise ConfigError(f"override '{override}' is not of the form key=value")
    key, value = override.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"override '{override}' has no key")
    return key, value


def unquoted_value(overrides: Sequence[str]) -> str | None:
    """The message for the first override Hydra's lexer rejects whose value has no quotes (a
    space, ``=``, a comma or a bracket in it), saying how to quote it past the shell; None if
    there is none.

    >>> print(unquoted_value(["seed=1", "train.out=x:y=z"]))
    override 'train.out=x:y=z': quote the value inside the argument: "train.out='x:y=z'"
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    parser = OverridesParser.create()
    for ov in overrides:
        key, _, value = ov.partition("=")
        if value.strip().startswith(("'", '"', "[", "{")):
            continue
        try:
            parser.parse_overrides([ov])
        except HydraException:
            return (
                f"override '{ov}': quote the value inside the argument: \"{key}='{value.strip()}'\""
            )
    return None


def known_keys(cfg: DictConfig, prefix: str = "") -> list[str]:
    """Every key of ``cfg`` as a dotted path, groups and leaves (``["flow", "flow.layers", …]``)."""
    keys = []
    for k, v in cfg.items():
        full = f"{prefix}{k}"
        keys.append(full)
        if isinstance(v, DictConfig):
            keys.extend(known_keys(v, full + "."))
    return keys


@_yaml_checked
def compose(config_name: str, overrides: Sequence[str] = ()) -> DictConfig:
    """Compose ``conf/<config_name>.yaml`` with overrides into a resolved, read-only config.

    Overrides of the groups in the primary config's defaults list (``policy=nn``) select group
    options through Hydra; every other override (``flow.layers=0``, ``+new.key=1``) sets a value,
    parsed with Hydra's override grammar, on the composed config. (Value overrides are applied by
    us so that a key of one primary config may share its name with a group of another, e.g. the
    point-mass demo's ``controller=cnf_ti`` beside the training group ``controller``.)

    The option chosen in each group is recorded under :data:`GROUP_KEY` (``group.policy``,
    ``group.exploration``, ``group.algo``…), so a run's params and ``config.yaml`` say which
    options composed it; it is written after the overrides (an override cannot fake it).

    Unknown keys, unknown group options and malformed overrides raise :class:`ConfigError` with a
    one-line message (and a did-you-mean where one is close).
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    groups = _primary_groups(config_name)
    overrides, preset = preset_override(config_name, overrides)
    group_overrides, value_overrides = ([f"+{PRESET_GROUP}={preset}"] if preset else []), []
    for ov in overrides:
        key, value = _split_override(ov)
        if key in groups:
            options = group_options(key)
            if value not in options:
                raise ConfigError(
                    f"unknown {key} '{value}'{did_you_mean(value, options)} "
                    f"(choose from: {', '.join(options)})"
                )
            group_overrides.append(ov)
        else:
            value_overrides.append(ov)
    try:
        parsed = OverridesParser.create().parse_overrides(value_overrides)
    except HydraException as exc:
        raise ConfigError(
            unquoted_value(value_overrides)
            or (f"bad override in {value_overrides}: {first_line(exc)}")
        ) from None
    cfg, choices = _hydra_compose(config_name, group_overrides)
    known = known_keys(cfg)
    for ov in parsed:
        key = ov.key_or_group
        if ov.is_delete():
            raise ConfigError(f"override '{ov.input_line}': deleting keys is not supported")
        if not ov.is_add() and OmegaConf.select(cfg, key, default=_MISSING) is _MISSING:
            owner = _option_with_key(key, groups)
            if owner:
                raise ConfigError(
                    f"unknown config key '{key}': it is a key of {owner} (conf/"
                    f"{owner.replace('=', '/')}.yaml); choose {owner} to use it"
                )
            raise ConfigError(
                f"unknown config key '{key}'{did_you_mean(key, known)} "
                f"(see conf/{config_name}.yaml and its groups; prefix with '+' to add a new key)"
            )
        try:
            OmegaConf.update(cfg, key, ov.value(), merge=True, force_add=ov.is_add())
        except OmegaConfBaseException as exc:
            raise ConfigError(
                refused_type(key, ov.value(), exc)
                or f"override '{ov.input_line}' is not allowed: {first_line(exc)}"
            ) from None
    with open_dict(cfg):
        cfg.pop(PRESETS_KEY, None)
        if choices:
            cfg[GROUP_KEY] = choices
    try:
        OmegaConf.resolve(cfg)
    except OmegaConfBaseException as exc:
        raise ConfigError(f"cannot resolve config '{config_name}': {first_line(exc)}") from None
    OmegaConf.set_readonly(cfg, True)
    return cfg


_MISSING = object()

#: The config group of the presets (conf/experiment/NAME.yaml, ``+experiment=NAME``) and the key
#: of a primary config (conf/train.yaml) that names the preset composed when none is given.
PRESET_GROUP, PRESETS_KEY = "experiment", "presets"


def presets() -> dict[str, str]:
    """Every preset and the first line of its header (what it is), for ``--help``.

    >>> presets()["paper"]  # doctest: +ELLIPSIS
    "The paper's setting: PPO at the published hyperparameters, ..."
    """
    out = {}
    for name in group_options(PRESET_GROUP):
        lines = (CONF_DIR / PRESET_GROUP / f"{name}.yaml").read_text().splitlines()
        about = [ln[1:].strip() for ln in lines if ln.startswith("#") and "@package" not in ln]
        out[name] = about[0] if about else ""
    return out


def _preset_table(config_name: str) -> Any:
    """The ``presets`` of ``conf/<config_name>.yaml`` (None for a config without presets)."""
    return OmegaConf.load(CONF_DIR / f"{config_name}.yaml").get(PRESETS_KEY)


def default_preset(
    config_name: str, overrides: Sequence[str] = (), table: Any = _MISSING
) -> str | None:
    """The preset ``conf/<config_name>.yaml``'s ``presets`` (or ``table``) names for the policy
    of ``overrides`` (their ``policy=``, else the defaults list's); None if it names none, or if
    ``overrides`` choose the learner (``algo=``: that learner at its defaults) or a ``tuned=``
    setting.

    >>> default_preset("train", ["policy=cnf_ti"]), default_preset("train", ["algo=ppo"])
    ('recipe', None)
    """
    table = _preset_table(config_name) if table is _MISSING else table
    given = dict(ov.split("=", 1) for ov in overrides if "=" in ov)
    if not table or "algo" in given or given.get("tuned", "null") != "null":
        return None
    return table.get(given.get("policy", default_choices(config_name).get("policy")))


def preset_override(config_name: str, overrides: Sequence[str]) -> tuple[list[str], str | None]:
    """``overrides`` without ``+experiment=NAME``, and the preset to compose: NAME, else the
    :func:`default_preset`. An unknown preset is a one-line error. (``experiment=NAME`` without
    the ``+`` is the MLflow experiment's name, whatever NAME is.)"""
    rest, given = [], []
    for ov in overrides:
        key, _, value = ov.partition("=")
        if key.strip() == f"+{PRESET_GROUP}":
            given.append(value.strip())
            continue
        rest.append(ov)
    table = _preset_table(config_name)
    if not given:
        return rest, default_preset(config_name, rest, table)
    if table is None:
        raise ConfigError(f"+{PRESET_GROUP}=... presets are settings of `cnfctl train` only")
    names = group_options(PRESET_GROUP)
    if len(given) > 1:
        raise ConfigError(f"one preset at a time: +{PRESET_GROUP}= is given {len(given)} times")
    if given[0] not in names:
        raise ConfigError(
            f"unknown preset '{given[0]}'{did_you_mean(given[0], names)} "
            f"(choose from: {', '.join(names)}; `cnfctl train --help` lists them)"
        )
    return rest, given[0]


def _hydra_compose(
    config_name: str, group_overrides: Sequence[str]
) -> tuple[DictConfig, dict[str, str | None]]:
    """Hydra's composition of ``conf/<config_name>.yaml`` with the group overrides, and the
    option chosen in each group (:func:`_choices`)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from cnfctl import schema

    schema.register()
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
            cfg = hydra_compose(
                config_name=config_name, overrides=list(group_overrides), return_hydra_config=True
            )
    except (HydraException, OmegaConfBaseException) as exc:
        raise ConfigError(
            _foreign_key(str(exc))
            or f"cannot compose '{config_name}' with {list(group_overrides)}: {first_line(exc)}"
        ) from None
    finally:
        GlobalHydra.instance().clear()
    return cfg, _choices(cfg, list(default_choices(config_name)))


def _foreign_key(message: str) -> str | None:
    """The one-line error for a group option that sets a key its target's schema lacks (e.g.
    exploration=gains, which shapes PPO's noise, with algo=ars); None for other failures."""
    pattern = r"In '([^']+)'.*Key '(\w+)' not in '(\w+)'\s+full_key: ([\w.]+)"
    match = re.search(pattern, message, re.S)
    if not match:
        return None
    where, _, schema_name, key = match.groups()
    if key.startswith("algo."):
        learner = schema_name.removesuffix("Settings").lower()
        return (
            f"{key} is not a setting of algo={learner} (set by {where.replace('/', '=')}? it "
            "shapes PPO's action noise; parameter-space search explores in parameter space: "
            "use exploration=white)"
        )
    return f"{key} is not a key of {schema_name} (set in conf/{where}.yaml)"


#: The key of a composed config that records its group choices (``group.policy: cnf_ti``).
GROUP_KEY = "group"


def _choices(cfg: DictConfig, order: Sequence[str]) -> dict[str, str | None]:
    """The option chosen in every config group (``{"policy": "cnf_ti", "tuned": None, …}``,
    groups in ``order`` first), from Hydra's record of the composition, which is then removed
    from ``cfg``."""
    with open_dict(cfg):
        hydra = cfg.pop("hydra")
    choices = OmegaConf.to_container(hydra.runtime.choices)
    assert isinstance(choices, dict)
    groups = [str(k) for k in choices if not str(k).startswith(("hydra/", "schema/"))]
    groups.sort(key=lambda g: order.index(g) if g in order else len(order))
    return {g: choices[g] for g in groups}


@_yaml_checked
def default_choices(config_name: str) -> dict[str, str | None]:
    """The group options of the defaults list of ``conf/<config_name>.yaml``, as written there
    (``{"policy": "cnf_ti", "algo": "ppo", "tuned": None, …}``).

    >>> default_choices("train")["exploration"]
    'white'
    """
    defaults = OmegaConf.load(CONF_DIR / f"{config_name}.yaml").get("defaults", []) or []
    out: dict[str, str | None] = {}
    for item in defaults:
        if isinstance(item, Mapping) or OmegaConf.is_dict(item):
            for k, v in item.items():
                out[str(k).removeprefix("override ").split("@")[0].strip()] = v
    return out


def _option_with_key(key: str, groups: set[str]) -> str:
    """``"algo=ars"`` if the option ``ars`` of group ``algo`` defines ``key`` ('' if none does),
    for keys that belong to another option than the one chosen (``algo.n_delta`` with PPO)."""
    group = key.split(".", 1)[0]
    if group not in groups:
        return ""
    for option in group_options(group):
        path = CONF_DIR / group / f"{option}.yaml"
        text = path.read_text()
        data = OmegaConf.create(text)
        if "# @package _global_" not in text:
            data = OmegaConf.create({group: data})
        if OmegaConf.select(data, key, default=_MISSING) is not _MISSING:
            return f"{group}={option}"
    return ""


def _range(key: str, value: str) -> range | None:
    """The integers of a range value ``a..b`` (None if ``value`` is no range)."""
    match = _RANGE.match(value)
    if not match:
        return None
    a, b = match.group("a").strip(), match.group("b").strip()
    try:
        lo, hi = int(a), int(b)
    except ValueError:
        raise ConfigError(
            f"range '{key}={value}' needs integers on both sides of '..' (e.g. {key}=0..9)"
        ) from None
    if lo > hi:
        example = f"e.g. {key}={hi}..{lo}" if hi >= 0 else f"{key}=A..B with A <= B"
        raise ConfigError(
            f"range '{key}={value}' is empty: the start must not exceed the end ({example})"
        )
    return range(lo, hi + 1)


def _expand_value(key: str, value: str) -> list[str]:
    numbers = _range(key, value)
    if numbers is not None:
        return [str(v) for v in numbers]
    if "," in value and not value.strip().startswith(("[", "{")):
        items = [v.strip() for v in value.split(",")]
        if any(not v for v in items):
            raise ConfigError(f"comma list '{key}={value}' has an empty item")
        return items
    return [value]


def sweep_size(overrides: Sequence[str]) -> int:
    """How many jobs :func:`expand_sweep` would make, from the axes alone (nothing is built).

    >>> sweep_size(["seed=0..999999", "policy=cnf_n,nn", "flow.layers=2"])
    2000000
    """
    size = 1
    for ov in overrides:
        key, value = _split_override(ov)
        numbers = _range(key, value)
        size *= len(numbers) if numbers is not None else len(_expand_value(key, value))
    return size


def first_point(overrides: Sequence[str]) -> list[str]:
    """The first job of :func:`expand_sweep` (the first value of every axis), built alone.

    >>> first_point(["seed=3..999999", "policy=cnf_n,nn"])
    ['seed=3', 'policy=cnf_n']
    """
    point = []
    for ov in overrides:
        key, value = _split_override(ov)
        numbers = _range(key, value)
        point.append(f"{key}={numbers[0] if numbers is not None else _expand_value(key, value)[0]}")
    return point


def expand_sweep(overrides: Sequence[str]) -> list[list[str]]:
    """The cross product of the sweep overrides, as one plain override list per job (in order)."""
    axes = []
    for ov in overrides:
        key, value = _split_override(ov)
        axes.append([f"{key}={v}" for v in _expand_value(key, value)])
    return [list(combo) for combo in itertools.product(*axes)] if axes else [[]]


def with_new_keys(old: dict[str, Any], current: dict[str, Any]) -> dict[str, Any]:
    """``old`` (a run's saved config) plus every key it lacks from ``current`` (today's defaults):
    a key a newer version of the code added keeps the old behaviour at its default, so a run
    started before it can still be resumed. Existing values are never changed.

    >>> with_new_keys({"algo": {"lr": 1}}, {"algo": {"lr": 3, "warmup": 0}, "seed": 0})
    {'algo': {'lr': 1, 'warmup': 0}, 'seed': 0}
    """
    out = dict(old)
    for key, value in current.items():
        if key not in out:
            out[key] = value
        elif isinstance(out[key], dict) and isinstance(value, dict):
            out[key] = with_new_keys(out[key], value)
    return out


#: Config groups whose option a saved run keeps when it is completed with today's defaults
#: (:func:`defaults_of`): they decide which keys exist (``algo=ars`` has no ``algo.batch_size``).
KEPT_GROUPS = ("flow", "controller", "policy", "env", "train", "algo", "exploration")


def defaults_of(saved: dict[str, Any]) -> dict[str, Any]:
    """Today's resolved config of the group options a saved run was composed with (its
    ``group.*``, else its ``algo.name`` and ``policy.kind``; no preset): where the keys it
    lacks (added to the code since it started) take their values from.

    >>> defaults_of({"group": {"algo": "ars", "policy": "nn"}})["algo"]["name"]
    'ars'
    """
    choices = dict(saved.get(GROUP_KEY) or {})
    if not choices:  # a run from before the groups were recorded
        algo, kind = (saved.get("algo") or {}).get("name"), (saved.get("policy") or {}).get("kind")
        choices = {"algo": algo, "policy": kind if kind in group_options("policy") else "nn"}
    picked = [f"{g}={choices[g]}" for g in KEPT_GROUPS if choices.get(g) in group_options(g)]
    cfg = OmegaConf.to_container(compose("train", picked), resolve=True)
    assert isinstance(cfg, dict)
    return cfg


def completed(saved: dict[str, Any]) -> dict[str, Any]:
    """A run's saved config with the keys added to the code since it started, at today's
    defaults of its own group options (:func:`with_new_keys` of :func:`defaults_of`): what
    resuming, verifying and rebuilding its model read."""
    return with_new_keys(saved, defaults_of(saved))


def to_flat_dict(cfg: DictConfig | Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Flatten a nested config into ``{"a.b.c": value}`` (lists become strings), e.g. for MLflow."""
    data = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    flat: dict[str, Any] = {}
    for k, v in data.items():
        full = f"{prefix}{k}"
        if isinstance(v, Mapping):
            flat.update(to_flat_dict(v, full + "."))
        elif isinstance(v, list | tuple):
            flat[full] = str(list(v))
        else:
            flat[full] = v
    return flat
