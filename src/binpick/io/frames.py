"""Recorded depth frames from a real cell (or ``binpick scene``): read them and refuse bad ones.

A frame folder holds

* ``camera.json``: ``K`` (3x3 pixels), ``T_world_cam`` (4x4 or ``[x, y, z, qx, qy, qz, qw]``,
  OpenCV camera axes: z forward, x right, y down; world frame = centre of the bin's inner floor,
  z up) or instead the sensing arm's ``joints`` (6, rad) and optionally ``T_flange_cam`` (the
  hand-eye result; default ``sensor.T_flange_cam``): the pose from the robot's forward kinematics
  (:func:`camera_pose`), ``width``, ``height``
  and, for integer depth images, ``depth_scale`` (metres per count, e.g. 0.001); optionally
  ``D`` (distortion coefficients, with ``distortion_model``): only all-zero ``D`` is accepted
  (:func:`check_distortion`: binpick does not undistort);
* exactly one depth image: ``depth.png`` (16-bit counts x ``depth_scale``), ``depth.npy``
  (``(H, W)`` float metres) or ``depth.tiff`` / ``depth.tif`` (32-bit float metres, or 16-bit
  counts x ``depth_scale``). ``0`` marks an invalid pixel. Or, for a camera that gives only a
  point cloud, ``cloud.npy``: ``(N, 3)`` float x, y, z metres in the camera's optical frame
  (organised clouds flattened; NaN points dropped), made into the depth image it projects to
  through ``K`` (:func:`points_to_depth`, the nearest point per pixel).

Every check raises :class:`~binpick.errors.DepthError` naming the file and what was expected:

* camera: non-positive focal lengths, a principal point outside the image or far from its centre
  (a K of another resolution: the message names it), fx and fy that disagree, an image whose size
  does not match ``width`` x ``height``, a ``T_world_cam`` that is not a rigid transform;
* depth: an integer image without ``depth_scale``, negative values, no valid pixel; in float
  depth (NPY, TIFF, and 32FC1 in bags alike: :func:`float_depth`) NaN and inf mark invalid pixels;
* against the bin (:func:`check_against_bin`): a view that misses the bin's inner volume, and the
  units, from the valid depths' range compared with the bin's distance from the camera: a median
  about 1000x the expected distance is millimetres, about 1/1000 is a ``depth_scale`` that is too
  small, and anything else that does not fit is refused as ambiguous with a hint;
* the part (:func:`check_part`): a mesh whose size does not fit the bin (inches, centimetres...).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from binpick.config import BinConfig, Config
from binpick.errors import DepthError, PartError
from binpick.parts import Part
from binpick.types import DepthFrame, FloatArray

DEPTH_NAMES = ("depth.png", "depth.npy", "depth.tiff", "depth.tif", "cloud.npy")
ROTATION_ROUNDING = 2e-3  # |R R^T - I| accepted and re-orthonormalised: a rotation printed to 3 decimals
# (tf2_echo) is off by up to about 1.5e-3; scale or shear beyond this is refused (ours)
MAX_CAMERA_DISTANCE = 20.0  # m; a camera farther from the bin's floor centre is a unit error (ours)


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera: ``K (3, 3)`` pixels, ``T_world_cam (4, 4)``, image size, counts scale."""

    K: FloatArray
    T_world_cam: FloatArray
    width: int
    height: int
    depth_scale: float | None = None


