"""Dual-arm peg-in-hole on PyBullet as a gymnasium environment (docs/environment.md; paper V-B).

Two Franka Pandas on a plane: the "left" arm (base (0, 0.8, 0)) holds the **socket**, the "right"
arm (base (0, 0, 0)) holds the **peg**. Both objects are separate rigid bodies attached to the
grasp frames (link ``panda_grasptarget``) by fixed constraints; collisions between an object and
its own arm are disabled (the grasp is a constraint, not a contact). Defaults and every number:
``conf/env/dual_arm.yaml``.

**Observation** (12, float32), world frame, agent 0 = socket, agent 1 = peg::

    [p_s, v_s, p_p, v_p]

``p_s`` is the socket's reference point (bottom centre of its square through-hole, which opens
towards +z) and ``p_p`` the peg's (bottom centre of the cylinder). Positions come from the object
bodies' own poses; velocities are ``J_t qdot`` with ``J_t`` the arm's Jacobian at the reference
point (exact for the rigid grasp; the fixed constraint's compliance is sub-millimetre).

**Action** (6, float32) ``[f_s, f_p]``: Cartesian forces [N] on those points. Every component is
clipped to ``[-force_limit, force_limit]`` (the action-space bounds) before use, and the reward's
force term uses the clipped force. A NaN or infinite action raises ``ValueError``. Per arm the
force becomes joint torques (docs/environment.md, "Torque law")::

    tau = J_t^T f + g(q) + J_t^T (0, 0, W) + J_r^T (r_c x (0, 0, W)) + J_r^T k_r e - k_d qdot

``J_t, J_r``: translational and rotational Jacobian at the reference point (one
``calculateJacobian``); ``g(q)``: the arm's gravity torques (``calculateInverseDynamics`` at zero
velocity and acceleration); ``W = m |g|`` carries the object's weight, whose moment about the
reference point is ``r_c x (0, 0, W)`` (``r_c``: centre of mass minus reference point), i.e.
``J_t^T`` of the weight at the centre of mass; ``e = sign(w) vec(q_0 q^-1)``: vector part of the
quaternion error to the start orientation (``k_r e ~ k_r theta / 2``); ``k_d``: joint damping.
Only the 7 arm joints are torque controlled (their default motors are disabled once; one
``setJointMotorControlArray`` per arm and step); the finger joints are locked by position control
at ``finger_opening`` (they are not ancestors of the grasp link, so they enter neither Jacobian).
Torques are not clipped. ``J`` and ``g`` are re-evaluated whenever a joint moved by more than
``kinematics_cache_tolerance`` (1e-6 rad) since their last evaluation, i.e. every step unless the
arms are at rest.

**Reward** per step (docs/environment.md, "Reward and success")::

    r = -|p_s - p_p| - 0.1 (|v_s| + |v_p|) - 1e-3 (|f_s| + |f_p|)   (last step: - 10 |p_s - p_p|)

Episodes truncate after ``horizon`` steps. ``info`` at every step: ``distance``, ``is_success``
(``distance < success_threshold``, meaningful at the last step), ``reward_terms`` (``distance``,
``velocity``, ``force``, ``terminal``), ``physics_blowup``. A non-finite (or absurd,
``> blowup_limit``) state terminates the episode with ``physics_blowup=True``, the last finite
observation and the terminal penalty of the last finite distance.

**Start** (docs/environment.md, "Start positions"): grasp-frame targets plus
``U(-start_noise, start_noise)`` in x and y (from the environment's ``np_random``), plus ``offset``
in z on both; joints by inverse kinematics (damped least squares on the exact Jacobian,
deterministically seeded), then reset. The scene is restored from a snapshot taken at construction
(no URDF is reloaded). Every new offset is checked once: all four corners of the perturbation square
must be reached within ``ik_tolerance`` and keep the arms and objects above the floor; otherwise a
:class:`~cnfctl.errors.ConfigError` names the offset and the reachable range: with the defaults
``[-0.30, +0.05]`` m (above, the right arm cannot reach its target with the hand pointing down;
below, the left arm would hit the floor). **Joint limits**: the start poses need the left wrist
slightly beyond the Panda's URDF limit (joint 7 at ~3.0 rad > 2.967), as in the reference prototype;
with ``joint_limits: false`` (default) the limits are widened so that PyBullet's limit constraints
never act (otherwise some starts drift by centimetres under zero action); with ``joint_limits:
true`` they are enforced and starts beyond them are rejected like unreachable ones.

**Geometry** (``peg_grip``, ``socket_grip``; chosen to reproduce the start measured on the
prototype, docs/environment.md): the peg tip starts 17.5 cm above and on average 23 cm to the -y
side of the hole's bottom centre; the hole is a 5 cm deep through-hole, so success (distance < 1 cm)
needs the peg at least 4 cm deep. Measured on this environment (seeds 0-19): the scripted inserter
succeeds 20/20 (18/20 on seeds 100-119), linear consensus with k = 100, c = 10 4/20 (the others end
pressed against the outside of the ring wall, 0.098 m short), zero action moves the objects < 1e-6 m
in 250 steps.

>>> env = DualArmPegInHoleEnv()
>>> obs, info = env.reset(seed=0)
>>> obs.shape, round(info["distance"], 2)
((12,), 0.32)
>>> env.close()
"""

