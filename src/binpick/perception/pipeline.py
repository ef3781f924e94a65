"""One perception cycle across picks: segment, update the grid, merge (Algorithm 1), estimate poses.

:class:`Perceiver` keeps the state the paper carries from one trial to the next: the merged,
segmented object cloud, the occupancy grid and the last hypotheses. Each :meth:`Perceiver.observe`
call takes one depth frame:

1. segment the frame (bin removed, convexity + depth-jump cuts, flush tops split);
2. update the occupancy grid by ray casting (every ``grid_ray_stride``-th pixel in the bin);
3. merge the earlier segments that still match (Algorithm 1 on clouds voxel-downsampled per
   segment to ``voxel_size``; ``near = 0`` rule in :mod:`binpick.perception.merge`); the state
   kept for the next frame is that downsampled merged cloud; a carried-over point joins the
   current segment of its
   nearest current point within ``2 merge_min_distance``; an earlier segment with no such point
   stays a segment of its own;
4. estimate poses per segment, reusing earlier poses whose surface the segment still lies on.

Between picks nothing has to be reset: Algorithm 1 drops what moved. :meth:`reset` forgets all.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from binpick.config import Config
from binpick.parts import Part
from binpick.perception.cloud import voxel_downsample_labeled
from binpick.perception.merge import MergeResult, merge_clouds
from binpick.perception.occupancy import make_grid, update_grid
from binpick.perception.pose import FreeSpace, PosePool, SegmentInput
from binpick.perception.segment import segment_frame
from binpick.types import DepthFrame, FloatArray, ObjectHypothesis, OccupancyGrid


@dataclass(frozen=True)
class PerceptionResult:
    """What one cycle knows.

    hypotheses: estimated poses (largest segments first).
    points: ``(N, 3)`` merged object points (world, m); normals ``(N, 3)`` (zeros for carried-over);
    labels: ``(N,)`` segment label, -1 for none; previous: ``(N,)`` True for carried-over points.
    grid: occupancy grid after this frame; observed: ``(X, Y, Z)`` cells this frame observed;
    captured_before: ``(X, Y, Z)`` cells that held object points (earlier merged cloud) before it.
    merge: Algorithm 1's verdicts (None on the first frame); timings: seconds per stage.
    """

    hypotheses: tuple[ObjectHypothesis, ...]
    points: FloatArray
    normals: FloatArray
    labels: NDArray[np.int64]
    previous: NDArray[np.bool_]
    grid: OccupancyGrid
    observed: NDArray[np.bool_]
    captured_before: NDArray[np.bool_]
    merge: MergeResult | None
    timings: dict[str, float] = field(default_factory=dict)


class Perceiver:
    """Stateful perception across captures and picks (see the module doc)."""

    def __init__(self, cfg: Config, part: Part, pool: PosePool | None = None) -> None:
        self.cfg = cfg
        self.part = part
        self._own_pool = pool is None
        self.pool = PosePool(part, cfg.perception) if pool is None else pool
        self.reset()

    def reset(self) -> None:
        """Forget the merged cloud, the grid and the hypotheses."""
        self.grid = make_grid(self.cfg.bin, self.cfg.perception)
        self.points = np.zeros((0, 3))
        self.labels = np.zeros(0, np.int64)
        self.hypotheses: tuple[ObjectHypothesis, ...] = ()

    def close(self) -> None:
        if self._own_pool:
            self.pool.close()

    def __enter__(self) -> Perceiver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def observe(self, frame: DepthFrame, reuse: bool = True) -> PerceptionResult:
        """Process one frame (see the module doc). ``reuse=False`` re-estimates every pose."""
        pc = self.cfg.perception
        tim: dict[str, float] = {}
        t0 = time.perf_counter()
        seg = segment_frame(frame, self.cfg.bin, pc, self.part)
        t1 = time.perf_counter()
        tim["segment"] = t1 - t0
        # Occupancy grid: rays to every grid_ray_stride-th pixel inside the bin's volume.
        captured_before = _cells_of(self.grid, self.points)
        grid, observed = update_grid(self.grid, seg.grid_points, frame.T_world_cam[:3, 3])
        t2 = time.perf_counter()
        tim["grid"] = t2 - t1
        cur_mask = seg.labels >= 0
        cur_pts, cur_lab, cur_nrm = seg.points[cur_mask], seg.labels[cur_mask], seg.normals[cur_mask]
        # Algorithm 1 works on voxel-downsampled clouds (per segment, voxel_size).
        cur_ds, lab_ds = voxel_downsample_labeled(cur_pts, cur_lab, pc.voxel_size)
        merge = None
        points, labels, normals = cur_pts, cur_lab, cur_nrm
        prev_flag = np.zeros(len(points), bool)
        state_pts, state_lab = cur_ds, lab_ds
        if len(self.points):
            merge = merge_clouds(self.points, self.labels, cur_ds, pc, grid)
            carried = merge.points[merge.previous]
            plab = merge.previous_labels[merge.previous]
            new_lab = np.full(len(carried), -1, np.int64)
            if len(carried) and len(cur_ds):
                d, k = cKDTree(cur_ds).query(carried, k=1)
                close = d < 2 * pc.merge_min_distance
                new_lab[close] = lab_ds[k[close]]
            nxt = int(cur_lab.max()) + 1 if len(cur_lab) else 0
            for s in np.unique(plab):
                sel = plab == s
                hits = new_lab[sel]
                hits = hits[hits >= 0]
                fill = np.bincount(hits).argmax() if len(hits) else nxt
                if not len(hits):
                    nxt += 1
                new_lab[sel & (new_lab < 0)] = fill
            points = np.vstack([cur_pts, carried])
            labels = np.r_[cur_lab, new_lab]
            normals = np.vstack([cur_nrm, np.zeros((len(carried), 3))])
            prev_flag = np.r_[prev_flag, np.ones(len(carried), bool)]
            state_pts, state_lab = np.vstack([cur_ds, carried]), np.r_[lab_ds, new_lab]
        t3 = time.perf_counter()
        tim["merge"] = t3 - t2
        segs = [SegmentInput(int(s), points[labels == s], normals[labels == s], ~prev_flag[labels == s])
                for s in np.unique(labels)]
        view = FreeSpace(frame.depth, frame.K, frame.T_world_cam, seg.floor_offset)
        hyps = self.pool.estimate(segs, frame.T_world_cam[:3, 3], self.hypotheses if reuse else (), view)
        t4 = time.perf_counter()
        tim["pose"] = t4 - t3
        tim["total"] = t4 - t0
        self.grid = grid
        self.points, self.labels = state_pts, state_lab
        self.hypotheses = tuple(hyps)
        return PerceptionResult(tuple(hyps), points, normals, labels, prev_flag, grid, observed,
                                captured_before, merge, tim)


def _cells_of(grid: OccupancyGrid, points: NDArray[np.floating]) -> NDArray[np.bool_]:
    """``(X, Y, Z)`` mask of the grid cells holding any of ``points (N, 3)``."""
    out = np.zeros(grid.states.shape, dtype=bool)
    if len(points):
        idx = grid.index_of(points)
        idx = idx[grid.inside(idx)]
        out[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return out
