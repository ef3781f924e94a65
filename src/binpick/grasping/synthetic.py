"""A synthetic flat scene for grasping tests and benchmarks (NOT the simulator).

Until the cell (``binpick.sim``) and perception land, this stands in for them: ``count`` parts at
hand-placed poses on a 3 x 3 grid on the bin floor (random gaps and small yaws from ``rng``),
their surface points seen from the default sensor position through a simple angular z-buffer
as the cloud (2 mm voxel-downsampled), noisy copies of their poses as the hypotheses, and an
occupancy grid from a simple visibility rule: a cell is OCCUPIED when it holds cloud points,
FREE when the ray from the sensor to its centre ends before the first surface seen in that
direction, else UNKNOWN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from binpick.config import Config
from binpick.geometry import FloatArray, make_pose, rotation_from_euler
from binpick.parts import Part
from binpick.types import FREE, OCCUPIED, UNKNOWN, ObjectHypothesis, OccupancyGrid

_PIXEL = 0.003  # angular z-buffer resolution, rad (about 2 mm at 0.6 m)


@dataclass(frozen=True)
class SyntheticScene:
    """poses: ``(n, 4, 4)`` true part poses; points: ``(P, 3)`` seen cloud; hypotheses: noisy poses."""

    poses: FloatArray
    points: FloatArray
    hypotheses: tuple[ObjectHypothesis, ...]
    grid: OccupancyGrid


def flat_scene(
    part: Part,
    cfg: Config,
    rng: np.random.Generator,
    count: int = 9,
    estimated: int = 8,
    gap: tuple[float, float] = (0.0, 0.015),
    pose_noise: tuple[float, float] = (0.001, 1.0),
    samples_per_part: int = 4000,
) -> SyntheticScene:
    """``count`` parts laid close on the floor; ``estimated`` of them get pose hypotheses.

    pose_noise: (position sigma m, yaw sigma deg) of the hypotheses.
    """
    ext = part.extents
    z0 = -float(part.mesh.bounds[0, 2])
    poses = []
    cols, rows = 3, int(np.ceil(count / 3))
    px = ext[0] + gap[1] + 0.004
    py = ext[1] + gap[1] + 0.004
    for k in range(count):
        i, j = k % cols, k // cols
        x = (i - (cols - 1) / 2) * px + rng.uniform(-1, 1) * (gap[1] - gap[0]) / 4
        y = (j - (rows - 1) / 2) * py + rng.uniform(-1, 1) * (gap[1] - gap[0]) / 4
        yaw = np.radians(rng.uniform(-3, 3))
        poses.append(make_pose(rotation_from_euler("z", [yaw]), np.array([x, y, z0])))
    poses_a = np.stack(poses)
    pts = np.concatenate(
        [part.sample_surface(samples_per_part, rng) @ T[:3, :3].T + T[:3, 3] for T in poses_a]
    )
    eye = np.asarray(cfg.sensor.default_eye, dtype=np.float64)
    v = pts - eye
    r = np.linalg.norm(v, axis=1)
    az = np.floor(np.arctan2(v[:, 1], v[:, 0]) / _PIXEL).astype(np.int64)
    el = np.floor(np.arccos(np.clip(v[:, 2] / r, -1, 1)) / _PIXEL).astype(np.int64)
    key = az * 100000 + el
    order = np.lexsort((r, key))
    first = np.ones(len(order), dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    seen = order[first]
    cloud = pts[seen]
    # 2 mm voxel downsampling, as perception does (one point per voxel: the first seen)
    vox = np.floor(cloud / cfg.perception.voxel_size).astype(np.int64)
    _, keep = np.unique(vox, axis=0, return_index=True)
    cloud = cloud[np.sort(keep)]
    nearest = dict(zip(key[seen].tolist(), r[seen].tolist(), strict=True))
    hyps = []
    for j in range(min(estimated, count)):
        T = poses_a[j].copy()
        T[:3, :3] = rotation_from_euler("z", [np.radians(rng.normal(0, pose_noise[1]))]) @ T[:3, :3]
        T[:2, 3] += rng.normal(0, pose_noise[0], 2)
        hyps.append(ObjectHypothesis(part.name, T, fitness=1.0, rmse=0.0, segment=j))
    cell = cfg.perception.grid_cell
    size = np.asarray(cfg.bin.inner_size, dtype=np.float64)
    shape = tuple(int(np.ceil(s / cell)) for s in size)
    origin = np.array([-size[0] / 2, -size[1] / 2, 0.0])
    grid0 = OccupancyGrid(np.zeros(shape, dtype=np.uint8), origin, cell)
    c = grid0.centers().reshape(-1, 3)
    vc = c - eye
    rc = np.linalg.norm(vc, axis=1)
    kc = np.floor(np.arctan2(vc[:, 1], vc[:, 0]) / _PIXEL).astype(np.int64) * 100000 + np.floor(
        np.arccos(np.clip(vc[:, 2] / rc, -1, 1)) / _PIXEL
    ).astype(np.int64)
    surf = np.array([nearest.get(k, np.inf) for k in kc.tolist()])
    states = np.where(rc < surf - cell / 2, FREE, UNKNOWN).astype(np.uint8)
    idx = grid0.index_of(cloud)
    ok = grid0.inside(idx)
    flat = np.ravel_multi_index(idx[ok].T, shape)
    states[flat] = OCCUPIED
    grid = OccupancyGrid(states.reshape(shape), origin, cell)
    assert UNKNOWN == 0
    return SyntheticScene(poses_a, cloud, tuple(hyps), grid)


def approach_cone_feasible(max_tilt_deg: float = 60.0):
    """A feasibility stub: TCP approach within ``max_tilt_deg`` of straight down (no IK, no cost)."""
    c = np.cos(np.radians(max_tilt_deg))

    def feasible(T_world_tcp: FloatArray, opening: FloatArray) -> np.ndarray:
        return np.asarray(T_world_tcp)[:, 2, 2] <= -c

    return feasible
