"""The dual-arm scene: the plane, two Franka Pandas, the peg and the socket, and the grasps that
hold them (docs/environment.md, "Bodies and frames"; every number: ``conf/env/dual_arm.yaml``).

The "left" arm (base (0, 0.8, 0)) holds the **socket**, the "right" arm (base (0, 0, 0)) the
**peg**. Both objects are separate rigid bodies attached to the grasp frames (link
``panda_grasptarget``) by fixed constraints; collisions between an object and its own arm are
disabled (the grasp is a constraint, not a contact). Only the 7 arm joints are torque controlled
(their default motors are disabled once); the finger joints are locked by position control at
``finger_opening``. The socket's geometry comes from its URDF (``assets/``) and is checked against
the settings.

:class:`Scene` is the part of :class:`~cnfctl.envs.dual_arm.DualArmPegInHoleEnv` that builds and
describes the scene; it needs the env's ``_cid`` (physics client), ``settings``, ``time_step``
and ``render_mode``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pybullet_data

from cnfctl.envs.geometry import rotate
from cnfctl.envs.quiet import import_pybullet_quietly
from cnfctl.envs.torque_law import ARM_JOINTS, DOF_JOINTS, FINGER_JOINTS
from cnfctl.errors import require
from cnfctl.schema.env import EnvSettings

pb = import_pybullet_quietly()  # without its build-time banner on stderr

ASSETS = Path(__file__).resolve().parent / "assets"
GRASP_LINK_NAME = "panda_grasptarget"
SOCKET, PEG = 0, 1

__all__ = ["ARM_JOINTS", "ASSETS", "DOF_JOINTS", "FINGER_JOINTS", "PEG", "SOCKET", "Scene"]


class Scene:
    """Builds the scene into the env's physics client (module doc) and answers where things are."""

    _cid: int | None
    settings: EnvSettings
    time_step: float
    render_mode: str | None

    def _build_scene(self) -> None:
        """Arms, objects, grasps, joint limits and the start pose; a snapshot to reset to."""
        cid, st = self._cid, self.settings
        pb.setTimeStep(self.time_step, physicsClientId=cid)
        pb.setGravity(0.0, 0.0, float(st.gravity), physicsClientId=cid)
        self._load_arms()
        self._load_objects()
        self._grasp_objects()
        self._set_joint_limits()
        fo = float(st.finger_opening)
        self._home = [
            np.array([*home, fo, fo], dtype=float) for home in (st.socket_home, st.peg_home)
        ]
        for arm, home in zip(self._arms, self._home, strict=True):
            self._set_joints(arm, home.tolist())
        self._place_objects()
        self._saved = pb.saveState(physicsClientId=cid)

    def _load_arms(self) -> None:
        """The plane and the two Pandas; their grasp link and start targets."""
        cid, st = self._cid, self.settings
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
                panda, base, [0, 0, 0, 1], useFixedBase=True, flags=flags, physicsClientId=cid
            )
            for base in (st.socket_base, st.peg_base)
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
        self._targets = np.array([st.socket_target, st.peg_target], dtype=float)
        self._target_quat = np.array(
            [pb.getQuaternionFromEuler(euler) for euler in (st.socket_euler, st.peg_euler)]
        )

    def _load_objects(self) -> None:
        """Peg and socket, and where their reference points sit in the grasp frames."""
        cid, st = self._cid, self.settings
        # peg: a cylinder along its local z, centre of mass at its centre
        r, h = float(st.peg_radius), float(st.peg_height)
        col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=h, physicsClientId=cid)
        vis = pb.createVisualShape(
            pb.GEOM_CYLINDER,
            radius=r,
            length=h,
            rgbaColor=[0.2, 0.45, 0.85, 1.0],
            physicsClientId=cid,
        )
        peg = pb.createMultiBody(float(st.peg_mass), col, vis, [0, 0, -1], physicsClientId=cid)
        # socket: the packaged URDF (link frame = hole bottom centre, centre of mass above it)
        path = Path(st.socket_urdf)
        path = path if path.is_absolute() else ASSETS / path
        require(path.is_file(), f"socket_urdf='{st.socket_urdf}' not found (looked at {path})")
        socket = pb.loadURDF(str(path), [0, 0, -1], physicsClientId=cid)
        self._objects = (socket, peg)
        self._check_socket(socket, path)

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
        ref_in_grasp = np.array([st.socket_grip, st.peg_grip], dtype=float)
        ref_in_grasp[PEG] += rotate(obj_q[PEG], ref_in_obj[PEG])
        com_in_grasp = ref_in_grasp - rotate(obj_q, ref_in_obj)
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
        g = -float(st.gravity)
        self._weight_up = (float(st.socket_mass) * g, float(st.peg_mass) * g)

    def _grasp_objects(self) -> None:
        """Fix each object to its hand (constraint, no self-collision), friction, torque control
        of the arm joints, fingers locked by a position servo."""
        cid, st = self._cid, self.settings
        com_in_grasp, obj_q = self._com_in_grasp, self._obj_in_grasp_q
        fr, fo = float(st.friction), float(st.finger_opening)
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
            pb.changeConstraint(cons, maxForce=float(st.constraint_force), physicsClientId=cid)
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
                forces=[float(st.finger_force)] * 2,
                physicsClientId=cid,
            )

    def _set_joint_limits(self) -> None:
        """The URDF limits of the arm joints: enforced (``joint_limits``) or widened."""
        cid, st = self._cid, self.settings
        #: URDF limits of the 7 arm joints [rad] (the same for both arms)
        self._limits = np.array(
            [pb.getJointInfo(self._arms[0], j, physicsClientId=cid)[8:10] for j in ARM_JOINTS]
        )
        self._joint_limits = bool(st.joint_limits)
        if not self._joint_limits:
            # PyBullet enforces the URDF limits of revolute joints with limit constraints; the
            # start poses need the left arm slightly beyond them (joint 7 ~3.0 > 2.967 rad),
            # which would make the start drift. Widen them so that they never act.
            for arm in self._arms:
                for j in ARM_JOINTS:
                    pb.changeDynamics(
                        arm, j, jointLowerLimit=-1e3, jointUpperLimit=1e3, physicsClientId=cid
                    )

    def _check_socket(self, socket: int, path: Path) -> None:
        """The socket geometry and mass come from its URDF; check they are what the config says."""
        cid, st = self._cid, self.settings
        shapes = pb.getCollisionShapeData(socket, -1, physicsClientId=cid)
        boxes = [s for s in shapes if s[2] == pb.GEOM_BOX]
        mass = pb.getDynamicsInfo(socket, -1, physicsClientId=cid)[0]
        want = sorted(float(x) for x in st.socket_box)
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
            ok = abs(2 * s_max - float(st.socket_hole)) < 1e-6
        require(
            ok and abs(mass - float(st.socket_mass)) < 1e-9,
            f"socket_hole/socket_box/socket_mass ({st.socket_hole}, {st.socket_box}, "
            f"{st.socket_mass}) do not match {path.name}: the socket geometry comes from its "
            "URDF (pass socket_urdf=<file> together with matching values)",
        )

    def _set_joints(self, arm: int, q: list[float]) -> None:
        pb.resetJointStatesMultiDof(
            arm, DOF_JOINTS, [[x] for x in q], [[0.0]] * 9, physicsClientId=self._cid
        )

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
            out.append(np.array(ls[0]) + rotate(np.array(ls[1]), loc))
        return np.array(out)
