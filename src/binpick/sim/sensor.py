"""The simulated wrist depth camera: exact depth rendering plus a documented noise model.

Rendering
---------
:class:`SimDepthSensor` renders the MuJoCo scene from any camera pose ``T_world_cam`` (OpenCV
axes: z forward, x right, y down). Two backends, chosen by ``SensorConfig.backend``:

* ``egl`` (default): MuJoCo's OpenGL renderer on one reused offscreen EGL context (Mesa
  software rendering here; ``GLContext`` + ``MjrContext`` + ``mjr_render`` + ``mjr_readPixels``,
  reversed-Z float depth). After ``mjv_updateScene`` the OpenGL camera (position, forward, up,
  frustum) is overwritten so that the projection is exactly the pinhole ``K`` (the centre of
  pixel ``(u, v)`` sees the ray ``K^-1 [u, v, 1]``). MuJoCo 4 takes ``frustum_width`` as the half-width
  of the near plane when it is non-zero (else it matches the aspect ratio), so ``fx != fy`` and
  an off-centre principal point are exact too (checked against the ray cast to < 0.01 mm).
* ``raycast``: GL-free ``mujoco.mj_multiRay``, one ray per pixel through ``K``. About 5-6x
  slower (``benchmarks/sensor.py``: 53-61 ms vs 9-11 ms for 640x480 on one core); a cross-check
  and a fallback where no EGL is available. Open3D's ``RaycastingScene`` would be as fast as EGL
  but needs every geom (boxes, cylinders, meshes) re-tessellated and re-posed per capture.

Depth is metres along the optical axis (not along the ray); ``0`` = nothing hit or out of
``[min_range, max_range]``.

Noise model (:func:`add_depth_noise`)
-------------------------------------
PrimeSense structured-light sensors (Kinect v1, Xtion PRO) triangulate depth from the disparity
between an IR camera and an IR projector about 7.5 cm apart. The model, in order:

1. **Lateral noise at depth edges** (Nguyen, Izadi & Lovell 2012): within 2 px of a depth edge
   each pixel reads the clean depth at a position displaced by Gaussian noise of ``sigma_L =
   lateral_sigma_px + lateral_sigma_angle * theta / (pi/2 - theta)`` pixels (nearest sample, so
   no flying pixels; ``theta`` = angle between the pixel's ray and the surface normal): edges
   become ragged. Away from edges a sub-pixel shift changes depth by a fraction of the axial
   noise, which Nguyen et al. measured on planes, so it is left to step 2 (and saves time).
2. **Axial noise** (Nguyen et al. 2012): Gaussian with ``sigma_z = axial_sigma0 +
   axial_sigma_quad * (z - axial_z0)^2 + axial_sigma_angle / sqrt(z) * theta^2 / (pi/2 -
   theta)^2``. With ``axial_sigma0 = axial_z0 = 0`` this is the pure ``z^2`` law that follows
   from triangulation (Khoshelham & Elberink 2012, ``sigma_z ~ z^2 sigma_d / (f b)``).
3. **Invalid pixels** (0): grazing incidence (``theta > max_incidence_deg``); depth
   discontinuities (a 4-neighbour differs by more than ``edge_jump_rel * z`` in the clean or the
   laterally jittered image, optionally dilated);
   the projector's shadow (surface points the projector cannot see because a nearer surface on
   its side blocks them, computed exactly from the baseline along each image row); random
   dropout of ``dropout`` of the pixels; out of range.
4. **Quantisation** (Khoshelham & Elberink 2012): disparity ``d = fx * baseline / z`` is
   rounded to steps of ``disparity_step`` (1/8 px), so the depth step grows as
   ``z^2 * disparity_step / (fx * baseline)`` (1.0 mm at 0.6 m, 7 cm at 5 m); or 1 mm rounding.

All randomness comes from the explicit ``numpy.random.Generator``: the same seed gives the same
bytes. The clean render is deterministic.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
from numpy.typing import NDArray

from binpick.config import Config, SensorConfig
from binpick.errors import DepthError, SimulationError
from binpick.geometry import Intrinsics, look_at
from binpick.types import DepthFrame

FloatArray = NDArray[np.float64]

_LATERAL_REACH_PX = 2  # lateral jitter is applied within this many pixels of a depth edge


def sensor_intrinsics(sc: SensorConfig) -> Intrinsics:
    """The pinhole model of the configured sensor (``Intrinsics.from_fov``: principal point at the
    image centre ``((W - 1) / 2, (H - 1) / 2)``, pixel centres at integer coordinates)."""
    return Intrinsics.from_fov(sc.width, sc.height, sc.fov_x_deg, sc.fov_y_deg)


def default_sensor_pose(cfg: Config) -> FloatArray:
    """``T_world_cam (4, 4)`` of the default view: ``look_at(default_eye, default_target)``; with
    ``sensor.mount = "fixed"`` the first fixed camera."""
    if cfg.sensor.mount == "fixed":
        from binpick.robot.description import fixed_cameras

        T: FloatArray = fixed_cameras(cfg)[0]
        return T
    return look_at(np.array(cfg.sensor.default_eye), np.array(cfg.sensor.default_target))


def _check_pose(T_in: NDArray[np.floating]) -> FloatArray:
    T: FloatArray = np.asarray(T_in, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise DepthError(f"T_world_cam must be a finite (4, 4) pose (got shape {T.shape})")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise DepthError("T_world_cam's rotation is not orthonormal and right-handed")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise DepthError(f"T_world_cam's last row must be [0, 0, 0, 1] (got {T[3]})")
    return T


def pixel_rays(intr: Intrinsics) -> NDArray[np.float64]:
    """``(H, W, 3)`` camera-frame rays ``[(u - cx) / fx, (v - cy) / fy, 1]`` (z = 1)."""
    u = (np.arange(intr.width) - intr.cx) / intr.fx
    v = (np.arange(intr.height) - intr.cy) / intr.fy
    rays = np.empty((intr.height, intr.width, 3))
    rays[..., 0] = u[None, :]
    rays[..., 1] = v[:, None]
    rays[..., 2] = 1.0
    return rays


def incidence_angle(depth: NDArray[np.floating], intr: Intrinsics) -> NDArray[np.float32]:
    """``(H, W) float32`` angle (rad) between each pixel's ray and the surface normal.

    With ``P(u, v) = z (a, b, 1)``, ``a = (u - cx) / fx``, ``b = (v - cy) / fy``, the normal
    ``P_u x P_v`` is parallel to ``n = (-fx z_u, -fy z_v, z + a fx z_u + b fy z_v)`` and
    ``n . (a, b, 1) = z``, so ``cos(theta) = z / (|n| |(a, b, 1)|)``. Derivatives are central
    differences; the image border copies its inner neighbour. At and next to invalid (0) pixels the
    angle is meaningless (often 90 deg); those pixels are depth edges, invalid anyway.
    """
    z = np.asarray(depth, dtype=np.float32)
    H, W = z.shape
    a = ((np.arange(W, dtype=np.float32) - np.float32(intr.cx)) / np.float32(intr.fx))[None, 1:-1]
    b = ((np.arange(H, dtype=np.float32) - np.float32(intr.cy)) / np.float32(intr.fy))[1:-1, None]
    zc = z[1:-1, 1:-1]
    gu = z[1:-1, 2:] - z[1:-1, :-2]
    gu *= np.float32(intr.fx / 2.0)
    gv = z[2:, 1:-1] - z[:-2, 1:-1]
    gv *= np.float32(intr.fy / 2.0)
    nz = a * gu
    nz += b * gv
    nz += zc
    n2 = np.square(gu, out=gu)
    n2 += np.square(gv, out=gv)
    n2 += np.square(nz, out=nz)
    n2 *= a * a + b * b + np.float32(1.0)
    n2 += np.float32(1e-30)  # 0 / tiny = 0 (90 deg) at invalid pixels instead of NaN
    c = np.sqrt(n2, out=n2)
    np.divide(zc, c, out=c)
    np.minimum(c, np.float32(1.0), out=c)
    theta = np.empty((H, W), dtype=np.float32)
    np.arccos(c, out=theta[1:-1, 1:-1])
    # the image border takes its inner neighbour's angle
    theta[0, :], theta[-1, :] = theta[1, :], theta[-2, :]
    theta[:, 0], theta[:, -1] = theta[:, 1], theta[:, -2]
    return theta


def depth_edges(depth: NDArray[np.floating], rel: float) -> NDArray[np.bool_]:
    """``(H, W)`` mask of pixels whose depth differs from a 4-neighbour by more than ``rel * z``.

    A jump to an invalid (0) neighbour counts as an edge too. Both sides of a jump are marked.
    """
    z = np.asarray(depth, dtype=np.float32)
    edge = np.zeros(z.shape, dtype=bool)
    for a, b, sa, sb in (
        (z[:, 1:], z[:, :-1], (slice(None), slice(1, None)), (slice(None), slice(None, -1))),
        (z[1:, :], z[:-1, :], (slice(1, None), slice(None)), (slice(None, -1), slice(None))),
    ):
        jump = np.abs(a - b) > rel * np.maximum(a, b)
        edge[sa] |= jump
        edge[sb] |= jump
    return edge


def _dilate(mask: NDArray[np.bool_], r: int) -> NDArray[np.bool_]:
    out = mask.copy()
    for _ in range(r):
        m = out.copy()
        m[1:, :] |= out[:-1, :]
        m[:-1, :] |= out[1:, :]
        m[:, 1:] |= out[:, :-1]
        m[:, :-1] |= out[:, 1:]
        out = m
    return out


def projector_shadow(depth: NDArray[np.floating], fx: float, baseline: float) -> NDArray[np.bool_]:
    """``(H, W)`` mask of pixels the IR projector (at ``+baseline`` along camera x) cannot see.

    In the rectified projector-camera pair a surface point at camera column ``u`` and depth ``z``
    appears at projector column ``u - d`` with disparity ``d = fx * baseline / z``. Along one
    image row, the point is hidden from the projector when some pixel to its right maps to the
    same or a smaller projector column (necessarily a nearer surface): a reverse running minimum.
    """
    z = np.asarray(depth, dtype=np.float32)
    H, W = z.shape
    # work on reversed columns (j = W - 1 - u) so the running minimum walks memory in order
    with np.errstate(divide="ignore"):
        d = np.divide(np.float32(fx * baseline), z[:, ::-1])
    d[z[:, ::-1] <= 0] = 0.0  # nothing there: occludes nothing
    up_rev = np.subtract(np.arange(W - 1, -1, -1, dtype=np.float32)[None, :], d, out=d)
    running_min = np.minimum.accumulate(up_rev, axis=1)  # min over columns u' >= u
    hidden = np.zeros((H, W), dtype=bool)
    # u = W - 1 - j is hidden when up(u) >= min over u' > u, i.e. running_min[:, j - 1]
    np.greater_equal(up_rev[:, 1:], running_min[:, :-1] - np.float32(1e-4), out=hidden[:, ::-1][:, 1:])
    hidden &= z > 0
    return hidden


def axial_sigma(z: NDArray[np.floating], grazing_ratio: NDArray[np.floating] | float,
                sc: SensorConfig) -> NDArray[np.float32]:
    """Axial noise sigma (m) at depth ``z`` (m) and ``grazing_ratio = theta / (pi/2 - theta)``:
    ``axial_sigma0 + axial_sigma_quad (z - axial_z0)^2 + axial_sigma_angle / sqrt(z) ratio^2``
    (Nguyen, Izadi & Lovell 2012)."""
    z = np.asarray(z, dtype=np.float32)
    g = np.asarray(grazing_ratio, dtype=np.float32)
    sigma = z - np.float32(sc.axial_z0)
    sigma *= sigma
    sigma *= np.float32(sc.axial_sigma_quad)
    sigma += np.float32(sc.axial_sigma0)
    angle = np.square(g) * np.float32(sc.axial_sigma_angle)
    angle /= np.sqrt(z)
    sigma += angle
    return sigma


def add_depth_noise(depth: NDArray[np.floating], intr: Intrinsics, sc: SensorConfig,
                    rng: np.random.Generator) -> NDArray[np.float32]:
    """The noise model (module docstring) applied to a clean depth image.

    depth: ``(H, W)`` metres along the optical axis, 0 = nothing; not modified.
    Returns a new ``(H, W) float32`` image, metres, 0 = invalid.
    The draws from ``rng`` have a fixed order and size, so the same seed gives the same bytes.
    """
    clean = np.asarray(depth, dtype=np.float32)
    H, W = clean.shape
    if (H, W) != (intr.height, intr.width):
        raise DepthError(f"depth is {W}x{H} but the intrinsics are {intr.width}x{intr.height}")
    theta = incidence_angle(clean, intr)
    half_pi = np.float32(np.pi / 2)
    # theta / (pi/2 - theta), capped at its value at max_incidence_deg (beyond it pixels are
    # invalid; the cap keeps the garbage angles next to invalid pixels harmless)
    t_max = np.radians(sc.max_incidence_deg)
    cap = np.float32(t_max / max(np.pi / 2 - t_max, 1e-3))
    grazing_ratio = np.minimum(theta / np.maximum(half_pi - theta, np.float32(1e-3)), cap)

    # 1. lateral noise: near depth edges, read the clean image at a jittered pixel (nearest
    # sample). On smooth surfaces a sub-pixel shift only changes depth by a fraction of the
    # axial noise, which Nguyen et al. measured on planes (so it is part of sigma_z there).
    clean_edges = depth_edges(clean, sc.edge_jump_rel)
    rr, cc = np.nonzero(_dilate(clean_edges, _LATERAL_REACH_PX))
    z = clean.copy()
    if rr.size and sc.lateral_sigma_px + sc.lateral_sigma_angle > 0:
        sigma_l = np.float32(sc.lateral_sigma_angle) * grazing_ratio[rr, cc]
        sigma_l += np.float32(sc.lateral_sigma_px)
        jitter = rng.standard_normal((2, rr.size), dtype=np.float32)
        jitter *= sigma_l
        np.rint(jitter, out=jitter)
        r2 = rr + jitter[0].astype(np.intp)
        c2 = cc + jitter[1].astype(np.intp)
        np.clip(r2, 0, H - 1, out=r2)
        np.clip(c2, 0, W - 1, out=c2)
        z[rr, cc] = clean[r2, c2]
    # depth edges as the sensor sees them: ragged after the lateral jitter (before axial noise,
    # which would otherwise fire the edge test on flat surfaces)
    edges = clean_edges | depth_edges(z, sc.edge_jump_rel)

    # 2. axial noise (z is our own array from here on: in-place updates)
    np.maximum(z, np.float32(0.05), out=z)  # keeps 1/z and sqrt(z) finite; such pixels are invalid
    noise = rng.standard_normal((H, W), dtype=np.float32)
    noise *= axial_sigma(z, grazing_ratio, sc)
    z += noise

    # 3. invalid pixels
    invalid = clean <= 0
    invalid |= theta > np.float32(np.radians(sc.max_incidence_deg))
    invalid |= _dilate(edges, sc.edge_dilate_px) if sc.edge_dilate_px else edges
    if sc.shadows:
        invalid |= projector_shadow(clean, intr.fx, sc.baseline)
    invalid |= rng.random((H, W), dtype=np.float32) < np.float32(sc.dropout)

    # 4. quantisation
    np.maximum(z, np.float32(0.05), out=z)
    if sc.quantisation == "disparity":
        k = np.float32(intr.fx * sc.baseline / sc.disparity_step)  # disparity in steps = k / z
        steps = np.divide(k, z, out=noise)
        np.rint(steps, out=steps)
        np.maximum(steps, np.float32(1.0), out=steps)
        z = np.divide(k, steps, out=z)
    elif sc.quantisation == "mm":
        z *= np.float32(1000.0)
        np.rint(z, out=z)
        z /= np.float32(1000.0)

    invalid |= z < np.float32(sc.min_range)
    invalid |= z > np.float32(sc.max_range)
    z[invalid] = 0.0
    return z


class _GLView:
    """One offscreen EGL context with a MuJoCo scene, reused for every render (public MuJoCo API:
    ``GLContext``, ``MjvScene``, ``MjrContext``, ``mjr_render``, ``mjr_readPixels``)."""

    _SCENE_FLAGS_OFF = ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_FOG", "mjRND_HAZE")

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        _ensure_egl()
        from mujoco.rendering.classic import gl_context

        self.ctx = None
        self.con = None
        # The offscreen buffer is sized and allocated from model.vis when the MjrContext is made:
        # at least the image size, and no multisampling (4x MSAA made a 640x480 render 3x slower
        # in Mesa's software rasteriser here, for identical depth). The model is restored after.
        vis, quality = model.vis.global_, model.vis.quality
        saved = (int(vis.offwidth), int(vis.offheight), int(quality.offsamples))
        vis.offwidth, vis.offheight = max(saved[0], width), max(saved[1], height)
        quality.offsamples = 0
        try:
            self.ctx = gl_context.GLContext(width, height)
            self.ctx.make_current()
            self.scene = mujoco.MjvScene(model, maxgeom=10000)
            self.con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        except Exception as exc:  # GL errors come in many types
            self.free()
            raise SimulationError(
                f"cannot create the MuJoCo EGL renderer ({exc}); install libegl1 and "
                "libgl1-mesa-dri, set MUJOCO_GL=egl before importing mujoco, or use "
                "sensor.backend = 'raycast'") from None
        finally:
            vis.offwidth, vis.offheight, quality.offsamples = saved
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self.con)
        self.con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self.depth_buf = np.empty((height, width), dtype=np.float32)
        self.rgb_buf = np.empty((height, width, 3), dtype=np.uint8)
        self.model = model

    def update(self, data: mujoco.MjData, opt: mujoco.MjvOption, cam: mujoco.MjvCamera) -> None:
        mujoco.mjv_updateScene(self.model, data, opt, None, cam, mujoco.mjtCatBit.mjCAT_ALL.value, self.scene)

    def depth(self) -> NDArray[np.float32]:
        """Render and read back depth along the optical axis ``(H, W) float32`` (top row first)."""
        flags = self.scene.flags
        for name in self._SCENE_FLAGS_OFF:
            flags[getattr(mujoco.mjtRndFlag, name)] = 0
        # flat colours, no lighting: faster, and depth does not depend on it
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        self._make_current()
        mujoco.mjr_render(self.rect, self.scene, self.con)
        mujoco.mjr_readPixels(None, self.depth_buf, self.rect, self.con)
        cam = self.scene.camera[0]
        n, f = float(cam.frustum_near), float(cam.frustum_far)
        # reversed-Z perspective (mjDEPTH_ZEROFAR): window depth w = 0 at far, 1 at near;
        # eye depth z = d / (w + c). w ~ n / z >> c here, so float32 loses nothing.
        c = 0.5 * (f + n) / (f - n) - 0.5
        d = f * n / (f - n)
        with np.errstate(divide="ignore"):
            z = np.float32(d) / (self.depth_buf[::-1] + np.float32(c))
        z[self.depth_buf[::-1] <= 0] = 0.0
        return z

    def color(self) -> NDArray[np.uint8]:
        flags = self.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 0
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 1
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 1
        self._make_current()
        mujoco.mjr_render(self.rect, self.scene, self.con)
        mujoco.mjr_readPixels(self.rgb_buf, None, self.rect, self.con)
        return self.rgb_buf[::-1].copy()

    def _make_current(self) -> None:
        if self.ctx is None:
            raise SimulationError("the sensor's GL context was closed")
        self.ctx.make_current()

    def free(self) -> None:
        if self.ctx is not None:
            self.ctx.make_current()
            if self.con is not None:
                self.con.free()
            self.ctx.free()
        self.ctx = None
        self.con = None


class SimDepthSensor:
    """A simulated Xtion PRO-like depth camera on a MuJoCo model (implements ``faces.Sensor``).

    model, data: the cell's MuJoCo model and state; the sensor reads ``data`` at each capture
    (call ``mj_forward`` or step first) and never changes it.
    cfg: the config (uses ``cfg.sensor``). rng: source of all noise draws.
    The GL context is created at the first render and reused; call :meth:`close` when done
    (or use the sensor as a context manager).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, cfg: Config,
                 rng: np.random.Generator) -> None:
        self.model = model
        self.data = data
        self.cfg = cfg
        self.rng = rng
        self.intrinsics = sensor_intrinsics(cfg.sensor)
        self.K = self.intrinsics.K
        self._gl: _GLView | None = None
        self._ray_dirs: FloatArray | None = None
        self._ray_norm: FloatArray | None = None
        self._opt = mujoco.MjvOption()
        self._opt.sitegroup[:] = 0  # sites are markers, not surfaces
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE

    # -- rendering ---------------------------------------------------------------------------

    def open(self) -> SimDepthSensor:
        """Create the GL context now (else at the first EGL render); returns ``self``."""
        if self.cfg.sensor.backend == "egl":
            self._get_gl()
        return self

    def _get_gl(self) -> _GLView:
        if self._gl is None:
            self._gl = _GLView(self.model, self.intrinsics.width, self.intrinsics.height)
        return self._gl

    def _set_gl_camera(self, gl: _GLView, T: FloatArray) -> None:
        """Overwrite the OpenGL camera so that its projection is exactly ``K`` at pose ``T``."""
        intr = self.intrinsics
        W, H = intr.width, intr.height
        R, t = T[:3, :3], T[:3, 3]
        for cam in gl.scene.camera:
            n = float(cam.frustum_near)
            cam.pos[:] = t
            cam.forward[:] = R[:, 2]
            cam.up[:] = -R[:, 1]
            # window x of pixel u's centre is u + 0.5; window y (from the bottom) of row v is H - v - 0.5
            cam.frustum_center = n / intr.fx * (intr.cx + 0.5 - W / 2.0)
            cam.frustum_width = n * W / (2.0 * intr.fx)  # MuJoCo 4: half-width when non-zero
            mid = n / intr.fy * (H / 2.0 - 0.5 - intr.cy)
            half = n * H / (2.0 * intr.fy)
            cam.frustum_bottom = mid - half
            cam.frustum_top = mid + half
            cam.orthographic = 0

    def _render_egl(self, T: FloatArray) -> NDArray[np.float32]:
        gl = self._get_gl()
        gl.update(self.data, self._opt, self._cam)
        self._set_gl_camera(gl, T)
        return gl.depth()

    def _render_raycast(self, T: FloatArray) -> NDArray[np.float32]:
        intr = self.intrinsics
        if self._ray_dirs is None or self._ray_norm is None:
            rays = pixel_rays(intr).reshape(-1, 3)
            self._ray_norm = np.linalg.norm(rays, axis=1)
            self._ray_dirs = rays / self._ray_norm[:, None]
        dirs = np.ascontiguousarray(self._ray_dirs @ T[:3, :3].T)
        n = dirs.shape[0]
        geomid = np.empty(n, dtype=np.int32)
        dist = np.empty(n, dtype=np.float64)
        groups = np.asarray(self._opt.geomgroup, dtype=np.uint8)
        mujoco.mj_multiRay(self.model, self.data, np.ascontiguousarray(T[:3, 3]), dirs.ravel(), groups, 1,
                           -1, geomid, dist, None, n, float(self.cfg.sensor.max_range) * 2.0)
        z = np.where(geomid >= 0, dist / self._ray_norm, 0.0)
        return z.reshape(intr.height, intr.width).astype(np.float32)

    def render_clean(self, T_world_cam: NDArray[np.floating]) -> NDArray[np.float32]:
        """Noise-free depth ``(H, W) float32``: metres along the optical axis, 0 = nothing hit or
        out of ``[min_range, max_range]``; camera at ``T_world_cam (4, 4)`` (OpenCV axes)."""
        T = _check_pose(T_world_cam)
        if self.cfg.sensor.backend == "egl":
            z = self._render_egl(T)
        else:
            z = self._render_raycast(T)
        sc = self.cfg.sensor
        z[~((z >= sc.min_range) & (z <= sc.max_range))] = 0.0  # also clears NaN
        return z

    def capture(self, T_world_cam: NDArray[np.floating]) -> DepthFrame:
        """One depth frame from ``T_world_cam (4, 4)``: clean render, then the noise model
        (when ``sensor.noise``). ``depth (H, W) float32`` metres, 0 = invalid."""
        T = _check_pose(T_world_cam)
        z = self.render_clean(T)
        if self.cfg.sensor.noise:
            z = add_depth_noise(z, self.intrinsics, self.cfg.sensor, self.rng)
        return DepthFrame(depth=z, K=self.K.copy(), T_world_cam=T.copy())

    def render_color(self, T_world_cam: NDArray[np.floating] | None = None, *,
                     lookat: tuple[float, float, float] = (0.0, 0.0, 0.0), distance: float = 0.8,
                     azimuth: float = 135.0, elevation: float = -45.0) -> NDArray[np.uint8]:
        """An RGB picture ``(H, W, 3) uint8`` for people (needs EGL whatever the backend).

        From ``T_world_cam`` with the sensor's ``K`` when given, else from a free orbit camera
        (``lookat`` world m, ``distance`` m, ``azimuth``/``elevation`` deg).
        """
        gl = self._get_gl()
        if T_world_cam is not None:
            T = _check_pose(T_world_cam)
            gl.update(self.data, self._opt, self._cam)
            self._set_gl_camera(gl, T)
        else:
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.lookat[:] = lookat
            cam.distance = distance
            cam.azimuth = azimuth
            cam.elevation = elevation
            gl.update(self.data, self._opt, cam)
        return gl.color()

    def close(self) -> None:
        """Free the GL context (safe to call twice)."""
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self) -> SimDepthSensor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass


def _ensure_egl() -> None:
    """Use EGL when mujoco was imported before ``MUJOCO_GL`` was set (it would pick GLFW)."""
    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:  # pragma: no cover - other mujoco layouts
        return
    if getattr(gl_context, "_MUJOCO_GL", "egl") == "":
        try:
            from mujoco.egl import GLContext

            gl_context.GLContext = GLContext
            gl_context._MUJOCO_GL = "egl"
        except Exception:  # pragma: no cover - no EGL: Renderer creation reports it
            return
