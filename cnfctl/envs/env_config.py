"""The dual-arm environment's config: the defaults of ``conf/env/dual_arm.yaml`` with overrides,
every value checked (one-line :class:`~cnfctl.errors.ConfigError`; docs/environment.md).

>>> checked_config({"horizon": 10})["horizon"]
10
>>> checked_config({"horizn": 10})  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
cnfctl.errors.ConfigError: unknown dual-arm environment key 'horizn' — did you mean 'horizon'? ...
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from cnfctl.config import load_defaults
from cnfctl.errors import ConfigError, did_you_mean, is_int, is_number, require, require_choice

#: ``start`` values (conf/env/dual_arm.yaml)
STARTS = ("exact", "best_effort")
#: Longest episode the environment takes (about 417 s of simulated time at 240 steps/s).
MAX_HORIZON = 100_000


@lru_cache(maxsize=1)
def default_config() -> dict[str, Any]:
    """The defaults of ``conf/env/dual_arm.yaml`` (read once; do not mutate)."""
    return load_defaults("env/dual_arm")


def checked_config(overrides: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """The environment config: the defaults with ``overrides``, every value checked (one-line
    :class:`~cnfctl.errors.ConfigError`; ``prefix`` names the keys, e.g. ``env.`` for the
    ``env`` group of a training config). Reachability of the start is checked by the
    environment itself, at construction and at every new offset."""
    defaults = default_config()
    unknown = sorted(set(overrides) - set(defaults))
    if unknown:
        hint = did_you_mean(prefix + unknown[0], [prefix + key for key in defaults])
        raise ConfigError(
            f"unknown dual-arm environment key '{prefix}{unknown[0]}'{hint} "
            f"(keys of conf/env/dual_arm.yaml: {', '.join(sorted(defaults))})"
        )
    cfg = {**defaults, **{k: _plain(v) for k, v in overrides.items()}}
    _validate(cfg, prefix)
    return cfg


def _plain(value: Any) -> Any:
    """OmegaConf containers (from Hydra) -> plain Python values."""
    from omegaconf import OmegaConf

    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


#: Keys of the environment config that must be positive, or non-negative, numbers.
_POSITIVE = (
    "time_step",
    "force_limit",
    "success_threshold",
    "peg_radius",
    "peg_height",
    "peg_mass",
    "socket_hole",
    "socket_mass",
    "ik_tolerance",
    "ik_orientation_tolerance",
    "constraint_force",
    "blowup_limit",
    "finger_force",
    "camera_distance",
)
_NON_NEGATIVE = (
    "k_r",
    "k_d",
    "start_noise",
    "kinematics_cache_tolerance",
    "friction",
    "reward_distance",
    "reward_velocity",
    "reward_force",
    "reward_terminal",
)
#: Keys that are lists of numbers, with their lengths.
_VECTORS = (
    ("socket_base", 3),
    ("peg_base", 3),
    ("socket_target", 3),
    ("peg_target", 3),
    ("socket_euler", 3),
    ("peg_euler", 3),
    ("peg_grip", 3),
    ("socket_grip", 3),
    ("socket_box", 3),
    ("camera_target", 3),
    ("socket_home", 7),
    ("peg_home", 7),
)


def _validate(cfg: dict[str, Any], p: str = "") -> None:
    """One-line ConfigErrors for malformed values of the environment config (``p`` prefixes the
    key names)."""
    for key in _POSITIVE:
        require(
            is_number(cfg[key]) and cfg[key] > 0, f"{p}{key}={cfg[key]!r} must be a positive number"
        )
    for key in _NON_NEGATIVE:
        require(
            is_number(cfg[key]) and cfg[key] >= 0,
            f"{p}{key}={cfg[key]!r} must be a non-negative number",
        )
    for key in ("offset", "gravity", "camera_yaw", "camera_pitch"):
        require(is_number(cfg[key]), f"{p}{key}={cfg[key]!r} must be a finite number")
    require(cfg["gravity"] <= 0, f"{p}gravity={cfg['gravity']!r} must be <= 0 (world z is up)")
    h = cfg["horizon"]
    require(
        is_int(h) and 1 <= h <= MAX_HORIZON,
        f"{p}horizon={h!r} must be an integer in [1, {MAX_HORIZON}] steps",
    )
    for key, n in _VECTORS:
        v = cfg[key]
        require(
            isinstance(v, list | tuple) and len(v) == n and all(map(is_number, v)),
            f"{p}{key}={v!r} must be a list of {n} finite numbers",
        )
    require_choice(f"{p}start", cfg["start"], STARTS)
    require(
        isinstance(cfg["joint_limits"], bool),
        f"{p}joint_limits={cfg['joint_limits']!r} must be true or false",
    )
    fo = cfg["finger_opening"]
    require(is_number(fo) and 0 <= fo <= 0.04, f"{p}finger_opening={fo!r} must be in [0, 0.04] m")
    for key in ("render_width", "render_height"):
        v = cfg[key]
        require(is_int(v) and 16 <= v <= 4096, f"{p}{key}={v!r} must be an integer in [16, 4096]")
