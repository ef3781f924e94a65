"""A synthetic frame without the simulator: the default camera looking at the bin (floor, walls,
rim, the ground around it) with a box on its floor."""

from __future__ import annotations

import numpy as np

from binpick.config import Config
from binpick.geometry import look_at
from binpick.perception.cloud import pixel_rays
from binpick.types import DepthFrame


def _boxes_depth(o: np.ndarray, rays: np.ndarray, boxes: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Ray parameter ``(...)`` of the first hit of ``o + t rays`` with axis-aligned ``(lo, hi)``
    boxes (inf where none is hit)."""
    best = np.full(rays.shape[:-1], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo, hi in boxes:
            t1, t2 = (lo - o) / rays, (hi - o) / rays
            near = np.nanmax(np.minimum(t1, t2), axis=-1)
            far = np.nanmin(np.maximum(t1, t2), axis=-1)
            hit = (near <= far) & (near > 0)
            best = np.where(hit & (near < best), near, best)
    return best


def floor_frame(cfg: Config, eye=(-0.10, 0.0, 0.60), target=(0.0, 0.0, 0.0), w: int = 160, h: int = 120,
                box: bool = True, bin_walls: bool = True) -> DepthFrame:
    """``w x h`` depth of the bin of ``cfg`` (floor slab, four walls, the ground at the slab's
    underside) and a 6 x 4 x 2 cm box at the centre, seen from ``eye``; ``bin_walls=False``: only
    the plane z = 0 (and the box)."""
    T = look_at(np.asarray(eye, float), np.asarray(target, float))
    f = 0.9 * w
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    rays = pixel_rays(K, w, h) @ T[:3, :3].T  # world directions, camera z = 1
    o = T[:3, 3]
    lx, ly, lz = cfg.bin.inner_size
    t = cfg.bin.wall_thickness
    ground = -t if bin_walls else 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(rays[..., 2] < 0, (ground - o[2]) / rays[..., 2], np.inf)
    boxes = []
    if bin_walls:
        X, Y = lx / 2 + t, ly / 2 + t
        boxes += [(np.array([-X, -Y, -t]), np.array([X, Y, 0.0])),
                  (np.array([lx / 2, -Y, 0.0]), np.array([X, Y, lz])),
                  (np.array([-X, -Y, 0.0]), np.array([-lx / 2, Y, lz])),
                  (np.array([-lx / 2, ly / 2, 0.0]), np.array([lx / 2, Y, lz])),
                  (np.array([-lx / 2, -Y, 0.0]), np.array([lx / 2, -ly / 2, lz]))]
    if box:
        boxes.append((np.array([-0.03, -0.02, 0.0]), np.array([0.03, 0.02, 0.02])))
    depth = np.minimum(depth, _boxes_depth(o, rays, boxes))
    depth = np.where(np.isfinite(depth), depth, 0.0)
    return DepthFrame(depth.astype(np.float32), K, T)
