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
force becomes joint torques by the torque law (:mod:`cnfctl.envs.torque_law`); torques are not
clipped.

**Reward** per step and **success** (:mod:`cnfctl.envs.reward`)::

    r = -|p_s - p_p| - 0.1 (|v_s| + |v_p|) - 1e-3 (|f_s| + |f_p|)   (last step: - 10 |p_s - p_p|)

Episodes truncate after ``horizon`` steps. ``info`` at every step: ``distance``, ``is_success``
(``distance < success_threshold``, meaningful at the last step), ``reward_terms`` (``distance``,
``velocity``, ``force``, ``terminal``), ``physics_blowup``. A non-finite (or absurd,
``> blowup_limit``) state terminates the episode with ``physics_blowup=True``, the last finite
observation and the terminal penalty of the last finite distance.

**Start** (:mod:`cnfctl.envs.starts`): grasp-frame targets, perturbed in x and y and offset in z,
reached by inverse kinematics; the scene (:mod:`cnfctl.envs.scene`) is restored from a snapshot
taken at construction (no URDF is reloaded). With the defaults the reachable offsets are
``[-0.30, +0.05]`` m. Frames: :mod:`cnfctl.envs.rendering`. Settings:
:class:`~cnfctl.schema.env.EnvSettings`.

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
import copy
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cnfctl.envs import torque_law
from cnfctl.envs.geometry import dist
from cnfctl.envs.quiet import import_pybullet_quietly
from cnfctl.envs.rendering import Camera
from cnfctl.envs.reward import blew_up, blowup_terms, is_success, reward_terms, total
from cnfctl.envs.scene import ARM_JOINTS, PEG, SOCKET, Scene
from cnfctl.envs.starts import Starts
from cnfctl.envs.torque_law import arm_torques, read_arm
from cnfctl.errors import is_number, require
from cnfctl.schema import as_dict
from cnfctl.schema.env import EnvSettings, env_settings

pb = import_pybullet_quietly()  # without its build-time banner on stderr
_stepSimulation = pb.stepSimulation  # hot path: a module global is cheaper than pb's attribute

__all__ = ["ARM_JOINTS", "PEG", "SOCKET", "DualArmPegInHoleEnv", "env_spaces"]


def env_spaces(force_limit: float) -> tuple[spaces.Box, spaces.Box]:
    """The observation space (12 unbounded floats) and the action space (6 forces within
    ``±force_limit`` [N]); also what a model is rebuilt with without an environment."""
    return (
        spaces.Box(-np.inf, np.inf, (12,), np.float32),
        spaces.Box(-force_limit, force_limit, (6,), np.float32),
    )


