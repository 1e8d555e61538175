"""What the dual-arm environment looks like: a fixed camera, frames from PyBullet's TinyRenderer
(headless). Size and view: ``render_*`` and ``camera_*`` of ``conf/env/dual_arm.yaml``.

:class:`Camera` is the part of :class:`~cnfctl.envs.dual_arm.DualArmPegInHoleEnv` that renders;
it needs the env's ``_cid``, ``settings`` and ``render_mode``.
"""

from __future__ import annotations

import numpy as np

from cnfctl.envs.quiet import import_pybullet_quietly
from cnfctl.schema.env import EnvSettings

pb = import_pybullet_quietly()  # without its build-time banner on stderr


class Camera:
    """View and projection of the rendered frames, and :meth:`render`."""

    _cid: int | None
    settings: EnvSettings
    render_mode: str | None

    def _set_camera(self) -> None:
        """View and projection of the rendered frames."""
        cid, st = self._cid, self.settings
        w, hgt = int(st.render_width), int(st.render_height)
        self._view = pb.computeViewMatrixFromYawPitchRoll(
            st.camera_target,
            float(st.camera_distance),
            float(st.camera_yaw),
            float(st.camera_pitch),
            0.0,
            2,
            physicsClientId=cid,
        )
        self._proj = pb.computeProjectionMatrixFOV(50.0, w / hgt, 0.05, 5.0, physicsClientId=cid)

    def render(self) -> np.ndarray | None:
        """An RGB image (height, width, 3) uint8 from the fixed camera (TinyRenderer, headless)."""
        if self.render_mode != "rgb_array":
            return None
        w, h = int(self.settings.render_width), int(self.settings.render_height)
        img = pb.getCameraImage(
            w, h, self._view, self._proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=self._cid
        )[2]
        return np.asarray(img, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
