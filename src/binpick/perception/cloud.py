"""Depth frame -> world point cloud: validation, back-projection, bin crop, downsampling, normals.

All-zero depth is not an error: it gives an empty cloud (a camera that saw nothing inside its
range, e.g. pointed away from the bin), and downstream stages return empty results. Anything
else that cannot be depth in metres (NaN/inf, negative values, values that look like
millimetres, a camera matrix that does not fit the image) raises :class:`DepthError`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from binpick.config import BinConfig, PerceptionConfig
from binpick.errors import DepthError
from binpick.types import DepthFrame, FloatArray


@dataclass(frozen=True)
class Cloud:
    """A point cloud in the world frame.

    points: ``(N, 3) float64``, world frame, metres.
    normals: ``(N, 3) float64`` unit normals oriented towards the camera, or None.
    """

    points: FloatArray
    normals: FloatArray | None = None

    def __len__(self) -> int:
        return int(self.points.shape[0])


def validate_frame(frame: DepthFrame, max_depth: float = 20.0) -> None:
    """Raise :class:`DepthError` unless ``frame`` holds a usable metric depth image.

    Checks dtype and shape of depth, K and T_world_cam, finiteness, sign, units (a median valid
    depth above ``max_depth`` metres is taken as millimetres) and that the principal point of K
    lies inside the image and near its centre (:func:`~binpick.perception.guard.check_intrinsics`).
    """
    from binpick.perception.guard import check_intrinsics

    depth = frame.depth
    if not isinstance(depth, np.ndarray):
        raise DepthError(f"depth must be a numpy array, got {type(depth).__name__}")
    if depth.ndim != 2 or min(depth.shape) < 2:
        raise DepthError(f"depth must be a 2-D (H, W) image, got shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise DepthError(f"depth must be float metres (float32), got dtype {depth.dtype}; "
                         "integer depth is usually millimetres: convert with depth.astype(np.float32) / 1000")
    K = np.asarray(frame.K)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise DepthError(f"K must be a finite (3, 3) camera matrix, got shape {K.shape}")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or K[0, 1] != 0 or np.any(K[2] != [0, 0, 1]):
        raise DepthError(f"K is not a pinhole camera matrix: {K.tolist()}")
    h, w = depth.shape
    check_intrinsics(K, w, h, "K")
    T = np.asarray(frame.T_world_cam)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise DepthError(f"T_world_cam must be a finite (4, 4) pose, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise DepthError("T_world_cam's rotation is not orthonormal and right-handed")
    finite = np.isfinite(depth)
    if not np.all(finite):
        raise DepthError(f"depth has {int(np.size(depth) - finite.sum())} NaN/inf pixels: "
                         "mark invalid pixels with 0, not NaN or inf")
    if np.any(depth < 0):
        raise DepthError(f"depth has negative values (min {float(depth.min()):.3f}); invalid pixels are 0")
    sub = depth[::4, ::4]
    valid = sub > 0
    if not valid.any():
        valid = depth > 0
        sub = depth
    if valid.any():
        med = float(np.median(sub[valid]))
        if med > max_depth:
            raise DepthError(f"median depth is {med:.1f}: that looks like millimetres; depth must be in "
                             "metres (divide by 1000)")


def pixel_rays(K: NDArray[np.floating], width: int, height: int) -> FloatArray:
    """``(H, W, 3)`` camera-frame ray directions with z = 1 for every pixel centre."""
    u = (np.arange(width, dtype=np.float64) - K[0, 2]) / K[0, 0]
    v = (np.arange(height, dtype=np.float64) - K[1, 2]) / K[1, 1]
    rays = np.empty((height, width, 3))
    rays[..., 0] = u[None, :]
    rays[..., 1] = v[:, None]
    rays[..., 2] = 1.0
    return rays


def bin_roi(frame: DepthFrame, bin_cfg: BinConfig, z_extra: float = 0.05) -> tuple[int, int, int, int]:
    """Image rows/cols ``(r0, r1, c0, c1)`` (half-open) that can show the bin's inner volume.

    The whole image when any corner of the volume lies behind the camera.
    """
    lx, ly, lz = bin_cfg.inner_size
    corners = np.array([[sx * lx / 2, sy * ly / 2, z] for sx in (-1, 1) for sy in (-1, 1)
                        for z in (0.0, lz + z_extra)])
    T = frame.T_world_cam
    pc = (corners - T[:3, 3]) @ T[:3, :3]
    h, w = frame.height, frame.width
    if np.any(pc[:, 2] <= 1e-6):
        return 0, h, 0, w
    u = frame.K[0, 0] * pc[:, 0] / pc[:, 2] + frame.K[0, 2]
    v = frame.K[1, 1] * pc[:, 1] / pc[:, 2] + frame.K[1, 2]
    c0, c1 = int(np.clip(np.floor(u.min()) - 1, 0, w)), int(np.clip(np.ceil(u.max()) + 2, 0, w))
    r0, r1 = int(np.clip(np.floor(v.min()) - 1, 0, h)), int(np.clip(np.ceil(v.max()) + 2, 0, h))
    return r0, r1, c0, c1


def backproject(frame: DepthFrame, roi: tuple[int, int, int, int] | None = None,
                ) -> tuple[FloatArray, NDArray[np.bool_]]:
    """World points of the pixels in ``roi = (r0, r1, c0, c1)`` (default: the whole image).

    Returns ``(r1 - r0, c1 - c0, 3)`` float64 world metres and the matching valid mask; invalid
    pixels (depth 0) get NaN coordinates.
    """
    h, w = frame.height, frame.width
    r0, r1, c0, c1 = (0, h, 0, w) if roi is None else roi
    d = frame.depth[r0:r1, c0:c1].astype(np.float64)
    v = d > 0
    d = np.where(v, d, np.nan)
    K = frame.K
    x = (np.arange(c0, c1, dtype=np.float64) - K[0, 2]) / K[0, 0]
    y = (np.arange(r0, r1, dtype=np.float64) - K[1, 2]) / K[1, 1]
    T = frame.T_world_cam
    R, t = T[:3, :3], T[:3, 3]
    xs = x[None, :] * d
    ys = y[:, None] * d
    pw = np.empty((*d.shape, 3))
    for i in range(3):
        pw[..., i] = R[i, 0] * xs + R[i, 1] * ys + R[i, 2] * d + t[i]
    return pw, v


def bin_mask(points: NDArray[np.floating], bin_cfg: BinConfig, margin: float = 0.0,
             z_min: float = -0.01, z_extra: float = 0.05) -> NDArray[np.bool_]:
    """``(...)`` mask of ``points (..., 3)`` inside the bin's inner volume shrunk by ``margin``.

    z runs from ``z_min`` to the rim plus ``z_extra`` (parts may stick out of a full bin).
    NaN points are outside.
    """
    lx, ly, lz = bin_cfg.inner_size
    p = np.asarray(points)
    with np.errstate(invalid="ignore"):
        return ((np.abs(p[..., 0]) < lx / 2 - margin) & (np.abs(p[..., 1]) < ly / 2 - margin)
                & (p[..., 2] > z_min) & (p[..., 2] < lz + z_extra))


def voxel_downsample(points: NDArray[np.floating], voxel: float) -> FloatArray:
    """Centroids ``(M, 3)`` of ``points (N, 3)`` per cubic voxel of edge ``voxel`` (deterministic order)."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) == 0:
        return p.reshape(0, 3)
    keys = np.floor(p / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, inv, counts = np.unique(flat, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    out = np.stack([np.bincount(inv, weights=p[:, i], minlength=len(counts)) for i in range(3)], axis=1)
    return out / counts[:, None]


def estimate_normals(points: NDArray[np.floating], radius: float, camera: NDArray[np.floating]) -> FloatArray:
    """Unit normals ``(N, 3)`` of ``points (N, 3)`` (Open3D hybrid KD-tree search), facing ``camera (3,)``."""
    import open3d as o3d

    if len(points) == 0:
        return np.zeros((0, 3))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=30))
    pcd.orient_normals_towards_camera_location(np.asarray(camera, dtype=np.float64))
    return np.asarray(pcd.normals).copy()