from __future__ import annotations

import contextlib
import difflib
import math
from functools import lru_cache
from operator import mul, sub
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet_data
from gymnasium import spaces

from cnfctl.config import load_defaults
from cnfctl.envs.quiet import import_pybullet_quietly
from cnfctl.errors import ConfigError, is_int, is_number, require

pb = import_pybullet_quietly()  # without its build-time banner on stderr

ASSETS = Path(__file__).resolve().parent / "assets"
ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
DOF_JOINTS = ARM_JOINTS + FINGER_JOINTS  # the 9 movable joints, in PyBullet's DoF order
GRASP_LINK_NAME = "panda_grasptarget"
SOCKET, PEG = 0, 1
#: iteration budget of the start IK (damped least squares; a few steps from a nearby seed)
_IK_ITERATIONS = 60
#: best-effort starts: iterations, orientation weight (rad counted 10x a metre), damping, step cap
_BEST_EFFORT_IK = (300, 10.0, 1e-4, 0.1)
#: ``start`` values (conf/env/dual_arm.yaml)
STARTS = ("exact", "best_effort")
#: lowest allowed point of arms (links above the base) and objects at the start [m]
_FLOOR_CLEARANCE = 0.005
_ZERO9 = [0.0] * 9
# hot-path aliases (module globals are cheaper to look up than pb attributes)
_getJointStates = pb.getJointStates
_calculateJacobian = pb.calculateJacobian
_calculateInverseDynamics = pb.calculateInverseDynamics
_getBasePose = pb.getBasePositionAndOrientation
_setMotors = pb.setJointMotorControlArray
_stepSimulation = pb.stepSimulation
_TORQUE = pb.TORQUE_CONTROL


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
        close = difflib.get_close_matches(unknown[0], list(defaults), n=1)
        hint = f" — did you mean '{prefix}{close[0]}'?" if close else ""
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


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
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


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4), (x, y, z, w)."""
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def _qrot(q: tuple[float, ...], v: tuple[float, ...]) -> tuple[float, float, float]:
    """Rotate the 3-vector ``v`` by the unit quaternion ``q`` (x, y, z, w); plain floats."""
    x, y, z, w = q
    vx, vy, vz = v
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + y * tz - z * ty,
        vy + w * ty + z * tx - x * tz,
        vz + w * tz + x * ty - y * tx,
    )


def _dist(s: list[float]) -> float:
    """|p_s - p_p| of a state ``[p_s, v_s, p_p, v_p]``."""
    dx, dy, dz = s[0] - s[6], s[1] - s[7], s[2] - s[8]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


# ----------------------------------------------------------------------------------------------
# hot path: plain Python floats (cheaper than numpy for 3- to 9-vectors), few PyBullet calls


def _read_arm(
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
    rx, ry, rz = r = _qrot(orn, r_obj)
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


def _arm_torques(
    cache: tuple[Any, ...],
    orn0: tuple[float, ...],
    fx: float,
    fy: float,
    fz: float,
    weight: float,
    k_r: float,
    k_d: float,
) -> list[float]:
    """The torque law of one arm (7 torques) from its cached state (module docstring;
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


class DualArmPegInHoleEnv(gym.Env):
    """Two Pandas insert a peg into a socket; actions are Cartesian forces on the two objects.

    See the module docstring for observation, action, torque law, reward and start state.
    ``render_mode`` is ``None`` or ``"rgb_array"``; every key of ``conf/env/dual_arm.yaml`` can be
    overridden by keyword (unknown key -> :class:`~cnfctl.errors.ConfigError`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, render_mode: str | None = None, **overrides: Any) -> None:
        super().__init__()
        cfg = checked_config(overrides)
        require(
            render_mode in (None, "rgb_array"),
            f"render_mode '{render_mode}' is not supported (use None or 'rgb_array')",
        )
        self.render_mode = render_mode
        self.cfg = cfg
        self.horizon = int(cfg["horizon"])
        self.time_step = float(cfg["time_step"])
        self.force_limit = float(cfg["force_limit"])
        self.offset = float(cfg["offset"])
        self.success_threshold = float(cfg["success_threshold"])
        self._w = (
            float(cfg["reward_distance"]),
            float(cfg["reward_velocity"]),
            float(cfg["reward_force"]),
            float(cfg["reward_terminal"]),
        )
        self._k_r, self._k_d = float(cfg["k_r"]), float(cfg["k_d"])
        self._blowup = float(cfg["blowup_limit"])
        self._cache_tol = float(cfg["kinematics_cache_tolerance"])
        self.action_space = spaces.Box(-self.force_limit, self.force_limit, (6,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (12,), np.float32)

        self._t = 0
        self._state: list[float] | None = None
        self._cache: tuple[tuple[Any, ...], ...] = ()
        self._orn0: tuple[tuple[float, ...], ...] = ()
        self._last_finite_distance = 0.0
        #: per offset: (nominal joint solution, d q / d (x, y) at it) of each arm
        self._nominal: dict[float, list[tuple[np.ndarray, np.ndarray]]] = {}
        self._infeasible: dict[float, str] = {}
        self._reach: tuple[float, float] | None = None
        self._cid: int | None = pb.connect(pb.DIRECT)
        try:
            self._build_scene(cfg)
            self._nominal_q(self.offset)  # fail early on an unreachable configured offset
        except Exception:
            self.close()
            raise

    # ------------------------------------------------------------------------------------------
    # construction
    def _build_scene(self, cfg: dict[str, Any]) -> None:
        """Arms, objects, grasps, joint limits and the start pose; a snapshot to reset to."""
        cid = self._cid
        pb.setTimeStep(self.time_step, physicsClientId=cid)
        pb.setGravity(0.0, 0.0, float(cfg["gravity"]), physicsClientId=cid)
        self._load_arms(cfg)
        self._load_objects(cfg)
        self._grasp_objects(cfg)
        self._set_joint_limits(cfg)
        fo = float(cfg["finger_opening"])
        self._home = [
            np.array(list(cfg[k]) + [fo, fo], dtype=float) for k in ("socket_home", "peg_home")
        ]
        for arm, home in zip(self._arms, self._home, strict=True):
            self._set_joints(arm, home.tolist())
        self._place_objects()
        self._saved = pb.saveState(physicsClientId=cid)
        self._set_camera(cfg)

    def _load_arms(self, cfg: dict[str, Any]) -> None:
        """The plane and the two Pandas; their grasp link and start targets."""
        cid = self._cid
        data = pybullet_data.getDataPath()
        # Without rendering the arms' and the floor's visual meshes are not loaded: a third of
        # the memory per env (~45 instead of ~140 MB) and bit-identical physics.
        flags = pb.URDF_ENABLE_CACHED_GRAPHICS_SHAPES
        if self.render_mode is None:
            flags |= pb.URDF_IGNORE_VISUAL_SHAPES
        self._plane = pb.loadURDF(str(Path(data, "plane.urdf")), flags=flags, physicsClientId=cid)
        panda = str(Path(data, "franka_panda", "panda.urdf"))
        self._arms = tuple(
            pb.loadURDF(
                panda, cfg[key], [0, 0, 0, 1], useFixedBase=True, flags=flags, physicsClientId=cid
            )
            for key in ("socket_base", "peg_base")
        )
        arm = self._arms[0]
        self._n_links = pb.getNumJoints(arm, physicsClientId=cid)
        names = [
            pb.getJointInfo(arm, j, physicsClientId=cid)[12].decode() for j in range(self._n_links)
        ]
        self._grasp = names.index(GRASP_LINK_NAME)
        # The grasp link carries no mass, so its centre-of-mass frame (the frame of
        # calculateJacobian, getLinkState and createConstraint) is its link frame.
        assert np.allclose(pb.getDynamicsInfo(arm, self._grasp, physicsClientId=cid)[3], 0.0)
        self._targets = np.array([cfg["socket_target"], cfg["peg_target"]], dtype=float)
        self._target_quat = np.array(
            [pb.getQuaternionFromEuler(cfg[k]) for k in ("socket_euler", "peg_euler")]
        )

    def _load_objects(self, cfg: dict[str, Any]) -> None:
        """Peg and socket, and where their reference points sit in the grasp frames."""
        cid = self._cid
        # peg: a cylinder along its local z, centre of mass at its centre
        r, h = float(cfg["peg_radius"]), float(cfg["peg_height"])
        col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=h, physicsClientId=cid)
        vis = pb.createVisualShape(
            pb.GEOM_CYLINDER,
            radius=r,
            length=h,
            rgbaColor=[0.2, 0.45, 0.85, 1.0],
            physicsClientId=cid,
        )
        peg = pb.createMultiBody(float(cfg["peg_mass"]), col, vis, [0, 0, -1], physicsClientId=cid)
        # socket: the packaged URDF (link frame = hole bottom centre, centre of mass above it)
        path = Path(cfg["socket_urdf"])
        path = path if path.is_absolute() else ASSETS / path
        require(path.is_file(), f"socket_urdf='{cfg['socket_urdf']}' not found (looked at {path})")
        socket = pb.loadURDF(str(path), [0, 0, -1], physicsClientId=cid)
        self._objects = (socket, peg)
        self._check_socket(cfg, socket, path)

        # Object frames are aligned with the world at the nominal start orientation, so an
        # object's orientation in its grasp frame is the inverse of the nominal grasp orientation.
        obj_q = np.array([pb.invertTransform([0, 0, 0], q)[1] for q in self._target_quat])
        # reference points: in the object's centre-of-mass frame (socket: its link frame, below
        # the centre of mass; peg: -h/2 along its axis) and in the grasp frame (peg_grip names
        # the peg's centre, socket_grip the hole's bottom centre)
        ref_in_obj = np.array(
            [
                -np.asarray(pb.getDynamicsInfo(socket, -1, physicsClientId=cid)[3]),
                [0.0, 0.0, -h / 2],
            ]
        )
        ref_in_grasp = np.array([cfg["socket_grip"], cfg["peg_grip"]], dtype=float)
        ref_in_grasp[PEG] += _rotate(obj_q[PEG], ref_in_obj[PEG])
        com_in_grasp = ref_in_grasp - _rotate(obj_q, ref_in_obj)
        self._ref_in_grasp, self._ref_in_obj = ref_in_grasp, ref_in_obj
        self._com_in_grasp, self._obj_in_grasp_q = com_in_grasp, obj_q
        #: per arm: (arm, object, reference point in the grasp frame, reference point - centre of
        #: mass in the object frame), what the hot path iterates over
        self._hot = tuple(
            (arm, obj, [float(x) for x in loc], (float(rr[0]), float(rr[1]), float(rr[2])))
            for arm, obj, loc, rr in zip(
                self._arms, self._objects, ref_in_grasp, ref_in_obj, strict=True
            )
        )
        g = -float(cfg["gravity"])
        self._weight_up = (float(cfg["socket_mass"]) * g, float(cfg["peg_mass"]) * g)

    def _grasp_objects(self, cfg: dict[str, Any]) -> None:
        """Fix each object to its hand (constraint, no self-collision), friction, torque control
        of the arm joints, fingers locked by a position servo."""
        cid = self._cid
        com_in_grasp, obj_q = self._com_in_grasp, self._obj_in_grasp_q
        fr, fo = float(cfg["friction"]), float(cfg["finger_opening"])
        self._fingers = (fo, fo)
        self._constraints = []
        for arm, obj, c_pos, c_q in zip(
            self._arms, self._objects, com_in_grasp, obj_q, strict=True
        ):
            pb.changeDynamics(
                obj,
                -1,
                lateralFriction=fr,
                spinningFriction=fr,
                rollingFriction=fr,
                physicsClientId=cid,
            )
            for link in range(-1, self._n_links):
                pb.setCollisionFilterPair(arm, obj, link, -1, 0, physicsClientId=cid)
            cons = pb.createConstraint(
                arm,
                self._grasp,
                obj,
                -1,
                pb.JOINT_FIXED,
                [0, 0, 0],
                c_pos.tolist(),
                [0, 0, 0],
                c_q.tolist(),
                [0, 0, 0, 1],
                physicsClientId=cid,
            )
            pb.changeConstraint(cons, maxForce=float(cfg["constraint_force"]), physicsClientId=cid)
            self._constraints.append(cons)
            # torque control: disable the default velocity motors of the arm joints (once)
            pb.setJointMotorControlArray(
                arm, ARM_JOINTS, pb.VELOCITY_CONTROL, forces=[0.0] * 7, physicsClientId=cid
            )
            # the fingers are locked by a position servo
            pb.setJointMotorControlArray(
                arm,
                FINGER_JOINTS,
                pb.POSITION_CONTROL,
                targetPositions=[fo, fo],
                forces=[float(cfg["finger_force"])] * 2,
                physicsClientId=cid,
            )

    def _set_joint_limits(self, cfg: dict[str, Any]) -> None:
        """The URDF limits of the arm joints: enforced (``joint_limits``) or widened."""
        cid = self._cid
        #: URDF limits of the 7 arm joints [rad] (the same for both arms)
        self._limits = np.array(
            [pb.getJointInfo(self._arms[0], j, physicsClientId=cid)[8:10] for j in ARM_JOINTS]
        )
        self._joint_limits = bool(cfg["joint_limits"])
        if not self._joint_limits:
            # PyBullet enforces the URDF limits of revolute joints with limit constraints; the
            # start poses need the left arm slightly beyond them (joint 7 ~3.0 > 2.967 rad),
            # which would make the start drift. Widen them so that they never act.
            for arm in self._arms:
                for j in ARM_JOINTS:
                    pb.changeDynamics(
                        arm, j, jointLowerLimit=-1e3, jointUpperLimit=1e3, physicsClientId=cid
                    )

    def _set_camera(self, cfg: dict[str, Any]) -> None:
        """View and projection of the rendered frames."""
        cid = self._cid
        w, hgt = int(cfg["render_width"]), int(cfg["render_height"])
        self._view = pb.computeViewMatrixFromYawPitchRoll(
            cfg["camera_target"],
            float(cfg["camera_distance"]),
            float(cfg["camera_yaw"]),
            float(cfg["camera_pitch"]),
            0.0,
            2,
            physicsClientId=cid,
        )
        self._proj = pb.computeProjectionMatrixFOV(50.0, w / hgt, 0.05, 5.0, physicsClientId=cid)

    def _check_socket(self, cfg: dict[str, Any], socket: int, path: Path) -> None:
        """The socket geometry and mass come from its URDF; check they are what the config says."""
        cid = self._cid
        shapes = pb.getCollisionShapeData(socket, -1, physicsClientId=cid)
        boxes = [s for s in shapes if s[2] == pb.GEOM_BOX]
        mass = pb.getDynamicsInfo(socket, -1, physicsClientId=cid)[0]
        want = sorted(float(x) for x in cfg["socket_box"])
        ok = len(boxes) == len(shapes) == 4
        ok = ok and all(np.allclose(sorted(b[3]), want, atol=1e-6) for b in boxes)
        if ok:
            # the hole: the largest centred square [-s, s]^2 that no box overlaps (box positions
            # are relative to the centre of mass, which lies on the hole axis)
            s_max = math.inf
            for b in boxes:
                gaps = []
                for k in (0, 1):
                    lo, hi = b[5][k] - b[3][k] / 2, b[5][k] + b[3][k] / 2
                    gaps.append(0.0 if lo <= 0.0 <= hi else min(abs(lo), abs(hi)))
                s_max = min(s_max, max(gaps))
            ok = abs(2 * s_max - float(cfg["socket_hole"])) < 1e-6
        require(
            ok and abs(mass - float(cfg["socket_mass"])) < 1e-9,
            f"socket_hole/socket_box/socket_mass ({cfg['socket_hole']}, {cfg['socket_box']}, "
            f"{cfg['socket_mass']}) do not match {path.name}: the socket geometry comes from its "
            "URDF (pass socket_urdf=<file> together with matching values)",
        )

    # ------------------------------------------------------------------------------------------
    # start configurations
    def _set_joints(self, arm: int, q: list[float]) -> None:
        pb.resetJointStatesMultiDof(
            arm, DOF_JOINTS, [[x] for x in q], [[0.0]] * 9, physicsClientId=self._cid
        )

    def _ik(
        self,
        i: int,
        seed: np.ndarray,
        target: np.ndarray,
        iterations: int = _IK_ITERATIONS,
        weight: float = 1.0,
        damping: float = 1e-6,
        cap: float = 0.2,
    ) -> tuple[np.ndarray, float, float]:
        """Joint positions (9) that put grasp frame ``i`` at ``target`` (nominal orientation).

        Damped least squares on the exact 6 x 7 Jacobian (position and rotation-vector error in
        the world frame, the rotation rows weighted by ``weight``; steps capped at ``cap`` rad)
        from ``seed`` until the residual is below 1e-6 m and 1e-5 rad. Returns the solution and
        its position and orientation residuals; leaves the arm at the solution.
        """
        arm, quat, cid = self._arms[i], self._target_quat[i], self._cid
        q = np.array(seed, dtype=float)
        pos_err = ang_err = math.inf
        e = np.empty(6)
        w = np.array([1.0, 1.0, 1.0, weight, weight, weight])
        for _ in range(iterations):
            ql = q.tolist()
            self._set_joints(arm, ql)
            pos, orn = pb.getLinkState(
                arm, self._grasp, computeForwardKinematics=1, physicsClientId=cid
            )[:2]
            e[:3] = target - pos
            dq = _quat_mul(quat, (-orn[0], -orn[1], -orn[2], orn[3]))
            if dq[3] < 0.0:
                dq = -dq
            s = math.sqrt(dq[0] ** 2 + dq[1] ** 2 + dq[2] ** 2)
            ang_err = 2.0 * math.atan2(s, dq[3])
            e[3:] = dq[:3] * (ang_err / s) if s > 1e-12 else 2.0 * dq[:3]
            pos_err = math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
            if pos_err < 1e-6 and ang_err < 1e-5:
                break
            jt, jr = pb.calculateJacobian(
                arm, self._grasp, [0.0, 0.0, 0.0], ql, _ZERO9, _ZERO9, physicsClientId=cid
            )
            jac = np.array(jt + jr)[:, :7] * w[:, None]
            step = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), e * w)
            biggest = np.abs(step).max()
            if biggest > cap:
                step *= cap / biggest
            q[:7] += step
        return q, pos_err, ang_err

    def _start_ik(
        self,
        i: int,
        seed: np.ndarray,
        target: np.ndarray,
    ) -> tuple[np.ndarray, float, float]:
        """:meth:`_ik`; with ``start=best_effort`` and the target out of reach, the
        orientation-first solve from the same seed instead (deterministic): as high/far as the
        arm gets with the hand (nearly) pointing down."""
        q, pe, ae = self._ik(i, seed, target)
        tol_p, tol_a = float(self.cfg["ik_tolerance"]), float(self.cfg["ik_orientation_tolerance"])
        if self.cfg["start"] == "best_effort" and (pe > tol_p or ae > tol_a):
            iterations, weight, damping, cap = _BEST_EFFORT_IK
            q, pe, ae = self._ik(i, seed, target, iterations, weight, damping, cap)
            pe = ae = 0.0  # accepted wherever it lands; reset() reports where that is
        return q, pe, ae

    def _start_violation(self, i: int, q: np.ndarray, target: np.ndarray) -> str:
        """Why arm ``i``, joints ``q`` (set), cannot start: floor or joint limits ('' if it can)."""
        name = ("socket", "peg")[i]
        if self._joint_limits:
            lo, hi = self._limits[:, 0], self._limits[:, 1]
            bad = np.flatnonzero((q[:7] < lo) | (q[:7] > hi))
            if bad.size:
                j = int(bad[0])
                return (
                    f"joint {j + 1} of the {name} arm would start at {q[j]:.3f} rad, outside "
                    f"its limits [{lo[j]:.3f}, {hi[j]:.3f}] (joint_limits=true)"
                )
        cid = self._cid
        low = min(
            pb.getAABB(self._arms[i], link, physicsClientId=cid)[0][2]
            for link in range(2, self._n_links)
        )
        quat = self._target_quat[i]
        obj_low = target[2] + _rotate(quat, self._ref_in_grasp[i])[2]  # object bottoms
        if min(low, obj_low) < _FLOOR_CLEARANCE:
            return f"the {name} arm would start at z = {min(low, obj_low):.3f} m, in the floor"
        return ""

    def _check_offset(self, offset: float) -> str:
        """Solve and cache the nominal start at ``offset``; '' if feasible, else the reason."""
        if offset in self._nominal:
            return ""
        if offset in self._infeasible:
            return self._infeasible[offset]
        # the IK moves the arms: keep whatever episode is running intact
        snapshot = pb.saveState(physicsClientId=self._cid)
        try:
            return self._solve_offset(offset)
        finally:
            pb.restoreState(snapshot, physicsClientId=self._cid)
            pb.removeState(snapshot, physicsClientId=self._cid)

    def _solve_offset(self, offset: float) -> str:
        n = float(self.cfg["start_noise"])
        tol_p, tol_a = float(self.cfg["ik_tolerance"]), float(self.cfg["ik_orientation_tolerance"])
        solutions = []
        for i, name in ((SOCKET, "socket"), (PEG, "peg")):
            base = self._targets[i] + [0.0, 0.0, offset]
            nominal, pe, ae = self._start_ik(i, self._home[i], base)
            why = self._start_violation(i, nominal, base)
            # d q / d (x, y): the minimum-norm joint motion for a horizontal target shift
            jt, jr = pb.calculateJacobian(
                self._arms[i],
                self._grasp,
                [0.0, 0.0, 0.0],
                nominal.tolist(),
                _ZERO9,
                _ZERO9,
                physicsClientId=self._cid,
            )
            jac = np.array(jt + jr)[:, :7]
            dq_dxy = np.linalg.pinv(jac)[:, :2]
            for dx, dy in ((0.0, 0.0), (-n, -n), (-n, n), (n, -n), (n, n)):
                if why:
                    break
                target = base + [dx, dy, 0.0]
                if dx or dy:
                    seed = nominal.copy()
                    seed[:7] += dq_dxy @ (dx, dy)
                    q, pe, ae = self._start_ik(i, seed, target)
                    why = self._start_violation(i, q, target)
                if pe > tol_p or ae > tol_a:
                    why = (
                        f"the {name} arm misses its start target "
                        f"{np.round(target, 3).tolist()} by {pe * 1000:.1f} mm / {ae:.3f} rad "
                        f"(ik_tolerance {tol_p} m / {tol_a} rad)"
                    )
            if why:
                self._infeasible[offset] = why
                return why
            solutions.append((nominal, dq_dxy))
        self._nominal[offset] = solutions
        return ""

    def _nominal_q(self, offset: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """Cached nominal starts at ``offset``; ConfigError naming the reachable range if none."""
        why = self._check_offset(offset)
        if why:
            lo, hi = self.reachable_offsets()
            where = (
                "no offset is reachable for this configuration"
                if math.isnan(lo)
                else f"reachable offsets for this configuration: [{lo:+.2f}, {hi:+.2f}] m"
            )
            raise ConfigError(f"offset={offset:g} m is unreachable: {why}; {where}")
        return self._nominal[offset]

    def reachable_offsets(self, step: float = 0.01, limit: float = 1.0) -> tuple[float, float]:
        """The range of ``offset`` [m] whose whole start square passes the IK and floor checks.

        Scans from 0 outwards in ``step`` increments (both directions) up to ``limit``, stopping
        at the first failure; takes a few tenths of a second, so it runs only when asked or when
        an offset is unreachable. The default scan is cached.
        """
        if self._reach is not None and (step, limit) == (0.01, 1.0):
            return self._reach
        bounds = []
        for sign in (-1.0, 1.0):
            last, k = math.nan, 0
            while k * step <= limit + 1e-12:
                off = round(sign * k * step, 10)
                if self._check_offset(off):
                    break
                last, k = off, k + 1
            bounds.append(last)
        if (step, limit) == (0.01, 1.0):
            self._reach = (bounds[0], bounds[1])
        return bounds[0], bounds[1]

    def _place_objects(self) -> None:
        """Put each object at its grasp pose, at rest."""
        cid = self._cid
        for arm, obj, c_pos, c_q in zip(
            self._arms, self._objects, self._com_in_grasp, self._obj_in_grasp_q, strict=True
        ):
            ls = pb.getLinkState(arm, self._grasp, computeForwardKinematics=1, physicsClientId=cid)
            pos, orn = pb.multiplyTransforms(ls[0], ls[1], c_pos.tolist(), c_q.tolist())
            pb.resetBasePositionAndOrientation(obj, pos, orn, physicsClientId=cid)
            pb.resetBaseVelocity(obj, [0, 0, 0], [0, 0, 0], physicsClientId=cid)

    def _read_state(self, fresh: bool = False) -> list[float]:
        """Read both arms and objects; return the state ``[p_s, v_s, p_p, v_p]`` (plain floats).

        ``fresh`` forces new Jacobians and gravity torques (after a reset).
        """
        cid, grasp, fingers, tol = self._cid, self._grasp, self._fingers, self._cache_tol
        (arm0, obj0, loc0, r0), (arm1, obj1, loc1, r1) = self._hot
        p0, p1 = (None, None) if fresh else self._cache
        c0 = _read_arm(arm0, obj0, loc0, r0, grasp, fingers, cid, tol, p0)
        c1 = _read_arm(arm1, obj1, loc1, r1, grasp, fingers, cid, tol, p1)
        self._cache = (c0, c1)
        return c0[-1] + c1[-1]

    # ------------------------------------------------------------------------------------------
    # gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``options={"offset": z}`` sets the vertical offset of both targets,
        ``"socket_offset": z_s`` that of the socket's alone (the relative start rule of
        docs/experiments.md, "Table I").

        Restores the snapshot taken at construction (no URDF is reloaded), samples the start
        perturbation from ``np_random``, solves the IK and places the objects. ``info`` has
        ``distance``, ``is_success``, ``offset`` and ``physics_blowup``.
        """
        super().reset(seed=seed)
        offset = self.offset
        if options and "offset" in options:
            o = options["offset"]
            require(is_number(o), f"offset={o!r} must be a finite number [m]")
            offset = float(o)
        offsets = [offset, offset]
        if options and options.get("socket_offset") is not None:
            o = options["socket_offset"]
            require(is_number(o), f"socket_offset={o!r} must be a finite number [m]")
            offsets[SOCKET] = float(o)
        nominal = [self._nominal_q(offsets[i])[i] for i in (SOCKET, PEG)]
        n = float(self.cfg["start_noise"])
        noise = self.np_random.uniform(-n, n, size=(2, 2))
        pb.restoreState(self._saved, physicsClientId=self._cid)
        tol_p, tol_a = float(self.cfg["ik_tolerance"]), float(self.cfg["ik_orientation_tolerance"])
        best_effort = self.cfg["start"] == "best_effort"
        start_dz = []
        for i in (SOCKET, PEG):
            q_nom, dq_dxy = nominal[i]
            seed_q = q_nom.copy()
            seed_q[:7] += dq_dxy @ noise[i]
            target = self._targets[i] + [noise[i, 0], noise[i, 1], offsets[i]]
            q, pe, ae = self._start_ik(i, seed_q, target)
            why = self._start_violation(i, q, target) if self._joint_limits or best_effort else ""
            if pe > tol_p or ae > tol_a or why:  # pragma: no cover - the corners were checked
                raise ConfigError(
                    f"offset={offset:g}: start target {target.round(3).tolist()} "
                    f"missed by {pe * 1000:.1f} mm {why}"
                )
            reached = pb.getLinkState(
                self._arms[i], self._grasp, computeForwardKinematics=1, physicsClientId=self._cid
            )[0]
            start_dz.append(float(reached[2] - self._targets[i][2]))
        self._place_objects()
        if best_effort:
            self._refuse_collisions(offset)
        state = self._read_state(fresh=True)
        self._orn0 = (self._cache[0][7], self._cache[1][7])
        self._t = 0
        self._state = state
        d = _dist(state)
        self._last_finite_distance = d
        info = {
            "distance": d,
            "is_success": d < self.success_threshold,
            "offset": offset,
            "physics_blowup": False,
            "start_dz": start_dz,
            "start_gap": [state[6] - state[0], state[7] - state[1], state[8] - state[2]],
        }
        return np.array(state, dtype=np.float32), info

    def _refuse_collisions(self, offset: float) -> None:
        """A best-effort start with the arms or objects interpenetrating is refused."""
        pb.performCollisionDetection(physicsClientId=self._cid)
        bodies = {
            "socket arm": self._arms[SOCKET],
            "peg arm": self._arms[PEG],
            "socket": self._objects[SOCKET],
            "peg": self._objects[PEG],
        }
        pairs = (
            ("socket arm", "peg arm"),
            ("socket arm", "peg"),
            ("peg arm", "socket"),
            ("socket", "peg"),
        )
        for a, b in pairs:
            hits = pb.getClosestPoints(bodies[a], bodies[b], 0.0, physicsClientId=self._cid)
            if any(h[8] < -1e-3 for h in hits):
                raise ConfigError(
                    f"offset={offset:g} m: the best-effort start puts the {a} into "
                    f"the {b} (start=exact refuses this offset)"
                )

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply forces ``[f_s, f_p]`` (each component clipped to ±force_limit) for one step."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if type(action) is np.ndarray and action.shape == (6,):
            raw = action.tolist()
        else:
            try:
                raw = np.asarray(action, dtype=np.float64).reshape(6).tolist()
            except (ValueError, TypeError):
                raise ValueError(
                    f"action must be 6 numbers [f_s, f_p] in N, got {np.shape(action)}"
                ) from None
        total = raw[0] + raw[1] + raw[2] + raw[3] + raw[4] + raw[5]
        if total - total != 0.0 and not all(map(math.isfinite, raw)):  # NaN/inf (or overflow)
            raise ValueError(f"action contains NaN or inf: {raw} (forces must be finite numbers)")
        lim = self.force_limit
        nlim = -lim
        f = [lim if x > lim else nlim if x < nlim else x for x in raw]
        cid = self._cid
        c0, c1 = self._cache
        o0, o1 = self._orn0
        w0, w1 = self._weight_up
        k_r, k_d = self._k_r, self._k_d
        _setMotors(
            c0[0],
            ARM_JOINTS,
            _TORQUE,
            physicsClientId=cid,
            forces=_arm_torques(c0, o0, f[0], f[1], f[2], w0, k_r, k_d),
        )
        _setMotors(
            c1[0],
            ARM_JOINTS,
            _TORQUE,
            physicsClientId=cid,
            forces=_arm_torques(c1, o1, f[3], f[4], f[5], w1, k_r, k_d),
        )
        _stepSimulation(cid)
        self._t += 1
        s = self._read_state()
        truncated = self._t >= self.horizon
        w_d, w_v, w_f, w_T = self._w
        force = -w_f * (
            math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
            + math.sqrt(f[3] * f[3] + f[4] * f[4] + f[5] * f[5])
        )
        bound = self._blowup
        if not (math.isfinite(sum(s)) and -bound < min(s) and max(s) < bound):
            d = self._last_finite_distance
            terms = {"distance": -w_d * d, "velocity": 0.0, "force": force, "terminal": -w_T * d}
            info = {
                "distance": d,
                "is_success": False,
                "reward_terms": terms,
                "physics_blowup": True,
            }
            obs = np.array(self._state, dtype=np.float32)
            return obs, terms["distance"] + force + terms["terminal"], True, truncated, info
        self._state = s
        d = _dist(s)
        self._last_finite_distance = d
        dist = -w_d * d
        vel = -w_v * (
            math.sqrt(s[3] * s[3] + s[4] * s[4] + s[5] * s[5])
            + math.sqrt(s[9] * s[9] + s[10] * s[10] + s[11] * s[11])
        )
        term = -w_T * d if truncated else 0.0
        terms = {"distance": dist, "velocity": vel, "force": force, "terminal": term}
        info = {
            "distance": d,
            "is_success": d < self.success_threshold,
            "reward_terms": terms,
            "physics_blowup": False,
        }
        return np.array(s, dtype=np.float32), dist + vel + force + term, False, truncated, info

    def render(self) -> np.ndarray | None:
        """An RGB image (height, width, 3) uint8 from the fixed camera (TinyRenderer, headless)."""
        if self.render_mode != "rgb_array":
            return None
        w, h = int(self.cfg["render_width"]), int(self.cfg["render_height"])
        img = pb.getCameraImage(
            w, h, self._view, self._proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=self._cid
        )[2]
        return np.asarray(img, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()

    def close(self) -> None:
        """Disconnect the physics server (idempotent)."""
        if self._cid is not None:
            with contextlib.suppress(pb.error):
                pb.disconnect(physicsClientId=self._cid)
            self._cid = None

    # ------------------------------------------------------------------------------------------
    # introspection (tests, benches, demos)
    @property
    def bodies(self) -> dict[str, int]:
        """PyBullet body ids: ``socket_arm``, ``peg_arm``, ``socket``, ``peg``, ``plane``."""
        return {
            "socket_arm": self._arms[0],
            "peg_arm": self._arms[1],
            "socket": self._objects[0],
            "peg": self._objects[1],
            "plane": self._plane,
        }

    @property
    def client(self) -> int | None:
        """The PyBullet physics client id of this environment (None once closed)."""
        return self._cid

    def grasp_reference_points(self) -> np.ndarray:
        """Reference points (2, 3) from the arms' grasp-link poses and the grasp geometry.

        An independent path to the observed points (which come from the object bodies); the two
        agree up to the compliance of the fixed constraints.
        """
        out = []
        for arm, loc in zip(self._arms, self._ref_in_grasp, strict=True):
            ls = pb.getLinkState(
                arm, self._grasp, computeForwardKinematics=1, physicsClientId=self._cid
            )
            out.append(np.array(ls[0]) + _rotate(np.array(ls[1]), loc))
        return np.array(out)

    def held_torques(self, action: Any = None) -> np.ndarray:
        """The joint torques (2, 7) that ``step(action)`` would apply now (default: zero action)."""
        raw = [0.0] * 6 if action is None else np.asarray(action, float).reshape(6).tolist()
        f = [min(max(x, -self.force_limit), self.force_limit) for x in raw]
        return np.array(
            [
                _arm_torques(
                    c,
                    o,
                    f[3 * i],
                    f[3 * i + 1],
                    f[3 * i + 2],
                    self._weight_up[i],
                    self._k_r,
                    self._k_d,
                )
                for i, (c, o) in enumerate(zip(self._cache, self._orn0, strict=True))
            ]
        )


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
    require(is_int(h) and h >= 1, f"{p}horizon={h!r} must be a positive integer")
    for key, n in _VECTORS:
        v = cfg[key]
        require(
            isinstance(v, list | tuple) and len(v) == n and all(map(is_number, v)),
            f"{p}{key}={v!r} must be a list of {n} finite numbers",
        )
    require(
        cfg["start"] in STARTS,
        f"{p}start={cfg['start']!r} is unknown (choose from: {', '.join(STARTS)})",
    )
    require(
        isinstance(cfg["joint_limits"], bool),
        f"{p}joint_limits={cfg['joint_limits']!r} must be true or false",
    )
    fo = cfg["finger_opening"]
    require(is_number(fo) and 0 <= fo <= 0.04, f"{p}finger_opening={fo!r} must be in [0, 0.04] m")
    for key in ("render_width", "render_height"):
        v = cfg[key]
        require(is_int(v) and 16 <= v <= 4096, f"{p}{key}={v!r} must be an integer in [16, 4096]")
