"""Test helper: exact depth images of parts at known poses, rendered with Open3D's RaycastingScene.

Not part of the package: it lets perception be tested without MuJoCo. ``make_layout`` lays
parts flat on the bin floor in a jittered 3 x 3 arrangement (``flat``: 0-15 mm gaps; ``tight``:
0-2 mm), ``render`` ray-casts the bin and parts, and ``add_noise`` applies a simple sensor model
(axial Gaussian noise, 1 mm quantisation, dropout, invalid pixels at depth jumps).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import trimesh

from binpick.config import Config
from binpick.geometry import Intrinsics, look_at, make_pose, rotation_from_euler
from binpick.parts import Part
from binpick.perception.cloud import pixel_rays
from binpick.types import DepthFrame


def bin_meshes(cfg: Config) -> list[trimesh.Trimesh]:
    """Floor and four walls of the bin (world frame, inner floor at z = 0)."""
    lx, ly, lz = cfg.bin.inner_size
    t = cfg.bin.wall_thickness
    boxes = [((lx + 2 * t, ly + 2 * t, t), (0, 0, -t / 2)),
             ((t, ly + 2 * t, lz), (lx / 2 + t / 2, 0, lz / 2)),
             ((t, ly + 2 * t, lz), (-lx / 2 - t / 2, 0, lz / 2)),
             ((lx, t, lz), (0, ly / 2 + t / 2, lz / 2)),
             ((lx, t, lz), (0, -ly / 2 - t / 2, lz / 2))]
    out = []
    for ext, c in boxes:
        m = trimesh.creation.box(extents=ext)
        m.apply_translation(c)
        out.append(m)
    return out


def rest_height(part: Part) -> float:
    """z of the part frame when the part lies on its largest face on the floor."""
    return float(part.extents[2] / 2)


def make_layout(part: Part, rng: np.random.Generator, count: int = 9,
                layout: str = "flat") -> list[np.ndarray]:
    """``count`` poses ``(4, 4)`` of parts lying flat on the floor, close together (3 columns)."""
    gap_hi = 0.015 if layout == "flat" else 0.002
    yaw_jit = np.radians(6.0 if layout == "flat" else 1.0)
    ex = part.extents
    poses = []
    rows = int(np.ceil(count / 3))
    for r in range(rows):
        n = min(3, count - 3 * r)
        gaps = rng.uniform(0.0, gap_hi, n + 1)
        xs = np.cumsum(np.r_[0.0, ex[0] + gaps[1:n]])
        xs = xs - xs.mean() + rng.uniform(-0.01, 0.01)
        ygap = rng.uniform(0.0, gap_hi)
        y = (r - (rows - 1) / 2) * (ex[1] + ygap + (0.004 if layout == "flat" else 0.0))
        for x in xs:
            yaw = rng.uniform(-yaw_jit, yaw_jit) + (np.pi if rng.random() < 0.5 else 0.0)
            poses.append(make_pose(rotation_from_euler("z", [yaw]), np.array([x, y, rest_height(part)])))
    return poses


def default_frame_pose(cfg: Config) -> np.ndarray:
    return look_at(np.array(cfg.sensor.default_eye), np.array(cfg.sensor.default_target))


def render(cfg: Config, part: Part, poses: list[np.ndarray], T_world_cam: np.ndarray | None = None,
           with_bin: bool = True) -> DepthFrame:
    """Exact depth (metres, 0 = no hit) of the bin and ``part`` at ``poses`` seen from ``T_world_cam``."""
    T = default_frame_pose(cfg) if T_world_cam is None else T_world_cam
    meshes = bin_meshes(cfg) if with_bin else []
    for P in poses:
        m = part.mesh.copy()
        m.apply_transform(P)
        meshes.append(m)
    s = cfg.sensor
    intr = Intrinsics.from_fov(s.width, s.height, s.fov_x_deg, s.fov_y_deg)
    return DepthFrame(render_meshes(cfg, meshes, T), intr.K, T)


def render_meshes(cfg: Config, meshes: list[trimesh.Trimesh], T: np.ndarray) -> np.ndarray:
    """``(H, W)`` exact depth (metres, 0 = no hit) of world-frame ``meshes`` seen from ``T (4, 4)``."""
    s = cfg.sensor
    intr = Intrinsics.from_fov(s.width, s.height, s.fov_x_deg, s.fov_y_deg)
    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        scene.add_triangles(o3d.core.Tensor(np.asarray(m.vertices, np.float32)),
                            o3d.core.Tensor(np.asarray(m.faces, np.uint32)))
    d_cam = pixel_rays(intr.K, s.width, s.height).reshape(-1, 3)
    d_w = d_cam @ T[:3, :3].T
    rays = np.hstack([np.broadcast_to(T[:3, 3], d_w.shape), d_w]).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(s.height, s.width)
    return np.where(np.isfinite(t) & (t > s.min_range) & (t < s.max_range), t, 0.0).astype(np.float32)


def add_noise(frame: DepthFrame, rng: np.random.Generator, sigma: float = 0.0013, quant: float = 0.001,
              dropout: float = 0.005, jump: float = 0.01) -> DepthFrame:
    """A noisy copy: axial noise, quantisation, random dropout, invalid pixels at depth jumps."""
    d = frame.depth.astype(np.float64)
    valid = d > 0
    n = d + rng.normal(0.0, sigma, d.shape)
    if quant > 0:
        n = np.round(n / quant) * quant
    bad = rng.random(d.shape) < dropout
    gx = np.zeros_like(d, dtype=bool)
    dj = np.abs(np.diff(d, axis=1)) > jump
    gx[:, 1:] |= dj & (d[:, 1:] > d[:, :-1])  # the far side of a jump is lost
    gx[:, :-1] |= dj & (d[:, :-1] > d[:, 1:])
    n = np.where(valid & ~bad & ~gx, n, 0.0)
    return DepthFrame(n.astype(np.float32), frame.K, frame.T_world_cam)
