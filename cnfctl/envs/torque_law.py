"""The torque law of the dual-arm environment: Cartesian forces on the objects -> joint torques
(docs/environment.md, "Torque law"). Per arm::

    tau = J_t^T f + g(q) + J_t^T (0, 0, W) + J_r^T (r_c x (0, 0, W)) + J_r^T k_r e - k_d qdot

``J_t, J_r``: translational and rotational Jacobian at the reference point (one
``calculateJacobian``); ``g(q)``: the arm's gravity torques (``calculateInverseDynamics`` at zero
velocity and acceleration); ``W = m |g|`` carries the object's weight, whose moment about the
reference point is ``r_c x (0, 0, W)`` (``r_c``: centre of mass minus reference point);
``e = sign(w) vec(q_0 q^-1)``: vector part of the quaternion error to the start orientation;
``k_d``: joint damping. ``J`` and ``g`` are re-evaluated whenever a joint moved by more than
``kinematics_cache_tolerance`` since their last evaluation (:func:`read_arm`).

The hot path of every step: plain Python floats (cheaper than numpy for 3- to 9-vectors), few
PyBullet calls, module-global aliases of them.
"""

from __future__ import annotations

from operator import mul, sub
from typing import Any

from cnfctl.envs.geometry import qrot
from cnfctl.envs.quiet import import_pybullet_quietly

pb = import_pybullet_quietly()  # without its build-time banner on stderr

ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
DOF_JOINTS = ARM_JOINTS + FINGER_JOINTS  # the 9 movable joints, in PyBullet's DoF order
ZERO9 = [0.0] * 9
# hot-path aliases (module globals are cheaper to look up than pb attributes)
_getJointStates = pb.getJointStates
_calculateJacobian = pb.calculateJacobian
_calculateInverseDynamics = pb.calculateInverseDynamics
_getBasePose = pb.getBasePositionAndOrientation
_setMotors = pb.setJointMotorControlArray
_TORQUE = pb.TORQUE_CONTROL
_ZERO9 = ZERO9


def read_arm(
    arm: int,
    obj: int,
    local: list[float],
    r_obj: tuple[float, float, float],
    grasp: int,
    fingers: tuple[float, float],
    cid: int,
    tol: float,
    prev: tuple[Any, ...] | None,
) -> tuple[Any, ...]:
    """One arm's state: ``getJointStates`` (7 arm joints), ``getBasePositionAndOrientation`` of
    its object and -- unless no joint moved by more than ``tol`` [rad] since ``prev`` evaluated
    them -- ``calculateJacobian`` at the reference point and ``calculateInverseDynamics`` (gravity).

    Returns ``(arm, q9 of J and g, qdot7, J_t, J_r, g, q7 of J and g, object orientation,
    reference point - object centre of mass (world), [p, v])``.
    """
    q7, qd, _, _ = zip(*_getJointStates(arm, ARM_JOINTS, cid), strict=True)
    if prev is not None and max(map(abs, map(sub, q7, prev[6]))) <= tol:
        q, jt, jr, g, q_eval = prev[1], prev[3], prev[4], prev[5], prev[6]
    else:
        q = q7 + fingers
        jt, jr = _calculateJacobian(arm, grasp, local, q, _ZERO9, _ZERO9, cid)
        g = _calculateInverseDynamics(arm, q, _ZERO9, _ZERO9, physicsClientId=cid)  # 5th: flags
        q_eval = q7
    pos, orn = _getBasePose(obj, cid)
    rx, ry, rz = r = qrot(orn, r_obj)
    t0, t1, t2 = jt
    return (
        arm,
        q,
        qd,
        jt,
        jr,
        g,
        q_eval,
        orn,
        r,
        [
            pos[0] + rx,
            pos[1] + ry,
            pos[2] + rz,
            sum(map(mul, t0, qd)),
            sum(map(mul, t1, qd)),
            sum(map(mul, t2, qd)),
        ],
    )


def arm_torques(
    cache: tuple[Any, ...],
    orn0: tuple[float, ...],
    fx: float,
    fy: float,
    fz: float,
    weight: float,
    k_r: float,
    k_d: float,
) -> list[float]:
    """The torque law of one arm (7 torques) from its cached state (the module doc;
    docs/environment.md, "Torque law")."""
    _, _, qd, (t0, t1, t2), (r0, r1, r2), g, _, (x, y, z, w), r, _ = cache
    x0, y0, z0, w0 = orn0
    ex = -w0 * x + x0 * w - y0 * z + z0 * y  # vec(q0 * conj(q))
    ey = -w0 * y + x0 * z + y0 * w - z0 * x
    ez = -w0 * z - x0 * y + y0 * x + z0 * w
    if w0 * w + x0 * x + y0 * y + z0 * z < 0.0:
        ex, ey, ez = -ex, -ey, -ez
    fz += weight
    mx = k_r * ex - r[1] * weight  # r_c x (0, 0, W) with r_c = -r
    my = k_r * ey + r[0] * weight
    mz = k_r * ez
    return [
        a * fx + b * fy + c * fz + d * mx + e * my + h * mz + gj - k_d * vj
        for a, b, c, d, e, h, gj, vj in zip(t0, t1, t2, r0, r1, r2, g, qd, strict=False)
    ]


def apply(
    cache: tuple[tuple[Any, ...], ...],
    orn0: tuple[tuple[float, ...], ...],
    f: list[float],
    weight_up: tuple[float, float],
    k_r: float,
    k_d: float,
    cid: int,
) -> None:
    """Command the torques of both arms (one ``setJointMotorControlArray`` each) for the forces
    ``f = [f_s, f_p]`` (clipped already), from their cached states."""
    c0, c1 = cache
    o0, o1 = orn0
    w0, w1 = weight_up
    _setMotors(
        c0[0],
        ARM_JOINTS,
        _TORQUE,
        physicsClientId=cid,
        forces=arm_torques(c0, o0, f[0], f[1], f[2], w0, k_r, k_d),
    )
    _setMotors(
        c1[0],
        ARM_JOINTS,
        _TORQUE,
        physicsClientId=cid,
        forces=arm_torques(c1, o1, f[3], f[4], f[5], w1, k_r, k_d),
    )
