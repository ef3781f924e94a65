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
4. estimate poses per segment, best candidates first (top layer first, then larger), at most
   ``max_objects`` a round (0: all); the rest wait in :meth:`Perceiver.pose_deferred` until the
   planner needs them. Earlier poses are reused where the segment's *current* points still lie on
   them; a segment this frame did not see keeps its pose only when a frame since the last executed
   pick saw it (an earlier view of the same pick); one no frame has seen since then is not posed at
   all: its points are kept for merging and as obstacles, but a part is not trusted there (a wall
   may have hidden the spot where a picked part lay). After a successful pick the Picker calls
   :meth:`Perceiver.forget`, which drops the picked part's segment from the memory.

Between picks nothing has to be reset: Algorithm 1 drops what moved. :meth:`reset` forgets all.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from dataclasses import replace as dc_replace

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from binpick.config import Config
from binpick.parts import Part
from binpick.perception.cloud import voxel_downsample_labeled
from binpick.perception.identify import IdentifyingPool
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
    deferred: segments that may be parts but were not posed this round (beyond ``max_objects``;
    :meth:`Perceiver.pose_deferred` poses them). unconfirmed: labels of segments made only of
    points kept from before the last executed pick and not seen since: never posed.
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
    deferred: int = 0
    unconfirmed: tuple[int, ...] = ()


