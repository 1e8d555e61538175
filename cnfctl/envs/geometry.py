"""Quaternions and distances in plain Python and numpy: what the scene, the starts and the
reward of the dual-arm environment compute with (quaternions are (x, y, z, w), PyBullet's order).

>>> [round(c, 12) + 0.0 for c in qrot((0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)), (1.0, 0.0, 0.0))]
[0.0, 1.0, 0.0]
>>> dist([0.0, 0, 0, 0, 0, 0, 3.0, 4.0, 0, 0, 0, 0])
5.0
"""

from __future__ import annotations

import math

import numpy as np


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4), (x, y, z, w)."""
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def qrot(q: tuple[float, ...], v: tuple[float, ...]) -> tuple[float, float, float]:
    """Rotate the 3-vector ``v`` by the unit quaternion ``q`` (x, y, z, w); plain floats."""
    x, y, z, w = q
    vx, vy, vz = v
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + y * tz - z * ty,
        vy + w * ty + z * tx - x * tz,
        vz + w * tz + x * ty - y * tx,
    )


def dist(s: list[float]) -> float:
    """|p_s - p_p| of a state ``[p_s, v_s, p_p, v_p]``."""
    dx, dy, dz = s[0] - s[6], s[1] - s[7], s[2] - s[8]
    return math.sqrt(dx * dx + dy * dy + dz * dz)