def check_camera(K: NDArray[np.floating], T_world_cam: NDArray[np.floating], width: int, height: int,
                 source: str = "camera") -> None:
    """Refuse a camera model that cannot be right (see the module doc); ``source`` names it."""
    from binpick.perception.guard import check_intrinsics

    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(T_world_cam, dtype=np.float64)
    if width < 2 or height < 2:
        raise DepthError(f"{source}: image size {width}x{height} is not a depth image size")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise DepthError(f"{source}: K must be a finite 3x3 camera matrix (got shape {K.shape})")
    fx, fy = K[0, 0], K[1, 1]
    if fx <= 0 or fy <= 0:
        raise DepthError(f"{source}: focal lengths must be positive pixels (got fx={fx:g}, fy={fy:g})")
    if np.any(K[2] != [0, 0, 1]) or K[1, 0] != 0:
        raise DepthError(f"{source}: K is not a pinhole camera matrix [[fx,0,cx],[0,fy,cy],[0,0,1]]: "
                         f"{K.tolist()}")
    check_intrinsics(K, width, height, source)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise DepthError(f"{source}: T_world_cam must be a finite 4x4 transform (got shape {T.shape})")
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
        raise DepthError(f"{source}: T_world_cam is not a rigid transform: its last row is {T[3].tolist()}, "
                         "not [0, 0, 0, 1]")
    err = float(np.abs(R @ R.T - np.eye(3)).max())
    if err > ROTATION_ROUNDING or np.linalg.det(R) < 0:
        raise DepthError(f"{source}: T_world_cam is not a rigid transform: its rotation is not orthonormal "
                         f"and right-handed (|R R^T - I| = {err:.2g}, det {np.linalg.det(R):.3f}); "
                         "give a pose in metres without scale or shear")
    dist = float(np.linalg.norm(T[:3, 3]))
    if dist > MAX_CAMERA_DISTANCE:
        units = next((u for u, f in (("millimetres", 1000.0), ("centimetres", 100.0))
                      if dist / f <= MAX_CAMERA_DISTANCE), "other units than metres")
        raise DepthError(f"{source}: the camera pose translation {np.round(T[:3, 3], 3).tolist()} puts the "
                         f"camera {dist:.4g} m from the bin: the translation looks like {units}; "
                         "T_world_cam's translation must be metres")


def rigid_pose(T_world_cam: NDArray[np.floating]) -> FloatArray:
    """``T (4, 4)`` with its rotation made exactly orthonormal (the nearest rotation, by SVD): a pose
    whose rotation was rounded (``tf2_echo`` prints 3 decimals) passes :func:`check_camera` within
    ``ROTATION_ROUNDING`` and is used re-orthonormalised. An orthonormal rotation (within 1e-9) is
    kept bit for bit."""
    T = np.array(T_world_cam, dtype=np.float64)
    if np.abs(T[:3, :3] @ T[:3, :3].T - np.eye(3)).max() <= 1e-9:
        return T
    u, _, vt = np.linalg.svd(T[:3, :3])
    T[:3, :3] = u @ vt
    return T


DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "equidistant", "")