class Perceiver:
    """Stateful perception across captures and picks (see the module doc). ``part``: the bin's one
    kind of part, or a mixed bin's kinds (a sequence of two or more): each segment is then posed as
    the kind it verifies best as (:class:`~binpick.perception.identify.IdentifyingPool`)."""

    def __init__(self, cfg: Config, part: Part | Sequence[Part],
                 pool: PosePool | IdentifyingPool | None = None) -> None:
        self.cfg = cfg
        self.parts = (part,) if isinstance(part, Part) else tuple(part)
        self.part = self.parts[0]
        self._own_pool = pool is None
        if pool is None:
            pool = (PosePool(self.part, cfg.perception) if len(self.parts) == 1
                    else IdentifyingPool(self.parts, cfg.perception))
        self.pool = pool
        self.reset()

    def reset(self) -> None:
        """Forget the merged cloud, the grid and the hypotheses."""
        self.grid = make_grid(self.cfg.bin, self.cfg.perception)
        self.points = np.zeros((0, 3))
        self.labels = np.zeros(0, np.int64)
        self.seen_at = np.zeros(0, np.int64)  # per kept point: the frame number that last saw it
        self.frames = 0  # frames observed in this bin
        self.executed_at = 0  # self.frames when the last pick was executed
        self.hypotheses: tuple[ObjectHypothesis, ...] = ()
        self._deferred: tuple[list[SegmentInput], FloatArray, FreeSpace | None] = ([], np.zeros(3), None)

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
        seg = segment_frame(frame, self.cfg.bin, pc, self.parts)
        t1 = time.perf_counter()
        tim["segment"] = t1 - t0
        # Occupancy grid: rays to every grid_ray_stride-th pixel inside the bin's volume.
        captured_before = self.grid.cells_holding(self.points)
        grid, observed = update_grid(self.grid, seg.grid_points, frame.T_world_cam[:3, 3])
        t2 = time.perf_counter()
        tim["grid"] = t2 - t1
        self.frames += 1
        cur_mask = seg.labels >= 0
        cur_pts, cur_lab, cur_nrm = seg.points[cur_mask], seg.labels[cur_mask], seg.normals[cur_mask]
        # Algorithm 1 works on voxel-downsampled clouds (per segment, voxel_size).
        cur_ds, lab_ds = voxel_downsample_labeled(cur_pts, cur_lab, pc.voxel_size)
        merge = None
        points, labels, normals = cur_pts, cur_lab, cur_nrm
        prev_flag = np.zeros(len(points), bool)
        state_pts, state_lab = cur_ds, lab_ds
        state_seen = np.full(len(cur_ds), self.frames, np.int64)
        relabel: dict[int, int] = {}  # earlier segment -> its label now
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
                relabel[int(s)] = int(fill)
            points = np.vstack([cur_pts, carried])
            labels = np.r_[cur_lab, new_lab]
            normals = np.vstack([cur_nrm, np.zeros((len(carried), 3))])
            prev_flag = np.r_[prev_flag, np.ones(len(carried), bool)]
            state_pts, state_lab = np.vstack([cur_ds, carried]), np.r_[lab_ds, new_lab]
            state_seen = np.r_[state_seen, self.seen_at[merge.taken]]
        t3 = time.perf_counter()
        tim["merge"] = t3 - t2
        # Which segments may carry a pose: those seen since the last executed pick (no ghosts).
        current_labels = set(np.unique(cur_lab).tolist())
        confirmed = {int(s) for s in np.unique(state_lab)
                     if int(s) in current_labels or state_seen[state_lab == s].max() > self.executed_at}
        unconfirmed = tuple(int(s) for s in np.unique(labels) if int(s) not in confirmed)
        # A segment this frame did not see but an earlier view of this pick did keeps its pose.
        kept: list[ObjectHypothesis] = []
        previous: list[ObjectHypothesis] = []
        for h in self.hypotheses if reuse else ():
            now = relabel.get(h.segment)
            if now is not None and now not in current_labels and now in confirmed:
                kept.append(dc_replace(h, segment=now, reused=True))
            else:
                previous.append(h)
        held = {h.segment for h in kept}
        segs = [SegmentInput(int(s), points[labels == s], normals[labels == s], ~prev_flag[labels == s])
                for s in np.unique(labels) if int(s) in confirmed and int(s) not in held]
        view = FreeSpace(frame.depth, frame.K, frame.T_world_cam, seg.floor_offset)
        ordered = self.pool.candidates(segs)
        first = ordered if pc.max_objects == 0 else ordered[: pc.max_objects]
        cam = frame.T_world_cam[:3, 3]
        hyps = kept + self.pool.estimate(first, cam, previous, view, limit=len(first), ordered=True)
        self._deferred = (ordered[len(first):], cam, view)
        t4 = time.perf_counter()
        tim["pose"] = t4 - t3
        tim["total"] = t4 - t0
        self.grid = grid
        self.points, self.labels, self.seen_at = state_pts, state_lab, state_seen
        self.hypotheses = tuple(hyps)
        return PerceptionResult(tuple(hyps), points, normals, labels, prev_flag, grid, observed,
                                captured_before, merge, tim, len(self._deferred[0]), unconfirmed)

    def pose_deferred(self, result: PerceptionResult) -> PerceptionResult:
        """``result`` with the segments its round left unposed (beyond ``max_objects``) posed too:
        the Picker calls it when the posed parts hold no predicted success. Same result when none
        were left."""
        segs, cam, view = self._deferred
        if not segs:
            return result
        t0 = time.perf_counter()
        more = self.pool.estimate(segs, cam, (), view, limit=len(segs), ordered=True)
        self._deferred = ([], cam, view)
        self.hypotheses = self.hypotheses + tuple(more)
        tim = dict(result.timings)
        tim["pose_deferred"] = time.perf_counter() - t0
        return dc_replace(result, hypotheses=self.hypotheses, timings=tim, deferred=0)

    def mark_executed(self) -> None:
        """A pick was executed: parts may have moved, so a segment is posed again only once a
        later frame has seen it (its points carried over from before are not trusted as a part)."""
        self.executed_at = self.frames

    def forget(self, hypothesis: ObjectHypothesis) -> None:
        """The part of ``hypothesis`` was picked: its segment's points leave the merged memory and
        its pose the hypotheses (a wall may hide the spot from the next view, and the kept points
        would otherwise come back as a ghost)."""
        keep = self.labels != hypothesis.segment
        self.points, self.labels, self.seen_at = self.points[keep], self.labels[keep], self.seen_at[keep]
        self.hypotheses = tuple(h for h in self.hypotheses if h.segment != hypothesis.segment)
