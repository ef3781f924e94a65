"""Merging an earlier segmented cloud into the current one (the paper's Algorithm 1).

For every current point the nearest earlier point is found with a KD-tree; its segment ``t``
counts the current point as ``near(t)`` when closer than ``merge_min_distance`` and as
``far(t)`` otherwise. An earlier segment is merged when ``far/near < merge_threshold``.

``near(i) = 0`` (our rule; the paper leaves it open): nothing now lies on the segment. Then the
occupancy grid, already updated with the current frame, decides: when at least
``free_drop_fraction`` of the cells holding the segment are now FREE (a ray passed through
where it lay) the part was picked or moved and the segment is dropped; otherwise it was merely
unseen (occluded, out of view) and it is kept.

The same rule applies when ``near(i)`` is not zero but below ``merge_min_support`` of the
segment's own point count (ours): a picked part's segment still collects a few "near" points
from the neighbour it touched, which makes far/near tiny and would merge it by the ratio alone.
The stale points then joined that neighbour's segment, which no longer fitted the part and lost
its pose (seen in a bin-clearing run).

Merged earlier points that duplicate a current point (closer than ``merge_min_distance``) are
not added again; only what the current view lacks is carried over.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from binpick.config import PerceptionConfig
from binpick.types import FREE, FloatArray, OccupancyGrid


@dataclass(frozen=True)
class MergeResult:
    """The merged cloud and the per-segment verdicts.

    points: ``(N + K, 3)`` current points followed by the K carried-over earlier points (world, m).
    previous: ``(N + K,)`` bool, True for carried-over points.
    previous_labels: ``(N + K,)`` int, the earlier segment label of carried-over points, -1 for current.
    near, far: ``{earlier label: count}`` of Algorithm 1.
    merged, dropped: earlier labels merged / dropped; reasons: ``{label: "ratio" | "unseen" | "free"}``.
    taken: ``(K,)`` index into the earlier ``prev_points`` of each carried-over point (in order).
    """

    points: FloatArray
    previous: NDArray[np.bool_]
    previous_labels: NDArray[np.int64]
    near: dict[int, int]
    far: dict[int, int]
    merged: tuple[int, ...]
    dropped: tuple[int, ...]
    reasons: dict[int, str]
    taken: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))


def merge_clouds(prev_points: NDArray[np.floating], prev_labels: NDArray[np.integer],
                 cur_points: NDArray[np.floating], pcfg: PerceptionConfig,
                 grid: OccupancyGrid | None = None) -> MergeResult:
    """Algorithm 1: merge the earlier segments ``prev_points (M, 3)``/``prev_labels (M,)`` into
    ``cur_points (N, 3)``. Labels < 0 in ``prev_labels`` (unsegmented points) are ignored.

    ``grid``: the occupancy grid updated with the current frame, for the ``near = 0`` rule; without
    it such segments are kept.
    """
    cur = np.asarray(cur_points, dtype=np.float64).reshape(-1, 3)
    prev = np.asarray(prev_points, dtype=np.float64).reshape(-1, 3)
    lab = np.asarray(prev_labels, dtype=np.int64).reshape(-1)
    if len(lab) != len(prev):
        raise ValueError(f"prev_labels has {len(lab)} entries for {len(prev)} points")
    keep_pts = lab >= 0
    index = np.flatnonzero(keep_pts)
    prev, lab = prev[keep_pts], lab[keep_pts]
    segs = [int(s) for s in np.unique(lab)]
    near = dict.fromkeys(segs, 0)
    far = dict.fromkeys(segs, 0)
    d_prev_to_cur = np.full(len(prev), np.inf)
    if len(prev) and len(cur):
        tree = cKDTree(prev)
        d, k = tree.query(cur, k=1)
        t = lab[k]
        is_near = d < pcfg.merge_min_distance
        nn = np.bincount(np.searchsorted(segs, t[is_near]), minlength=len(segs))
        ff = np.bincount(np.searchsorted(segs, t[~is_near]), minlength=len(segs))
        near = {s: int(nn[i]) for i, s in enumerate(segs)}
        far = {s: int(ff[i]) for i, s in enumerate(segs)}
        d_prev_to_cur, _ = cKDTree(cur).query(prev, k=1, distance_upper_bound=pcfg.merge_min_distance)
    merged: list[int] = []
    dropped: list[int] = []
    reasons: dict[int, str] = {}
    sizes = dict(zip(*np.unique(lab, return_counts=True), strict=True))
    for s in segs:
        if near[s] > 0 and near[s] >= pcfg.merge_min_support * sizes[s]:
            ok = far[s] / near[s] < pcfg.merge_threshold
            reasons[s] = "ratio"
        else:
            ok = not _seen_free(grid, prev[lab == s], pcfg.free_drop_fraction)
            reasons[s] = "unseen" if ok else "free"
        (merged if ok else dropped).append(s)
    take = np.isin(lab, merged) & ~(d_prev_to_cur < pcfg.merge_min_distance)
    pts = np.vstack([cur, prev[take]])
    is_prev = np.r_[np.zeros(len(cur), bool), np.ones(int(take.sum()), bool)]
    plab = np.r_[np.full(len(cur), -1, np.int64), lab[take]]
    return MergeResult(pts, is_prev, plab, near, far, tuple(merged), tuple(dropped), reasons,
                       index[take].astype(np.int64))


def _seen_free(grid: OccupancyGrid | None, points: FloatArray, fraction: float) -> bool:
    """True when at least ``fraction`` of the grid cells holding ``points`` are FREE."""
    if grid is None or len(points) == 0:
        return False
    idx = grid.index_of(points)
    idx = np.unique(idx[grid.inside(idx)], axis=0)
    if len(idx) == 0:
        return False
    free = grid.states[idx[:, 0], idx[:, 1], idx[:, 2]] == FREE
    return bool(free.mean() >= fraction)