def frame_to_cloud(frame: DepthFrame, bin_cfg: BinConfig, pcfg: PerceptionConfig,
                   downsample: bool = True, normals: bool = True) -> Cloud:
    """Validated frame -> world cloud cropped to the bin's inner volume.

    Returns a :class:`Cloud` (``points (N, 3)`` world metres, voxel-downsampled to
    ``pcfg.voxel_size`` when ``downsample``; Open3D normals when ``normals``). All-zero depth
    gives an empty cloud.
    """
    validate_frame(frame, pcfg.max_depth)
    pw, valid = backproject(frame, bin_roi(frame, bin_cfg))
    inside = valid & bin_mask(pw, bin_cfg)
    pts = pw[inside]
    if downsample:
        pts = voxel_downsample(pts, pcfg.voxel_size)
    nrm = estimate_normals(pts, 3 * pcfg.voxel_size, frame.T_world_cam[:3, 3]) if normals else None
    return Cloud(pts, nrm)


def voxel_downsample_labeled(points: NDArray[np.floating], labels: NDArray[np.integer],
                             voxel: float) -> tuple[FloatArray, NDArray[np.int64]]:
    """Centroids ``(M, 3)`` per voxel and label: segments are downsampled separately, so no voxel
    mixes two segments; returns the centroids and their labels ``(M,)``."""
    p = np.asarray(points, dtype=np.float64)
    lab = np.asarray(labels, dtype=np.int64)
    if len(p) == 0:
        return p.reshape(0, 3), lab[:0]
    keys = np.floor(p / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = ((keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]) * (lab.max() - lab.min() + 1) \
        + (lab - lab.min())
    _, first, inv, counts = np.unique(flat, return_index=True, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    out = np.stack([np.bincount(inv, weights=p[:, i], minlength=len(counts)) for i in range(3)], axis=1)
    return out / counts[:, None], lab[first]
