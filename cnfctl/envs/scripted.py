"""Hand-written controllers for the dual-arm task: baselines and a solvability check.

What they achieve on the environment: docs/environment.md, "Facts measured on this environment".

Both are callables ``obs (12,) -> action (6,)`` on the environment's observation
``[p_s, v_s, p_p, v_p]`` (agent 0 = socket, agent 1 = peg); call :meth:`reset` at the start of an
episode. Defaults: the ``linear`` and ``scripted`` sections of ``conf/dualarm.yaml`` (time step and
force limit from ``conf/env/dual_arm.yaml``).

- :class:`LinearConsensus`: ``f_p = -k (x_p - x_s) - c v_p``, ``f_s = +k (x_p - x_s) - c v_s`` — the
  consensus controller with an identity flow (docs/method.md, "Controllers": the gains convention).
- :class:`ScriptedInserter`: the two-phase controller (hover, then descend) on the shifted error
  ``e = (x_p - x_s) - h z``: ``f_p = -k e - c v_p``, ``f_s = +k e - c v_s``, clipped; ``h`` stays at
  the hover height until the peg tip is within ``xy_tolerance`` (horizontally) and ``z_tolerance``
  (vertically) of the hover point ``x_s + h z``, then decreases at ``descent_speed`` to ``depth``.

>>> import numpy as np
>>> ctrl = LinearConsensus(k=100.0, c=10.0)
>>> obs = np.zeros(12, np.float32); obs[6:9] = (0.0, 0.0, 0.1)   # peg 10 cm above the socket
>>> ctrl(obs)[[2, 5]]                           # z forces of socket and peg: pulled together
array([ 10., -10.], dtype=float32)
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from cnfctl.config import load_defaults
from cnfctl.errors import require
from cnfctl.schema.env import EnvSettings, env_settings


@lru_cache(maxsize=1)
def _defaults() -> dict[str, Any]:
    """The ``linear`` and ``scripted`` sections of ``conf/dualarm.yaml`` (read once)."""
    demo = load_defaults("dualarm")
    return {"linear": demo["linear"], "scripted": demo["scripted"]}


@lru_cache(maxsize=1)
def _env() -> EnvSettings:
    """The environment's default settings (``conf/env/dual_arm.yaml``, read once)."""
    return env_settings()


def _pick(value: float | None, section: str, key: str) -> float:
    return float(_defaults()[section][key] if value is None else value)


class LinearConsensus:
    """Linear consensus ``f_i = -k (x_i - x_j) - c v_i`` (CNF-TI with an identity flow).

    ``k`` is a number or one stiffness per axis ``(k_x, k_y, k_z)`` (``K = diag(k)``).
    ``force_limit`` clips each component (the environment clips anyway; clipping here keeps the
    returned action inside the action space).
    """

    def __init__(
        self,
        k: float | list[float] | None = None,
        c: float | None = None,
        force_limit: float | None = None,
    ) -> None:
        gains = _defaults()["linear"]["k"] if k is None else k
        self.k = np.asarray(gains, dtype=np.float64) if np.ndim(gains) else float(gains)
        self.c = _pick(c, "linear", "c")
        self.force_limit = float(_env().force_limit if force_limit is None else force_limit)
        require(
            np.shape(self.k) in ((), (3,))
            and bool(np.all(np.asarray(self.k) >= 0))
            and self.c >= 0,
            f"linear gains k={gains}, c={self.c} must be >= 0 (k: a number or 3 per-axis values)",
        )

    def reset(self) -> None:
        """Stateless; present for a uniform controller interface."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64)
        e = o[6:9] - o[0:3]
        f_s = self.k * e - self.c * o[3:6]
        f_p = -self.k * e - self.c * o[9:12]
        lim = self.force_limit
        return np.clip(np.concatenate([f_s, f_p]), -lim, lim).astype(np.float32)


class ScriptedInserter:
    """Two-phase insertion: hover above the hole, then descend into it.

    ``phase`` is ``"hover"`` or ``"descend"``; ``h`` the current vertical set-point of the peg tip
    above the socket reference point [m].
    """

    def __init__(
        self,
        k: float | None = None,
        c: float | None = None,
        hover: float | None = None,
        depth: float | None = None,
        descent_speed: float | None = None,
        xy_tolerance: float | None = None,
        z_tolerance: float | None = None,
        time_step: float | None = None,
        force_limit: float | None = None,
    ) -> None:
        self.k = _pick(k, "scripted", "k")
        self.c = _pick(c, "scripted", "c")
        self.hover = _pick(hover, "scripted", "hover")
        self.depth = _pick(depth, "scripted", "depth")
        self.descent_speed = _pick(descent_speed, "scripted", "descent_speed")
        self.xy_tolerance = _pick(xy_tolerance, "scripted", "xy_tolerance")
        self.z_tolerance = _pick(z_tolerance, "scripted", "z_tolerance")
        env = _env()
        self.time_step = float(env.time_step if time_step is None else time_step)
        self.force_limit = float(env.force_limit if force_limit is None else force_limit)
        require(
            self.hover > self.depth, f"scripted hover={self.hover} must be above depth={self.depth}"
        )
        require(self.descent_speed > 0, f"scripted descent_speed={self.descent_speed} must be > 0")
        self.reset()

    def reset(self) -> None:
        """Back to the hover phase."""
        self.phase = "hover"
        self.h = self.hover

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64)
        rel = o[6:9] - o[0:3]  # peg tip relative to the socket reference point
        if self.phase == "hover":
            off = rel - (0.0, 0.0, self.hover)
            if np.hypot(off[0], off[1]) < self.xy_tolerance and abs(off[2]) < self.z_tolerance:
                self.phase = "descend"
        if self.phase == "descend":
            self.h = max(self.depth, self.h - self.descent_speed * self.time_step)
        e = rel - (0.0, 0.0, self.h)
        f_s = self.k * e - self.c * o[3:6]
        f_p = -self.k * e - self.c * o[9:12]
        lim = self.force_limit
        return np.clip(np.concatenate([f_s, f_p]), -lim, lim).astype(np.float32)


def rollout(
    env: Any, controller: Any, seed: int | None = None, options: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Run one episode of ``controller`` on ``env``; return distances, actions and the outcome.

    Keys: ``distance`` (per step, including the start), ``actions``, ``obs``, ``reward``
    (return), ``is_success`` (last step), ``final_distance``, ``physics_blowup``.
    """
    obs, info = env.reset(seed=seed, options=options)
    controller.reset()
    distances, actions, observations = [info["distance"]], [], [obs]
    total = 0.0
    while True:
        action = controller(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        distances.append(info["distance"])
        actions.append(action)
        observations.append(obs)
        if terminated or truncated:
            break
    return {
        "distance": np.array(distances),
        "actions": np.array(actions),
        "obs": np.array(observations),
        "reward": total,
        "is_success": bool(info["is_success"]),
        "final_distance": float(info["distance"]),
        "physics_blowup": bool(info["physics_blowup"]),
    }