def check_distortion(D: Any, model: str | None, source: str = "camera") -> None:
    """Refuse non-zero distortion coefficients ``D`` (plumb_bob, rational_polynomial, ...): binpick
    back-projects with the pinhole ``K`` only, so a distorted image would be planned on with points
    off by up to centimetres at the image corners. All-zero or absent ``D`` is accepted."""
    try:
        d = np.asarray([] if D is None else D, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise DepthError(f"{source}: the distortion coefficients D must be numbers (got {D!r})") from None
    if not np.all(np.isfinite(d)):
        raise DepthError(f"{source}: the distortion coefficients D are not finite: {d.tolist()}")
    if np.any(d != 0):
        kind = f" ({model})" if model else ""
        raise DepthError(f"{source}: the distortion coefficients D{kind} = {d.tolist()} are not zero, and "
                         "binpick does not undistort: give the rectified depth image (e.g. the camera "
                         "driver's or depth_image_proc's image_rect) with its K and zero D")


def camera_pose(cam: Any, source: str, cfg: Config | None = None) -> FloatArray:
    """``T_world_cam (4, 4)`` from a camera document ``cam``: its ``T_world_cam`` as a 4x4 or as 7
    numbers ``x, y, z, qx, qy, qz, qw`` (m, quaternion xyzw); or the sensing arm's ``joints`` (6, rad)
    and optionally ``T_flange_cam`` (the hand-eye result, 4x4 or 7 numbers; default the config's
    ``sensor.T_flange_cam``): the pose from the robot's forward kinematics (needs ``cfg``). A bare
    4x4 or 7-number list is a ``T_world_cam``."""
    from binpick.geometry import rigid_pose as to_pose

    doc = cam if isinstance(cam, dict) else {"T_world_cam": cam}
    try:
        if "T_world_cam" in doc:
            T = np.asarray(doc["T_world_cam"], dtype=np.float64)
            return to_pose(T, f"{source}: T_world_cam") if T.shape == (7,) else T
        if "joints" not in doc:
            raise DepthError(f"{source}: give T_world_cam (4x4 or [x, y, z, qx, qy, qz, qw]) or the "
                             "sensing arm's joints")
        if cfg is None:
            raise DepthError(f"{source}: a camera pose from joints needs the cell's robot config")
        from binpick.errors import KinematicsError
        from binpick.robot import shared_robot_model

        robot = shared_robot_model(cfg)
        q = np.asarray(doc["joints"], dtype=np.float64)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise DepthError(f"{source}: joints must be 6 finite joint angles, rad (got {doc['joints']!r})")
        try:
            T_cam = robot.fk("right", q)
        except KinematicsError as exc:
            raise DepthError(f"{source}: {exc}") from None
        if doc.get("T_flange_cam") is not None:  # this frame's hand-eye result instead of the config's
            T_flange = T_cam @ np.linalg.inv(robot.tool_in_flange("right"))
            T_cam = T_flange @ to_pose(doc["T_flange_cam"], f"{source}: T_flange_cam")
        return T_cam
    except (ValueError, TypeError) as exc:
        raise DepthError(f"{source}: {exc}") from None


def read_camera(path: str | Path, check: bool = True, cfg: Config | None = None) -> CameraModel:
    """The camera model in ``camera.json`` at ``path``, validated by :func:`check_camera` and its
    rotation re-orthonormalised (:func:`rigid_pose`) unless ``check`` is False (the caller does both
    after comparing the image size). The pose: :func:`camera_pose` (``cfg`` for joints)."""
    p = Path(path)
    if not p.is_file():
        raise DepthError(f"{p.parent} has no camera.json (K, T_world_cam, width, height, depth_scale)")
    try:
        cam = json.loads(p.read_text())
        K = np.asarray(cam["K"], dtype=np.float64)
        T = camera_pose(cam, str(p), cfg)
        width, height = int(cam["width"]), int(cam["height"])
    except (ValueError, KeyError, TypeError) as exc:
        raise DepthError(f"{p} is not a camera file: {type(exc).__name__}: {exc}") from None
    check_distortion(cam.get("D"), cam.get("distortion_model"), str(p))
    scale = cam.get("depth_scale")
    if scale is not None and (not isinstance(scale, int | float) or isinstance(scale, bool)
                              or not 0 < scale < 1):
        raise DepthError(f"{p}: depth_scale must be metres per count in (0, 1), e.g. 0.001 (got {scale!r})")
    if check:
        check_camera(K, T, width, height, str(p))
        T = rigid_pose(T)
    return CameraModel(K, T, width, height, None if scale is None else float(scale))


def read_cloud(path: str | Path) -> NDArray[np.float64]:
    """The finite ``(N, 3)`` points of a ``cloud.npy`` (``(N, 3)`` or organised ``(H, W, 3)`` float
    metres, the camera's optical frame)."""
    p = Path(path)
    try:
        raw = np.load(p, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise DepthError(f"{p} is not a numpy array file: {exc}") from None
    if raw.shape[-1:] != (3,) or raw.ndim not in (2, 3) or not np.issubdtype(raw.dtype, np.floating):
        raise DepthError(f"{p} must hold (N, 3) or (H, W, 3) float x, y, z metres (got {raw.dtype} "
                         f"{raw.shape})")
    P = raw.reshape(-1, 3).astype(np.float64)
    return P[np.all(np.isfinite(P), axis=1)]


def points_to_depth(P: NDArray[np.floating], K: NDArray[np.floating], width: int, height: int,
                    source: str = "cloud") -> NDArray[np.float32]:
    """Points ``(N, 3)`` in the camera's optical frame (metres) -> the ``(height, width)`` depth
    image they make through ``K`` (the nearest point per pixel; 0 where none)."""
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    P = P[P[:, 2] > 0]
    u = np.rint(K[0, 0] * P[:, 0] / P[:, 2] + K[0, 2]).astype(np.int64)
    v = np.rint(K[1, 1] * P[:, 1] / P[:, 2] + K[1, 2]).astype(np.int64)
    ok = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    depth = np.full(height * width, np.inf)
    np.minimum.at(depth, v[ok] * width + u[ok], P[ok, 2])
    depth[~np.isfinite(depth)] = 0.0
    if not np.any(depth > 0):
        raise DepthError(f"{source}: no point of the cloud projects into the {width}x{height} image "
                         "through K: is the cloud in the camera's optical frame (z forward)?")
    return depth.reshape(height, width).astype(np.float32)


def read_depth(path: str | Path, depth_scale: float | None) -> NDArray[np.float32]:
    """Depth ``(H, W) float32`` metres (0 = invalid) from a .png, .npy or .tif(f) file."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".npy":
        try:
            raw = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise DepthError(f"{p} is not a numpy array file: {exc}") from None
        if not np.issubdtype(raw.dtype, np.floating):
            raise DepthError(f"{p} holds {raw.dtype} values: depth.npy must be float metres "
                             "(integer counts go in depth.png with depth_scale)")
    elif suffix in (".png", ".tif", ".tiff"):
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(p) as im:
                raw = np.array(im)
        except (UnidentifiedImageError, OSError, ValueError) as exc:
            raise DepthError(f"{p} is not an image: {exc}") from None
        if raw.ndim != 2:
            raise DepthError(f"{p} must be a single-channel depth image (got shape {raw.shape})")
        if np.issubdtype(raw.dtype, np.floating):
            if suffix == ".png":
                raise DepthError(f"{p}: a PNG cannot hold float depth; use depth.tiff or depth.npy")
        elif raw.dtype != np.uint16 and not (raw.dtype in (np.int32, np.uint32)
                                             and 0 <= raw.min(initial=0) and raw.max(initial=0) < 2**16):
            raise DepthError(f"{p} must be a 16-bit depth image (got {raw.dtype}): 8-bit images cannot "
                             "hold depth")
    else:
        raise DepthError(f"{p}: unsupported depth file; use depth.png (16-bit), depth.npy or depth.tiff")
    if np.issubdtype(raw.dtype, np.floating):
        return float_depth(raw, str(p))
    if depth_scale is None:
        raise DepthError(f"{p} holds integer counts: camera.json needs depth_scale (metres per count, "
                         "e.g. 0.001 for millimetres)")
    return (raw.astype(np.float64) * depth_scale).astype(np.float32)


def float_depth(raw: NDArray[np.floating], source: str = "depth") -> NDArray[np.float32]:
    """The one rule for float depth from files and bags (NPY, TIFF, 32FC1): metres, NaN and +-inf
    mark invalid pixels (REP 118) and become 0; a negative value is refused (no writer means it)."""
    z = np.asarray(raw, dtype=np.float32).copy()
    z[~np.isfinite(z)] = 0.0
    if np.any(z < 0):
        raise DepthError(f"{source} has negative values (min {float(z.min()):.3g}); invalid pixels are 0 "
                         "(or NaN in float depth)")
    return z


def check_depth(depth: NDArray[np.floating], source: str = "depth") -> None:
    """Refuse NaN/inf, negative values and an image without any valid pixel."""
    finite = np.isfinite(depth)
    if not finite.all():
        raise DepthError(f"{source} has {int(depth.size - finite.sum())} NaN/inf pixels: mark invalid pixels "
                         "with 0, not NaN or inf")
    if np.any(depth < 0):
        raise DepthError(f"{source} has negative values (min {float(depth.min()):.3g}); invalid pixels are 0")
    if not np.any(depth > 0):
        raise DepthError(f"{source} has no valid pixel (all 0): the sensor saw nothing in range")


def _bin_corners(bin_cfg: BinConfig, z_extra: float = 0.05) -> FloatArray:
    lx, ly, lz = bin_cfg.inner_size
    return np.array([[sx * lx / 2, sy * ly / 2, z] for sx in (-1, 1) for sy in (-1, 1)
                     for z in (0.0, lz + z_extra)])


def check_optical(T_world_cam: NDArray[np.floating], bin_cfg: BinConfig, source: str = "camera") -> None:
    """Refuse a pose that looks like a camera *body* frame (x forward, y left, z up; REP 103) given
    where the optical frame (z forward, x right, y down) is expected: the bin's centre lies along the
    pose's x axis instead of its z axis, and along z once turned to the optical convention."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    centre = np.array([0.0, 0.0, 0.5 * bin_cfg.inner_size[2]])
    d = T[:3, :3].T @ (centre - T[:3, 3])
    d /= max(float(np.linalg.norm(d)), 1e-12)
    if d[0] > 0.7 and d[2] < 0.5:
        raise DepthError(f"{source}: T_world_cam looks like a camera body frame (x forward, y left, z up): "
                         f"the bin lies along its x axis ({np.round(d, 2).tolist()} in its axes), not its z "
                         "axis. binpick needs the optical frame (OpenCV axes: z forward, x right, y down, "
                         "the *_optical_frame in /tf): T_world_optical = T_world_body @ "
                         "[[0,0,1,0],[-1,0,0,0],[0,-1,0,0],[0,0,0,1]]")


def check_against_bin(frame: DepthFrame, bin_cfg: BinConfig, source: str = "frame") -> None:
    """Refuse a frame whose view misses the bin, or whose depth is not in metres (module doc)."""
    from binpick.perception.cloud import backproject, bin_mask, bin_roi

    T = frame.T_world_cam
    check_optical(T, bin_cfg, source)
    pc = (_bin_corners(bin_cfg) - T[:3, 3]) @ T[:3, :3]  # bin corners in the camera frame
    if np.all(pc[:, 2] <= 0):
        raise DepthError(f"{source}: the bin lies behind the camera: the view misses the bin (is T_world_cam "
                         "the camera's pose in the bin's world frame, OpenCV axes, z forward?)")
    r0, r1, c0, c1 = bin_roi(frame, bin_cfg)
    if r1 - r0 < 2 or c1 - c0 < 2:
        raise DepthError(f"{source}: the bin's inner volume projects outside the "
                         f"{frame.width}x{frame.height} image: the view misses the bin (check T_world_cam)")
    roi = frame.depth[r0:r1, c0:c1]
    valid = roi[roi > 0]
    if not len(valid):
        raise DepthError(f"{source}: no valid depth pixel where the bin should be in the image")
    front = pc[:, 2][pc[:, 2] > 0]
    lo, hi = max(float(front.min()), 0.02), float(pc[:, 2].max())
    med = float(np.median(valid))
    if not 0.5 * lo <= med <= 2.0 * hi:
        ratio = med / (0.5 * (lo + hi))
        seen = f"median depth {med:.4g} m where the bin is {lo:.3f}..{hi:.3f} m from the camera"
        if 300 <= ratio <= 3000:
            raise DepthError(f"{source}: {seen}: that looks like millimetres; depth must be metres (divide "
                             "by 1000, or set depth_scale 0.001 for counts in mm)")
        if 1 / 3000 <= ratio <= 1 / 300:
            raise DepthError(f"{source}: {seen}: about 1000x too small; is depth_scale 1e-6 where the counts "
                             "are millimetres (0.001)?")
        raise DepthError(f"{source}: {seen}: the units are ambiguous (neither metres nor millimetres fit). "
                         "Hint: check depth_scale (metres per count), the depth file's units and "
                         "T_world_cam (hand-eye result, metres, world frame at the bin's inner floor centre)")
    pw, ok = backproject(frame, (r0, r1, c0, c1))
    if not np.any(ok & bin_mask(pw, bin_cfg)):
        raise DepthError(f"{source}: none of the {len(valid)} valid pixels falls inside the bin's inner "
                         "volume: the view misses the bin (check T_world_cam and bin.inner_size)")


def check_part(part: Part, bin_cfg: BinConfig) -> None:
    """Refuse a part that cannot lie in the bin (a mesh in the wrong units: cm, inches)."""
    ext = float(np.max(part.extents))
    lx, ly, _ = bin_cfg.inner_size
    if ext > min(lx, ly):
        raise PartError(f"part {part.name!r} is {ext:.3f} units across but the bin is only "
                        f"{min(lx, ly):.3f} m wide: is the mesh in centimetres or inches? "
                        "binpick expects metres")


def load_frame_dir(folder: str | Path, bin_cfg: BinConfig | None = None,
                   cfg: Config | None = None) -> DepthFrame:
    """The validated :class:`DepthFrame` in ``folder`` (module doc); with ``bin_cfg`` the frame is
    checked against the bin too (:func:`check_against_bin`); ``cfg``: the robot whose forward
    kinematics give the pose of a ``camera.json`` with joints (:func:`camera_pose`)."""
    from binpick.perception.cloud import validate_frame

    d = Path(folder)
    if not d.is_dir():
        raise DepthError(f"recording folder not found: {d}")
    cam = read_camera(d / "camera.json", check=False, cfg=cfg)
    found = [d / n for n in DEPTH_NAMES if (d / n).is_file()]
    if not found:
        raise DepthError(f"{d} has no depth.png, depth.npy or depth.tiff")
    if len(found) > 1:
        names = ", ".join(p.name for p in found)
        raise DepthError(f"{d} holds {len(found)} depth images ({names}): keep one")
    if found[0].name == "cloud.npy":
        depth = points_to_depth(read_cloud(found[0]), cam.K, cam.width, cam.height, str(found[0]))
    else:
        depth = read_depth(found[0], cam.depth_scale)
    if depth.shape != (cam.height, cam.width):
        raise DepthError(f"the depth image {found[0]} is {depth.shape[1]}x{depth.shape[0]} but camera.json "
                         f"says {cam.width}x{cam.height}")
    check_camera(cam.K, cam.T_world_cam, cam.width, cam.height, str(d / "camera.json"))
    frame = DepthFrame(depth, cam.K, rigid_pose(cam.T_world_cam))
    if bin_cfg is not None:
        check_depth(depth, str(found[0]))
    # with a bin, the units are judged against the bin's distance, not by a fixed ceiling
    validate_frame(frame, np.inf if bin_cfg is not None else 20.0)
    if bin_cfg is not None:
        check_against_bin(frame, bin_cfg, str(d))
    return frame


def camera_doc(frame: DepthFrame, depth_scale: float | None = None) -> dict[str, Any]:
    """The ``camera.json`` content for ``frame`` (``depth_scale`` for integer depth images)."""
    doc: dict[str, Any] = {"K": frame.K.tolist(), "T_world_cam": frame.T_world_cam.tolist(),
                           "width": frame.width, "height": frame.height}
    if depth_scale is not None:
        doc["depth_scale"] = depth_scale
    return doc


def write_frame_dir(frame: DepthFrame, folder: str | Path, depth_scale: float = 0.001,
                    fmt: str = "png") -> Path:
    """Write ``frame`` as a frame folder with ``camera.json`` and ``depth.png`` (uint16 counts of
    ``depth_scale`` m) or, with ``fmt="npy"``, ``depth.npy`` (float32 metres, lossless)."""
    from PIL import Image

    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    if fmt == "npy":
        np.save(d / "depth.npy", np.asarray(frame.depth, dtype=np.float32))
        doc = camera_doc(frame)
    elif fmt == "png":
        counts = np.rint(np.asarray(frame.depth, np.float64) / depth_scale)
        counts = np.clip(counts, 0, 65535).astype(np.uint16)
        Image.fromarray(counts).save(d / "depth.png")
        doc = camera_doc(frame, depth_scale)
    else:
        raise DepthError(f"frame format must be png or npy (got {fmt!r})")
    (d / "camera.json").write_text(json.dumps(doc, indent=1) + "\n")
    return d
