"""The per-cycle entry point of pose estimation: :class:`PosePool` over :class:`SegmentInput`.

The pool orders a cycle's segments (:meth:`PosePool.candidates`: the top layer first, a box's or
cylinder's segment that fails the gate but fits inside the part sent to the general path, which
with ``fast_first`` tries its fast path first), reuses
the previous poses a segment still shows and estimates the others.

Parallelism: ``workers > 1`` runs segments on a persistent pool (``parallel_backend``: processes,
or threads as a control). Open3D's ICP holds the GIL, so threads cannot scale; and a pose costs
about 1-3 ms, so a process pool's hand-over costs as much as it saves: measured in
``benchmarks/pose_timing.py`` on 2 shared cores, neither pool beat one worker (0.8-1.0x), and the
default is ``workers = 1``.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from binpick.config import PerceptionConfig
from binpick.parts import Part
from binpick.perception.pose.estimator import PoseEstimator
from binpick.perception.pose.verify import FreeSpace
from binpick.types import FloatArray, ObjectHypothesis


@dataclass(frozen=True)
class SegmentInput:
    """What pose estimation needs of one segment.

    label: segment label; points: ``(n, 3)`` world metres; normals: ``(n, 3)`` (zeros where unknown);
    current: ``(n,)`` True for points of the current frame (False: carried over by Algorithm 1).
    Reuse is judged on the current points only, so carried-over points cannot vouch for themselves.
    """

    label: int
    points: FloatArray
    normals: FloatArray
    current: NDArray[np.bool_] | None = None

    def current_view(self) -> tuple[FloatArray, FloatArray]:
        """Points and normals seen in the current frame (all when ``current`` is None or empty)."""
        if self.current is None or not self.current.any():
            return self.points, self.normals
        return self.points[self.current], self.normals[self.current]


_WORKER: PoseEstimator | None = None


def _init_worker(part: Part, pcfg: PerceptionConfig) -> None:
    global _WORKER
    _WORKER = PoseEstimator(part, pcfg)


def _work(args: tuple[int, FloatArray, FloatArray, FloatArray, FreeSpace | None, bool],
          ) -> tuple[int, FloatArray | None, float, float]:
    label, P, N, cam, view, general = args
    assert _WORKER is not None
    r = _WORKER.estimate(P, N, cam, view, general)
    if r is None:
        return label, None, 0.0, np.inf
    return label, r[0], r[1], r[2]


class PosePool:
    """Pose estimation of one cycle's segments, serial or on a persistent pool of ``workers``.

    Use as a context manager (or call :meth:`close`) so worker processes are ended.
    """

    def __init__(self, part: Part, pcfg: PerceptionConfig, workers: int | None = None,
                 backend: str | None = None) -> None:
        self.part = part
        self.pcfg = pcfg
        self.estimator = PoseEstimator(part, pcfg)
        self._general: dict[int, bool] = {}  # segment label -> general path (set by candidates())
        self.workers = pcfg.workers if workers is None else int(workers)
        self.backend = pcfg.parallel_backend if backend is None else backend
        self._pool: cf.Executor | None = None
        if self.workers > 1:
            if self.backend == "thread":
                self._pool = cf.ThreadPoolExecutor(self.workers)
                global _WORKER
                _WORKER = self.estimator
            else:
                ctx = mp.get_context("forkserver")
                self._pool = cf.ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_init_worker,
                                                    initargs=(part, pcfg))
                list(self._pool.map(_noop, range(self.workers)))  # start the workers now

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> PosePool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def general_path(self, label: int) -> bool | None:
        """Whether segment ``label`` goes to the general path (True) or its kind's fast path (False),
        as the last :meth:`candidates` decided; None when its gate refused it."""
        return self._general.get(label)

    def candidates(self, segments: list[SegmentInput]) -> list[SegmentInput]:
        """The ``segments`` that may be one part, best candidates first: segments of at least
        ``min_segment_points`` cells before smaller ones, then the top layer first (the segment's
        highest points in steps of the part's smallest extent: what lies on top is what a pick can
        reach), then larger segments first. A box's or cylinder's segment that fails the
        bounding-box gate (on all its points and on its current view) but is no larger than the part
        (a part on its end, a part partly hidden) goes to the general path (with ``fast_first``
        after its fast path, :meth:`PoseEstimator.estimate`); a mesh's segment must be
        no larger than the part."""
        est = self.estimator
        # The gate sees the merged segment, or else its current view: points carried over from
        # where a part lay before a neighbour's pick pushed it make the merged segment too big,
        # while the current view still shows one part (and is what it is then registered on).
        cur_ok = self.pcfg.pose_from_current
        layer = max(float(est.sorted_extents[-1]), 1e-3)
        # a mesh's segments under min_segment_points cells (segment.min_segment_cells) come after the
        # others, which are parts rather than pieces of one (the built-ins keep no such segments)
        mesh = self.part.kind == "mesh"
        small_points = self.pcfg.min_segment_points * self.pcfg.seg_stride ** 2 if mesh else 0
        out = []
        for s in segments:
            views = [s.points] + ([s.current_view()[0]] if cur_ok and s.current is not None else [])
            if self.part.kind != "mesh" and any(est.bbox_matches(v) for v in views):
                self._general[s.label] = False
            elif any(est.fits_inside(v) for v in views):
                self._general[s.label] = True
            else:
                continue
            top = float(np.percentile(s.points[:, 2], 95)) if len(s.points) else 0.0
            small = len(s.points) < small_points  # a small part's top, or a fragment of a larger one
            out.append((small, -round(top / layer), -len(s.points), s.label, s))
        return [t[-1] for t in sorted(out, key=lambda t: t[:4])]

    def estimate(self, segments: list[SegmentInput], camera: NDArray[np.floating],
                 previous: list[ObjectHypothesis] | tuple[ObjectHypothesis, ...] = (),
                 view: FreeSpace | None = None, limit: int | None = None,
                 ordered: bool = False) -> list[ObjectHypothesis]:
        """Hypotheses for ``segments`` (the first ``limit`` of :meth:`candidates`; default
        ``max_objects``, 0 = all; ``ordered``: ``segments`` already are such a list).

        A segment that lies on a ``previous`` pose's surface reuses it (``reused=True``); the others
        are estimated (in parallel when ``workers > 1``). ``view`` (the frame's depth) lets the
        general path reject hypotheses in seen free space. Poses below ``min_fitness`` give no
        hypothesis.
        """
        cam = np.asarray(camera, dtype=np.float64)
        est = self.estimator
        cands = list(segments) if ordered else self.candidates(segments)
        n = self.pcfg.max_objects if limit is None else limit
        if n:
            cands = cands[:n]
        general = self._general
        out: dict[int, ObjectHypothesis] = {}
        todo: list[SegmentInput] = []
        used: set[int] = set()
        for s in cands:
            hit = None
            cp, cn = s.current_view()
            c = cp.mean(axis=0)
            reach = 0.5 * float(self.estimator.sorted_extents[0])
            for i, h in enumerate(previous):
                if i in used or h.part != self.part.name or np.linalg.norm(h.T_world_obj[:3, 3] - c) > reach:
                    continue
                ok, info = est.reuse_check(cp, cn, h.T_world_obj, cam)
                if ok:
                    hit = i
                    break
            if hit is not None:
                used.add(hit)
                h = previous[hit]
                fit, rmse = info["fitness"], info["rmse"]
                out[s.label] = ObjectHypothesis(self.part.name, h.T_world_obj.copy(), fit, rmse, s.label,
                                                True)
            else:
                todo.append(s)
        args = []
        for s in todo:
            P, N = s.points, s.normals
            if self.pcfg.pose_from_current:
                cp, cn = s.current_view()
                if len(cp) >= self.pcfg.min_segment_points:
                    P, N = cp, cn
            args.append((s.label, P, N, cam, view, general[s.label]))
        if self._pool is None or len(args) <= 1:
            results = [(a[0], *(est.estimate(a[1], a[2], cam, view, a[5]) or (None, 0.0, np.inf)))
                       for a in args]
        else:
            results = list(self._pool.map(_work, args))
        for label, T, fit, rmse in results:
            if T is not None:
                out[label] = ObjectHypothesis(self.part.name, np.asarray(T), float(fit), float(rmse), label,
                                              False)
        return [out[s.label] for s in cands if s.label in out]


def _noop(i: int) -> int:
    return i