class DualArmPegInHoleEnv(Scene, Starts, Camera, gym.Env):
    """Two Pandas insert a peg into a socket; actions are Cartesian forces on the two objects.

    See the module docstring for observation, action, torque law, reward and start state; the
    scene, the starts and the frames are its parts :class:`~cnfctl.envs.scene.Scene`,
    :class:`~cnfctl.envs.starts.Starts` and :class:`~cnfctl.envs.rendering.Camera`.
    ``render_mode`` is ``None`` or ``"rgb_array"``. Its settings: ``settings`` (an
    :class:`~cnfctl.schema.env.EnvSettings`) or the defaults of ``conf/env/dual_arm.yaml``,
    every key of which can be overridden by keyword (unknown key or bad value ->
    :class:`~cnfctl.errors.ConfigError`), kept as ``self.settings`` (a copy).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        render_mode: str | None = None,
        settings: EnvSettings | None = None,
        **overrides: Any,
    ) -> None:
        super().__init__()
        if settings is None:
            s = env_settings(overrides)
        elif overrides:
            s = env_settings({**as_dict(settings), **overrides})
        else:  # its own copy, which later changes of the caller's settings do not reach
            s = copy.deepcopy(env_settings(settings))
        require(
            render_mode in (None, "rgb_array"),
            f"render_mode '{render_mode}' is not supported (use None or 'rgb_array')",
        )
        self.render_mode = render_mode
        self.settings = s
        self.horizon = int(s.horizon)
        self.time_step = float(s.time_step)
        self.force_limit = float(s.force_limit)
        self.offset = float(s.offset)
        self.success_threshold = float(s.success_threshold)
        self._w = (
            float(s.reward_distance),
            float(s.reward_velocity),
            float(s.reward_force),
            float(s.reward_terminal),
        )
        self._k_r, self._k_d = float(s.k_r), float(s.k_d)
        self._blowup = float(s.blowup_limit)
        self._cache_tol = float(s.kinematics_cache_tolerance)
        self.observation_space, self.action_space = env_spaces(self.force_limit)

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
            self._build_scene()
            self._set_camera()
            self._nominal_q(self.offset)  # fail early on an unreachable configured offset
        except Exception:
            self.close()
            raise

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
        n = float(self.settings.start_noise)
        noise = self.np_random.uniform(-n, n, size=(2, 2))
        pb.restoreState(self._saved, physicsClientId=self._cid)
        start_dz = self._start_arms(offsets, nominal, noise, offset)
        self._place_objects()
        if self.settings.start == "best_effort":
            self._refuse_collisions(offset)
        state = self._read_state(fresh=True)
        self._orn0 = (self._cache[0][7], self._cache[1][7])
        self._t = 0
        self._state = state
        d = dist(state)
        self._last_finite_distance = d
        info = {
            "distance": d,
            "is_success": is_success(d, self.success_threshold),
            "offset": offset,
            "physics_blowup": False,
            "start_dz": start_dz,
            "start_gap": [state[6] - state[0], state[7] - state[1], state[8] - state[2]],
        }
        return np.array(state, dtype=np.float32), info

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
        sum6 = raw[0] + raw[1] + raw[2] + raw[3] + raw[4] + raw[5]
        if sum6 - sum6 != 0.0 and not all(map(math.isfinite, raw)):  # NaN/inf (or overflow)
            raise ValueError(f"action contains NaN or inf: {raw} (forces must be finite numbers)")
        lim = self.force_limit
        nlim = -lim
        f = [lim if x > lim else nlim if x < nlim else x for x in raw]
        torque_law.apply(
            self._cache, self._orn0, f, self._weight_up, self._k_r, self._k_d, self._cid
        )
        _stepSimulation(self._cid)
        self._t += 1
        s = self._read_state()
        truncated = self._t >= self.horizon
        if blew_up(s, self._blowup):
            terms = blowup_terms(self._last_finite_distance, f, self._w)
            info = {
                "distance": self._last_finite_distance,
                "is_success": False,
                "reward_terms": terms,
                "physics_blowup": True,
            }
            return np.array(self._state, dtype=np.float32), total(terms), True, truncated, info
        self._state = s
        d = dist(s)
        self._last_finite_distance = d
        terms = reward_terms(s, f, truncated, self._w)
        info = {
            "distance": d,
            "is_success": is_success(d, self.success_threshold),
            "reward_terms": terms,
            "physics_blowup": False,
        }
        return np.array(s, dtype=np.float32), total(terms), False, truncated, info

    def close(self) -> None:
        """Disconnect the physics server (idempotent)."""
        if self._cid is not None:
            with contextlib.suppress(pb.error):
                pb.disconnect(physicsClientId=self._cid)
            self._cid = None

    def _read_state(self, fresh: bool = False) -> list[float]:
        """Read both arms and objects; return the state ``[p_s, v_s, p_p, v_p]`` (plain floats).

        ``fresh`` forces new Jacobians and gravity torques (after a reset).
        """
        cid, grasp, fingers, tol = self._cid, self._grasp, self._fingers, self._cache_tol
        (arm0, obj0, loc0, r0), (arm1, obj1, loc1, r1) = self._hot
        p0, p1 = (None, None) if fresh else self._cache
        c0 = read_arm(arm0, obj0, loc0, r0, grasp, fingers, cid, tol, p0)
        c1 = read_arm(arm1, obj1, loc1, r1, grasp, fingers, cid, tol, p1)
        self._cache = (c0, c1)
        return c0[-1] + c1[-1]

    # ------------------------------------------------------------------------------------------
    # introspection (tests, benches, demos)
    @property
    def client(self) -> int | None:
        """The PyBullet physics client id of this environment (None once closed)."""
        return self._cid

    def held_torques(self, action: Any = None) -> np.ndarray:
        """The joint torques (2, 7) that ``step(action)`` would apply now (default: zero action)."""
        raw = [0.0] * 6 if action is None else np.asarray(action, float).reshape(6).tolist()
        f = [min(max(x, -self.force_limit), self.force_limit) for x in raw]
        return np.array(
            [
                arm_torques(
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
