"""Which kind of part a segment is, in a bin that holds several (``scene.parts``).

:class:`IdentifyingPool` has the :class:`~binpick.perception.pose.PosePool` interface
(``candidates``, ``estimate``, ``close``) over one pool per kind:

1. **Pre-filter** (cheap, no registration): a kind is a candidate for a segment only when that
   kind's own gate accepts it (:meth:`PosePool.candidates`: the bounding box of a box or cylinder,
   or no larger than the part); a segment no kind accepts is not a part.
2. **Reuse first**: the kind of the previous pose nearest the segment is tried first, and a
   previous pose the segment still lies on is carried over with its kind (the reuse test is the
   kind's own, :meth:`PoseEstimator.reuse_check`).
3. **Pose every candidate kind** with its existing estimator and keep the one that verifies best
   (the kinds a fast path poses first: a box's or cylinder's segment that matches its bounding box;
   then meshes, then built-ins on the general path, a part on its end; once a pose scores
   ``perception.identify_accept``, the kinds only the general path could pose are not tried: a
   60 x 30 mm block's segment fits inside a T-bracket too, and the built-ins' general path took
   1.3-1.4 s on a T-bracket's segment):
   ``score = fitness - visible-surface violation`` (:meth:`PoseEstimator.visible_surface_violation`
   on the frame's measured depth, ``verify_slack_px``). Fitness says how many of the segment's
   points lie on the posed model; the violation how much of the posed model the sensor saw
   through, or lies below the floor: a box posed on a cylinder's mantle overhangs it where the
   mantle falls away, a cylinder posed on a box's flat top sinks its lower half into the floor.
4. The lead over the runner-up kind is the hypothesis' ``identity_margin`` (None: one kind was
   posed), reported in the records. The RMS error decides only between equal scores: as the
   decider it chose worse (3-kind piles, ``benchmarks/mixed.py --quick``: the RMS error alone
   right 23 of 27 times, the score with the RMS error deciding leads under 0.05 24, and one of
   its 3 errors was such a lead, a cylinder taken for a block).

The planner never sees which kind a part truly is; experiments score the identification against
the simulator's truth (:func:`identification_counts`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from binpick.config import PerceptionConfig
from binpick.parts import Part
from binpick.perception.pose import FreeSpace, PosePool, SegmentInput
from binpick.types import ObjectHypothesis


class IdentifyingPool:
    """Pose estimation of one cycle's segments in a mixed bin (see the module doc): one
    :class:`PosePool` per kind of ``parts``. Use as a context manager (or call :meth:`close`)."""

    #: the score subtracts the visible-surface violation; False scores by fitness alone (the
    #: baseline benchmarks/mixed.py measures against)
    use_violation = True

    def __init__(self, parts: Sequence[Part], pcfg: PerceptionConfig, workers: int | None = None,
                 backend: str | None = None) -> None:
        self.parts = tuple(parts)
        self.pcfg = pcfg
        self.pools = tuple(PosePool(p, pcfg, workers, backend) for p in self.parts)
        self.part = self.parts[0]
        self._kinds: dict[int, tuple[int, ...]] = {}  # segment label -> indices of the kinds its gates let by

    def close(self) -> None:
        for pool in self.pools:
            pool.close()

    def __enter__(self) -> IdentifyingPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def kinds_for(self, label: int) -> tuple[str, ...]:
        """The kinds whose gates let segment ``label`` by (set by :meth:`candidates`)."""
        return tuple(self.parts[k].name for k in self._kinds.get(label, ()))

    def candidates(self, segments: list[SegmentInput]) -> list[SegmentInput]:
        """The ``segments`` some kind's gate lets by, best candidates first: the top layer first (in
        steps of the thinnest kind's smallest extent), then larger segments first (the order of
        :meth:`PosePool.candidates`)."""
        accepted = [{s.label for s in pool.candidates(segments)} for pool in self.pools]
        layer = max(min(float(pool.estimator.sorted_extents[-1]) for pool in self.pools), 1e-3)
        out = []
        self._kinds = {}
        for s in segments:
            ks = tuple(k for k, acc in enumerate(accepted) if s.label in acc)
            if not ks:
                continue
            self._kinds[s.label] = ks
            top = float(np.percentile(s.points[:, 2], 95)) if len(s.points) else 0.0
            out.append((-round(top / layer), -len(s.points), s.label, s))
        return [t[-1] for t in sorted(out, key=lambda t: t[:3])]

    def estimate(self, segments: list[SegmentInput], camera: NDArray[np.floating],
                 previous: list[ObjectHypothesis] | tuple[ObjectHypothesis, ...] = (),
                 view: FreeSpace | None = None, limit: int | None = None,
                 ordered: bool = False) -> list[ObjectHypothesis]:
        """Hypotheses, each with the kind it was identified as (``part``) and its
        ``identity_margin``, for ``segments`` (the first ``limit`` of :meth:`candidates`; default
        ``max_objects``, 0 = all; ``ordered``: ``segments`` already are such a list)."""
        cam = np.asarray(camera, dtype=np.float64)
        cands = list(segments) if ordered else self.candidates(segments)
        n = self.pcfg.max_objects if limit is None else limit
        if n:
            cands = cands[:n]
        prev = list(previous)
        out = []
        for s in cands:
            h = self._identify(s, cam, prev, view)
            if h is None:
                continue
            if h.reused:  # a previous pose is carried over once
                prev = [p for p in prev
                        if not (p.part == h.part and np.array_equal(p.T_world_obj, h.T_world_obj))]
            out.append(h)
        return out

    def _identify(self, s: SegmentInput, cam: NDArray[np.float64], previous: list[ObjectHypothesis],
                  view: FreeSpace | None) -> ObjectHypothesis | None:
        """The hypothesis of the kind segment ``s`` verifies best as (module doc), or None."""
        kinds = self._kinds.get(s.label, ())
        centre = s.current_view()[0].mean(axis=0)
        near: dict[str, float] = {}  # kind -> distance of its nearest previous pose
        for h in previous:
            near[h.part] = min(near.get(h.part, np.inf), float(np.linalg.norm(h.T_world_obj[:3, 3] - centre)))
        general = {k: bool(self.pools[k].general_path(s.label)) for k in kinds}
        kinds = tuple(sorted(kinds, key=lambda k: (general[k], self.parts[k].kind != "mesh",
                                                   near.get(self.parts[k].name, np.inf))))
        posed: list[tuple[float, float, ObjectHypothesis]] = []
        for k in kinds:
            if general[k] and posed and posed[0][0] >= self.pcfg.identify_accept:
                continue  # a pose verified well already: no (further) general-path search
            got = self.pools[k].estimate([s], cam, previous, view, limit=1, ordered=True)
            if not got:
                continue
            h = got[0]
            if h.reused:  # the kind and margin it was identified with
                was = [p for p in previous
                       if p.part == h.part and np.array_equal(p.T_world_obj, h.T_world_obj)]
                return replace(h, identity_margin=was[0].identity_margin) if was else h
            est = self.pools[k].estimator
            score = h.fitness - (est.visible_surface_violation(h.T_world_obj, view, self.pcfg.verify_slack_px)
                                 if self.use_violation else 0.0)
            posed.append((score, h.rmse, h))
            posed.sort(key=lambda t: (-t[0], t[1]))  # best first: the accept test reads posed[0]
        if not posed:
            return None
        if len(posed) == 1:
            return posed[0][2]
        return replace(posed[0][2], identity_margin=round(float(posed[0][0] - posed[1][0]), 4))


def identification_counts(identified: Sequence[str], truth: Sequence[str]) -> dict[str, object]:
    """EVALUATION ONLY. Identified kinds against the true kinds of the same parts (pairs, e.g. the
    hypotheses matched to true parts, or each executed pick's target): ``right``, ``wrong``,
    ``accuracy`` (None without pairs) and ``confusion`` ``{true: {identified: n}}``."""
    right = sum(a == b for a, b in zip(identified, truth, strict=True))
    conf: dict[str, dict[str, int]] = {}
    for a, b in zip(identified, truth, strict=True):
        conf.setdefault(b, {}).setdefault(a, 0)
        conf[b][a] += 1
    n = len(truth)
    return {"right": int(right), "wrong": int(n - right), "accuracy": round(right / n, 4) if n else None,
            "confusion": conf}
