"""Images of one world through MuJoCo's renderer (offscreen) or its viewer (`mode="human"`).

Offscreen rendering needs an OpenGL backend; on a machine without a display set `MUJOCO_GL=egl`
(Mesa's EGL, Debian packages libegl1 libgl1) or `MUJOCO_GL=osmesa` (libosmesa6, and
`PYOPENGL_PLATFORM=osmesa`) before MuJoCo is imported.
"""

from __future__ import annotations

import os
import sys
import weakref
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.mjx_scene import xyzw_to_wxyz
from sim.sensors import camera_id

if TYPE_CHECKING:
    import mujoco

RENDER_MODES = ("human", "rgb_array", "depth_array", "rgbd_tuple")


class SceneRenderer:
    """Poses the drones of one world in a CPU `MjData` and renders it; one renderer per image size."""

    def __init__(self, mj_model: mujoco.MjModel, drone_mocap_ids: np.ndarray) -> None:
        import mujoco

        self.model, self.data = mj_model, mujoco.MjData(mj_model)
        self.mocap_ids = np.asarray(drone_mocap_ids)
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._viewer: Any = None
        # Free the GL contexts when the renderer is dropped or at interpreter exit, before the
        # modules that mujoco.Renderer.__del__ needs are torn down.
        self._finalizer = weakref.finalize(self, _release, self._renderers)

    def set_poses(self, pos: np.ndarray, quat: np.ndarray) -> None:
        """Move the drones to `pos` (D, 3) [m] and `quat` (D, 4) scalar-last, then update kinematics and cameras."""
        import mujoco

        self.data.mocap_pos[self.mocap_ids] = pos
        self.data.mocap_quat[self.mocap_ids] = xyzw_to_wxyz(np.asarray(quat))
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def render(self, mode: str, width: int, height: int, camera: int | str) -> Any:  # noqa: ANN401
        """Image(s) of the current poses: (H, W, 3) uint8 RGB, (H, W) float32 depth [m], both, or None (human)."""
        if mode not in RENDER_MODES:
            raise ValueError(f"mode={mode!r} is unknown; expected one of {RENDER_MODES}")
        cam = camera_id(self.model, camera, allow_free=True)
        if mode == "human":
            self._show(cam)
            return None
        for name, v, limit in (("width", width, self.model.vis.global_.offwidth),
                               ("height", height, self.model.vis.global_.offheight)):  # fmt: skip
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 < v <= limit:
                raise ValueError(f"{name} must be an integer in [1, {limit}], got {v!r}")
        r = self._renderer(int(width), int(height))
        out = []
        if mode in ("rgb_array", "rgbd_tuple"):
            r.disable_depth_rendering()
            r.update_scene(self.data, camera=cam)
            out.append(r.render().copy())
        if mode in ("depth_array", "rgbd_tuple"):
            r.enable_depth_rendering()
            r.update_scene(self.data, camera=cam)
            out.append(r.render().copy())
            r.disable_depth_rendering()
        return tuple(out) if mode == "rgbd_tuple" else out[0]

    def _renderer(self, width: int, height: int) -> mujoco.Renderer:
        import mujoco

        key = (width, height)
        if key not in self._renderers:
            try:
                self._renderers[key] = mujoco.Renderer(self.model, height=height, width=width)
            except Exception as e:  # noqa: BLE001 - GL context errors come in many types
                raise RuntimeError(
                    f"offscreen rendering failed ({type(e).__name__}: {e}); on a headless machine set "
                    "MUJOCO_GL=egl or MUJOCO_GL=osmesa before importing mujoco"
                ) from e
        return self._renderers[key]

    def _show(self, cam: int) -> None:
        import mujoco

        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise RuntimeError("mode='human' needs a display; use mode='rgb_array' on a headless machine")
        if self._viewer is None or not self._viewer.is_running():
            import mujoco.viewer

            self._viewer = mujoco.viewer.launch_passive(self.model, self.data)
        if cam >= 0:
            self._viewer.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            self._viewer.cam.fixedcamid = cam
        self._viewer.sync()

    def close(self) -> None:
        """Free the GL contexts and close the viewer window."""
        self._finalizer()
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None


def _release(renderers: dict[tuple[int, int], Any]) -> None:
    for r in renderers.values():
        r.close()
    renderers.clear()
