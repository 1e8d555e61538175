"""Where an episode of the dual-arm environment starts: the grasp-frame targets, their
perturbation, and the joint positions that reach them (docs/environment.md, "Start positions").

Grasp-frame targets plus ``U(-start_noise, start_noise)`` in x and y (from the environment's
``np_random``), plus ``offset`` in z on both; joints by inverse kinematics (damped least squares
on the exact Jacobian, deterministically seeded). Every new offset is checked once: all four
corners of the perturbation square must be reached within ``ik_tolerance`` and keep the arms and
objects above the floor; otherwise a :class:`~cnfctl.errors.ConfigError` names the offset and the
reachable range (:meth:`Starts.reachable_offsets`). With ``start=best_effort`` a target out of
reach is replaced by where the orientation-first IK lands (refused if the arms or objects then
interpenetrate); ``joint_limits=true`` rejects starts beyond the URDF limits like unreachable ones.

:class:`Starts` is the part of :class:`~cnfctl.envs.dual_arm.DualArmPegInHoleEnv` that solves
them; it needs the scene (:class:`~cnfctl.envs.scene.Scene`) and the env's ``settings``.
"""

from __future__ import annotations

import math

import numpy as np

from cnfctl.envs.geometry import quat_mul, rotate
from cnfctl.envs.quiet import import_pybullet_quietly
from cnfctl.envs.scene import PEG, SOCKET
from cnfctl.envs.torque_law import ZERO9
from cnfctl.errors import ConfigError
from cnfctl.schema.env import EnvSettings

pb = import_pybullet_quietly()  # without its build-time banner on stderr

#: iteration budget of the start IK (damped least squares; a few steps from a nearby seed)
_IK_ITERATIONS = 60
#: best-effort starts: iterations, orientation weight (rad counted 10x a metre), damping, step cap
_BEST_EFFORT_IK = (300, 10.0, 1e-4, 0.1)
#: lowest allowed point of arms (links above the base) and objects at the start [m]
_FLOOR_CLEARANCE = 0.005


class Starts:
    """The start IK, its feasibility per offset (cached) and the reachable range."""

    _cid: int | None
    settings: EnvSettings
    _nominal: dict[float, list[tuple[np.ndarray, np.ndarray]]]
    _infeasible: dict[float, str]
    _reach: tuple[float, float] | None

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
            dq = quat_mul(quat, (-orn[0], -orn[1], -orn[2], orn[3]))
            if dq[3] < 0.0:
                dq = -dq
            s = math.sqrt(dq[0] ** 2 + dq[1] ** 2 + dq[2] ** 2)
            ang_err = 2.0 * math.atan2(s, dq[3])
            e[3:] = dq[:3] * (ang_err / s) if s > 1e-12 else 2.0 * dq[:3]
            pos_err = math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
            if pos_err < 1e-6 and ang_err < 1e-5:
                break
            jt, jr = pb.calculateJacobian(
                arm, self._grasp, [0.0, 0.0, 0.0], ql, ZERO9, ZERO9, physicsClientId=cid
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
        tol_p, tol_a = self._ik_tolerances()
        if self.settings.start == "best_effort" and (pe > tol_p or ae > tol_a):
            iterations, weight, damping, cap = _BEST_EFFORT_IK
            q, pe, ae = self._ik(i, seed, target, iterations, weight, damping, cap)
            pe = ae = 0.0  # accepted wherever it lands; reset() reports where that is
        return q, pe, ae

    def _ik_tolerances(self) -> tuple[float, float]:
        """How close a start must get to its target: ``ik_tolerance`` [m] and
        ``ik_orientation_tolerance`` [rad]."""
        st = self.settings
        return float(st.ik_tolerance), float(st.ik_orientation_tolerance)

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
        obj_low = target[2] + rotate(quat, self._ref_in_grasp[i])[2]  # object bottoms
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
        n = float(self.settings.start_noise)
        tol_p, tol_a = self._ik_tolerances()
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
                ZERO9,
                ZERO9,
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

    def _start_arms(
        self,
        offsets: list[float],
        nominal: list[tuple[np.ndarray, np.ndarray]],
        noise: np.ndarray,
        offset: float,
    ) -> list[float]:
        """Put each arm at its start for its vertical offset ``offsets[i]`` (``offset``: the
        episode's, named in errors) and the perturbation ``noise`` (2, 2) by IK from the nominal
        solutions; the vertical displacement each grasp frame reached."""
        tol_p, tol_a = self._ik_tolerances()
        best_effort = self.settings.start == "best_effort"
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
        return start_dz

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
