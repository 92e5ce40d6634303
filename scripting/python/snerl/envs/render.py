"""Fast multi-view offscreen rendering of RGB and segmentation with MuJoCo.

One GL context and one offscreen framebuffer per renderer. The framebuffer holds all views
as tiles: the bottom row of tiles the RGB views, the top row the segmentation views. The scene
is updated once per frame, every tile is drawn into its own viewport, and the whole buffer is
read back with a single ``mjr_readPixels`` (reading pixels is a GPU/CPU sync, so one read per
frame instead of one per view and per mode is most of the speed-up on llvmpipe).

Each view is drawn from an explicit pose (``cam_to_world``) and fovy by overwriting the
scene's GL camera, so any camera (a model camera, a hemisphere cell, an arbitrary pose) is
rendered exactly as its stored pose says.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

_FLAGS = mujoco.mjtRndFlag


class MultiViewRenderer:
    """Render V views of size H x W: ``render(data, poses, fovys)`` -> (rgb, seg).

    rgb: uint8 [V,H,W,3]; seg: int32 [V,H,W] MuJoCo segment ids, 0 where no geometry was hit
    (use :meth:`geom_lut` to map them to geoms). Row 0 is the top of the picture.
    """

    def __init__(self, model: mujoco.MjModel, num_views: int, height: int, width: int,
                 near: float, far: float, skybox: bool = False, max_geom: int = 2000):
        self.model, self.num_views, self.height, self.width = model, num_views, height, width
        self.near, self.far = float(near), float(far)
        # Fast settings: no multisampling, buffer sized to the tiles. These only affect
        # rendering, never physics, and must be set before the context is created.
        model.vis.quality.offsamples = 0
        model.vis.global_.offwidth = width * num_views
        model.vis.global_.offheight = height * 2
        self._gl = mujoco.GLContext(width * num_views, height * 2)
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self._option = mujoco.MjvOption()
        self._option.sitegroup[:] = 0  # marker sites (goals, end effector) are not scene content
        self._free_cam = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model, self._free_cam)
        self._base_flags = self._scene.flags.copy()
        for flag in (_FLAGS.mjRND_SHADOW, _FLAGS.mjRND_REFLECTION, _FLAGS.mjRND_FOG,
                     _FLAGS.mjRND_HAZE):
            self._base_flags[flag] = 0
        self._base_flags[_FLAGS.mjRND_SKYBOX] = 1 if skybox else 0
        self._headlight = bool(model.vis.headlight.active)
        self._buffer = np.empty((height * 2, width * num_views, 3), dtype=np.uint8)

    def render(self, data: mujoco.MjData, poses: np.ndarray, fovys) -> tuple[np.ndarray, np.ndarray]:
        """poses: [V,4,4] cam_to_world; fovys: [V] degrees. Returns (rgb [V,H,W,3], seg [V,H,W])."""
        self._gl.make_current()
        # Several renderers (environments) may share the thread: re-bind our framebuffer.
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        mujoco.mjv_updateScene(self.model, data, self._option, None, self._free_cam,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        for v in range(self.num_views):
            self._set_camera(poses[v], float(fovys[v]))
            self._draw(v, segment=False)
            self._draw(v, segment=True)
        mujoco.mjr_readPixels(self._buffer, None, self._full_rect(), self._ctx)
        return self._split(self._buffer[::-1])

    def geom_lut(self) -> tuple[np.ndarray, np.ndarray]:
        """(objtype, objid) [ngeom+1] of each segment id of the last frame; id 0 = nothing."""
        n = self._scene.ngeom
        objtype = np.full(n + 1, -1, dtype=np.int32)
        objid = np.full(n + 1, -1, dtype=np.int32)
        for g in self._scene.geoms[:n]:
            if g.segid >= 0:
                objtype[g.segid + 1], objid[g.segid + 1] = g.objtype, g.objid
        return objtype, objid

    def close(self) -> None:
        # GL object names are per context: free ours with our context current, or we would
        # delete another renderer's framebuffer that happens to use the same names.
        if self._gl is not None:
            self._gl.make_current()
        if self._ctx is not None:
            self._ctx.free()
            self._ctx = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: GL may already be gone
            pass

    # -- internals -------------------------------------------------------------------------

    def _set_camera(self, pose: np.ndarray, fovy: float) -> None:
        top = self.near * math.tan(math.radians(fovy) / 2.0)
        for cam in (self._scene.camera[0], self._scene.camera[1]):
            cam.pos[:] = pose[:3, 3]
            cam.forward[:] = -pose[:3, 2]
            cam.up[:] = pose[:3, 1]
            cam.frustum_center = 0.0
            cam.frustum_width = top * self.width / self.height
            cam.frustum_bottom, cam.frustum_top = -top, top
            cam.frustum_near, cam.frustum_far = self.near, self.far
            cam.orthographic = 0
        if self._headlight:
            # MuJoCo places the headlight at the camera given to mjv_updateScene; move it to
            # this view's camera so shading matches a native render of the same pose.
            light = self._scene.lights[0]
            light.pos[:] = pose[:3, 3]
            light.dir[:] = -pose[:3, 2]

    def _draw(self, view: int, segment: bool) -> None:
        flags = self._scene.flags
        flags[:] = self._base_flags
        flags[_FLAGS.mjRND_SEGMENT] = int(segment)
        flags[_FLAGS.mjRND_IDCOLOR] = int(segment)
        rect = mujoco.MjrRect(view * self.width, self.height if segment else 0,
                              self.width, self.height)
        mujoco.mjr_render(rect, self._scene, self._ctx)

    def _full_rect(self) -> mujoco.MjrRect:
        return mujoco.MjrRect(0, 0, self.width * self.num_views, self.height * 2)

    def _split(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, w, v = self.height, self.width, self.num_views
        # After the vertical flip the segmentation row is on top, the RGB row below.
        seg_rgb = image[:h].reshape(h, v, w, 3).transpose(1, 0, 2, 3).astype(np.int32)
        seg = seg_rgb[..., 0] | (seg_rgb[..., 1] << 8) | (seg_rgb[..., 2] << 16)
        rgb = np.ascontiguousarray(image[h:].reshape(h, v, w, 3).transpose(1, 0, 2, 3))
        return rgb, seg
