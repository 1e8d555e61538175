"""The dual-arm environment's settings (``env.*``; docs/environment.md): the schema that
``conf/env/dual_arm.yaml`` fills, every field with its check."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from cnfctl.errors import ConfigError, did_you_mean, first_line, require
from cnfctl.schema.fields import (
    CONF_DIR,
    Settings,
    boolean,
    check_fields,
    choice,
    in_range,
    integer_in,
    non_negative,
    number,
    positive,
    refused_type,
    setting,
    vector,
)

__all__ = ["MAX_HORIZON", "STARTS", "EnvSettings", "env_settings"]

#: ``start`` values: the start must be reached exactly, or as well as inverse kinematics can.
STARTS = ("exact", "best_effort")
#: Longest episode the environment takes (about 417 s of simulated time at 240 steps/s).
MAX_HORIZON = 100_000

_vec3, _vec7 = vector(3), vector(7)


def _gravity(v: object) -> str | None:
    return number(v) or (None if v <= 0 else "must be <= 0 (world z is up)")  # type: ignore[operator]


def _finger(v: object) -> str | None:
    return in_range(0, 0.04, unit=" m")(v)


@dataclass(eq=False)
class EnvSettings(Settings):
    """The dual-arm peg-in-hole environment (docs/environment.md)."""

    time_step: float = setting("physics step", "s", positive)
    gravity: float = setting("gravity along world z", "m/s²", _gravity)
    horizon: int = setting("steps per episode", "steps", integer_in(1, MAX_HORIZON, " steps"))
    force_limit: float = setting("the action box, per force component", "N", positive)
    success_threshold: float = setting("insertion radius at the last step", "m", positive)
    reward_distance: float = setting("weight of the distance term", "", non_negative)
    reward_velocity: float = setting("weight of the velocity term", "", non_negative)
    reward_force: float = setting("weight of the force term", "", non_negative)
    reward_terminal: float = setting("bonus of an insertion", "", non_negative)
    socket_base: list[float] = setting("base of the socket's arm", "m", _vec3)
    peg_base: list[float] = setting("base of the peg's arm", "m", _vec3)
    socket_target: list[float] = setting("the socket's start position", "m", _vec3)
    socket_euler: list[float] = setting("the socket's orientation", "rad", _vec3)
    peg_target: list[float] = setting("the peg's start position", "m", _vec3)
    peg_euler: list[float] = setting("the peg's orientation", "rad", _vec3)
    start_noise: float = setting("half-width of the start square", "m", non_negative)
    offset: float = setting("offset of the peg's start (Table I)", "m", number)
    start: str = setting("how exactly a start must be reached", "", choice(*STARTS))
    socket_home: list[float] = setting("joint angles the socket's IK starts from", "rad", _vec7)
    peg_home: list[float] = setting("joint angles the peg's IK starts from", "rad", _vec7)
    joint_limits: bool = setting("enforce the arms' joint limits", "", boolean)
    ik_tolerance: float = setting("position tolerance of a reached start", "m", positive)
    ik_orientation_tolerance: float = setting("orientation tolerance of a start", "rad", positive)
    k_r: float = setting("orientation stiffness of the torque law", "", non_negative)
    k_d: float = setting("joint damping of the torque law", "", non_negative)
    kinematics_cache_tolerance: float = setting("reuse of the arms' kinematics", "", non_negative)
    finger_opening: float = setting("finger opening", "m", _finger)
    finger_force: float = setting("finger force", "N", positive)
    friction: float = setting("lateral friction of peg and socket", "", non_negative)
    peg_radius: float = setting("peg radius", "m", positive)
    peg_height: float = setting("peg height", "m", positive)
    peg_mass: float = setting("peg mass", "kg", positive)
    socket_urdf: str = setting("the socket's URDF (envs/assets/)")
    socket_hole: float = setting("depth of the socket's hole", "m", positive)
    socket_box: list[float] = setting("the socket's outer box", "m", _vec3)
    socket_mass: float = setting("socket mass", "kg", positive)
    peg_grip: list[float] = setting("where the peg's hand holds it", "m", _vec3)
    socket_grip: list[float] = setting("where the socket's hand holds it", "m", _vec3)
    constraint_force: float = setting("force of the grip constraints", "N", positive)
    blowup_limit: float = setting("speed that ends an episode as a blow-up", "m/s", positive)
    render_width: int = setting("frame width", "px", integer_in(16, 4096))
    render_height: int = setting("frame height", "px", integer_in(16, 4096))
    camera_target: list[float] = setting("where the camera looks", "m", _vec3)
    camera_distance: float = setting("camera distance", "m", positive)
    camera_yaw: float = setting("camera yaw", "deg", number)
    camera_pitch: float = setting("camera pitch", "deg", number)


def env_settings(overrides: Any = None, prefix: str = "") -> EnvSettings:
    """The environment's settings: the defaults of ``conf/env/dual_arm.yaml`` with
    ``overrides`` (a mapping, or settings already typed), every value checked (one-line
    ConfigError naming ``<prefix><key>``, with a did-you-mean for an unknown key).

    >>> env_settings({"horizon": 10}).horizon
    10
    >>> env_settings({"horizn": 10})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    cnfctl.errors.ConfigError: unknown dual-arm environment key 'horizn' — did you mean ...
    >>> env_settings({"horizon": "x"}, prefix="env.")
    Traceback (most recent call last):
    ...
    cnfctl.errors.ConfigError: env.horizon='x' must be an integer (its type in cnfctl/schema/)
    """
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(overrides, EnvSettings):
        check_fields(overrides, prefix)
        return overrides
    given = dict(overrides or {})
    names = [f.name for f in dataclasses.fields(EnvSettings)]
    unknown = sorted(set(given) - set(names))
    if unknown:
        hint = did_you_mean(prefix + unknown[0], [prefix + k for k in names])
        raise ConfigError(
            f"unknown dual-arm environment key '{prefix}{unknown[0]}'{hint} "
            f"(keys of conf/env/dual_arm.yaml: {', '.join(sorted(names))})"
        )
    try:
        node = OmegaConf.merge(_defaults(), given)
    except OmegaConfBaseException as exc:
        key = prefix + (getattr(exc, "full_key", "") or "")
        value = getattr(exc, "value", None)
        wrong = refused_type(key, value, exc) or f"{key}={value!r}: {first_line(exc)}"
        raise ConfigError(wrong) from None
    settings = OmegaConf.to_object(node)
    assert isinstance(settings, EnvSettings)
    check_fields(settings, prefix)
    return settings


@lru_cache(maxsize=1)
def _defaults() -> Any:
    """The defaults of ``conf/env/dual_arm.yaml`` typed by :class:`EnvSettings` (read once;
    merging copies it)."""
    from omegaconf import OmegaConf

    path = CONF_DIR / "env" / "dual_arm.yaml"
    require(path.is_file(), f"no config file {path}")
    return OmegaConf.merge(OmegaConf.structured(EnvSettings), OmegaConf.load(path))
