"""Evaluation helpers for experiments and benchmarks only (they take ground truth; the planner
never calls them).

* :func:`match_poses`: each true pose matched to at most one hypothesis (greedy by translation
  error), with translation error (m) and rotation error modulo the part's symmetry (rad).
* :func:`detection_counts`: detected = true parts with a hypothesis within ``t_tol`` and ``r_tol``
  (:func:`found_mask` per part); recall and precision follow.
* :func:`segmentation_errors`: per-point ground-truth instance labels against segment labels;
  a segment is *under-segmented* when two or more parts each give it at least ``min_share`` of its
  points, a part *over-segmented* when two or more segments each hold ``min_share`` of its points.
* :func:`segmented_right`: per true part, whether one segment holds nearly all its points and
  nearly nothing else (the issue's "where the segmentation is right").
* :func:`visible_fractions`: per true part, the share of the pixels it would cover alone that it
  covers in the scene (ray casting the true poses and the bin): how much of it the camera sees.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from binpick.parts import Part
from binpick.types import FloatArray, ObjectHypothesis


@dataclass(frozen=True)
class PoseMatch:
    """One true part matched to a hypothesis (index -1: none)."""

    truth: int
    hypothesis: int
    t_err: float
    r_err: float


def pose_error(part: Part, T_est: NDArray[np.floating], T_true: NDArray[np.floating]) -> tuple[float, float]:
    """(translation error m, rotation error rad modulo the part's symmetry)."""
    t = float(np.linalg.norm(np.asarray(T_est)[:3, 3] - np.asarray(T_true)[:3, 3]))
    r = part.symmetry.rotation_error(np.asarray(T_est)[:3, :3], np.asarray(T_true)[:3, :3])
    return t, r


def match_poses(part: Part | Sequence[Part],
                hypotheses: list[ObjectHypothesis] | tuple[ObjectHypothesis, ...],
                truths: list[FloatArray], max_t: float = 0.03) -> list[PoseMatch]:
    """Greedy one-to-one matching of true poses to hypotheses by translation error below ``max_t``.
    ``part``: the part, or (a mixed bin) each true pose's own part: a hypothesis of another kind is
    matched by translation but has no rotation error to speak of (``r_err`` inf: not detected)."""
    kinds = [part] * len(truths) if isinstance(part, Part) else list(part)
    pairs = []
    for i, T in enumerate(truths):
        for j, h in enumerate(hypotheses):
            t, r = pose_error(kinds[i], h.T_world_obj, T)
            if not isinstance(part, Part) and h.part != kinds[i].name:
                r = np.inf
            if t < max_t:
                pairs.append((t, r, i, j))
    pairs.sort()
    used_t: set[int] = set()
    used_h: set[int] = set()
    out = {}
    for t, r, i, j in pairs:
        if i in used_t or j in used_h:
            continue
        used_t.add(i)
        used_h.add(j)
        out[i] = PoseMatch(i, j, t, r)
    return [out.get(i, PoseMatch(i, -1, np.inf, np.inf)) for i in range(len(truths))]


def detection_counts(matches: list[PoseMatch], n_hypotheses: int, t_tol: float = 0.01,
                     r_tol: float = np.radians(10)) -> dict[str, float]:
    """``{"detected", "truths", "hypotheses", "recall", "precision"}``."""
    det = int(found_mask(matches, t_tol, r_tol).sum())
    n = len(matches)
    return {"detected": det, "truths": n, "hypotheses": n_hypotheses,
            "recall": det / n if n else 1.0, "precision": det / n_hypotheses if n_hypotheses else 1.0}


def found_mask(matches: list[PoseMatch], t_tol: float = 0.01, r_tol: float = np.radians(10),
               ) -> NDArray[np.bool_]:
    """``(len(matches),)`` True for each true part with a hypothesis within ``t_tol`` (m) and
    ``r_tol`` (rad): detected, as :func:`detection_counts` counts."""
    return np.array([m.hypothesis >= 0 and m.t_err < t_tol and m.r_err < r_tol for m in matches], bool)


def truth_labels(part: Part, points: NDArray[np.floating], truths: list[FloatArray],
                 max_distance: float = 0.003) -> NDArray[np.int64]:
    """``(N,)`` index of the true part whose surface each point lies on (``-1``: none within
    ``max_distance``)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(part.mesh.vertices, np.float32)),  # type: ignore[call-overload]
                        o3d.core.Tensor(np.asarray(part.mesh.faces, np.uint32)))  # type: ignore[call-overload]
    P = np.asarray(points, dtype=np.float64)
    if len(P) == 0 or not truths:
        return np.full(len(P), -1, np.int64)
    D = np.empty((len(P), len(truths)))
    for i, T in enumerate(truths):
        q = ((P - T[:3, 3]) @ T[:3, :3]).astype(np.float32)
        D[:, i] = scene.compute_distance(o3d.core.Tensor(q)).numpy()  # type: ignore[call-overload]
    lab = np.argmin(D, axis=1)
    return np.where(D[np.arange(len(P)), lab] < max_distance, lab, -1).astype(np.int64)


def segmentation_errors(labels: NDArray[np.integer], truth: NDArray[np.integer],
                        min_share: float = 0.2) -> dict[str, float]:
    """Under- and over-segmentation counts (see the module doc)."""
    labels = np.asarray(labels)
    truth = np.asarray(truth)
    segs = [s for s in np.unique(labels) if s >= 0]
    parts = [t for t in np.unique(truth) if t >= 0]
    under = 0
    for s in segs:
        tt = truth[(labels == s) & (truth >= 0)]
        if len(tt) == 0:
            continue
        share = np.bincount(tt) / len(tt)
        under += int(np.sum(share >= min_share) >= 2)
    over = 0
    for t in parts:
        ss = labels[(truth == t) & (labels >= 0)]
        if len(ss) == 0:
            continue
        share = np.bincount(ss) / len(ss)
        over += int(np.sum(share >= min_share) >= 2)
    return {"segments": len(segs), "parts": len(parts), "undersegmented": under, "oversegmented": over,
            "undersegmented_fraction": under / len(segs) if segs else 0.0,
            "oversegmented_fraction": over / len(parts) if parts else 0.0}


def segmented_right(labels: NDArray[np.integer], truth: NDArray[np.integer], n_parts: int,
                    share: float = 0.8) -> NDArray[np.bool_]:
    """``(n_parts,)`` True for each true part (index into the truths of :func:`truth_labels`) whose
    points are at least ``share`` in one segment that is at least ``share`` its points; a part with
    no points in any segment is not segmented right."""
    labels = np.asarray(labels)
    truth = np.asarray(truth)
    out = np.zeros(n_parts, bool)
    for t in range(n_parts):
        ss = labels[(truth == t) & (labels >= 0)]
        if len(ss) == 0:
            continue
        s = int(np.bincount(ss).argmax())
        in_s = truth[labels == s]
        out[t] = bool(np.mean(ss == s) >= share and np.mean(in_s == t) >= share)
    return out


def visible_fractions(part: Part, truths: list[FloatArray], K: NDArray[np.floating],
                      T_world_cam: NDArray[np.floating], size: tuple[int, int],
                      occluders: Sequence[tuple[NDArray[np.floating], NDArray[np.integer]]] = (),
                      stride: int = 2) -> FloatArray:
    """``(len(truths),)`` share of the pixels each part at its true pose would cover alone that it
    covers in the scene of all ``truths`` and the ``occluders`` (``(vertices (n, 3), faces (m, 3))``
    world meshes, e.g. the bin), seen by a camera ``K (3, 3)`` at ``T_world_cam (4, 4)`` with an
    image of ``size = (height, width)``; every ``stride``-th pixel in both directions. 1: nothing
    hides it; a part outside the image gets 0."""
    import open3d as o3d

    h, w = size
    vv, uu = np.mgrid[0:h:stride, 0:w:stride]
    d_cam = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones(uu.shape)], -1)
    d_cam = d_cam.reshape(-1, 3)
    d_w = d_cam @ np.asarray(T_world_cam)[:3, :3].T
    rays = o3d.core.Tensor(np.hstack([np.broadcast_to(np.asarray(T_world_cam)[:3, 3], d_w.shape), d_w])  # type: ignore[call-overload]
                           .astype(np.float32))

    def add(scene: o3d.t.geometry.RaycastingScene, V: NDArray[np.floating], F: NDArray[np.integer]) -> int:
        return int(scene.add_triangles(o3d.core.Tensor(np.asarray(V, np.float32)),  # type: ignore[call-overload]
                                       o3d.core.Tensor(np.asarray(F, np.uint32))))  # type: ignore[call-overload]

    V0 = np.asarray(part.mesh.vertices)
    F0 = np.asarray(part.mesh.faces)
    scene = o3d.t.geometry.RaycastingScene()
    for V, F in occluders:
        add(scene, V, F)
    ids = [add(scene, V0 @ np.asarray(T)[:3, :3].T + np.asarray(T)[:3, 3], F0) for T in truths]
    first = scene.cast_rays(rays)["geometry_ids"].numpy()
    out = np.zeros(len(truths))
    for i, T in enumerate(truths):
        alone = o3d.t.geometry.RaycastingScene()
        add(alone, V0 @ np.asarray(T)[:3, :3].T + np.asarray(T)[:3, 3], F0)
        n = int(np.isfinite(alone.cast_rays(rays)["t_hit"].numpy()).sum())
        out[i] = float(np.sum(first == ids[i]) / n) if n else 0.0
    return out
