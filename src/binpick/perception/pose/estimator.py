"""Per-segment pose estimation of one part: :class:`PoseEstimator`, the gates, reuse and the
choice of path.

For each segment whose bounding box matches the part's (``bbox_tolerance``):

* **Reuse** (Section 5): when the segment's current points lie on the surface of a pose
  estimated in the previous trial (median distance below 0.6 ``reuse_distance``), and moreover
  the cheap initial guess agrees with that pose (boxes, cylinders: a part turned in place still
  lies on its old top plane) or, for meshes, the segment covers the pose's camera-facing surface
  (98 % of its model points within ``reuse_distance``), the pose is carried over unchanged.
* **Paths.** Boxes and cylinders take their fast paths (:mod:`~binpick.perception.pose.box`,
  :mod:`~binpick.perception.pose.cylinder`): their guesses, then ICP, the best candidate by
  fitness (less the visible-surface violation where there are several guesses and the frame's
  depth is given), then RMS error; when its fitness is below ``min_fitness`` FPFH + RANSAC global
  registration is tried as a fallback. With ``translation_from_guess`` boxes and cylinders refined
  by ICP keep the guess' position (ICP cannot hold a flat face or a mantle along itself) and take
  ICP's rotation. Other meshes take the general path (:mod:`~binpick.perception.pose.general`), and
  so does a box or cylinder segment that fails its gate but is no larger than the part (a part on
  its end, partly hidden or tilted): for a box, with ``fast_first``, only when its fast-path pose
  does not verify against the frame's depth (:meth:`PoseEstimator.fast_verified`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from binpick.geometry import make_pose
from binpick.perception.cloud import voxel_downsample
from binpick.perception.pose.box import BoxPath
from binpick.perception.pose.cylinder import CylinderPath
from binpick.perception.pose.general import GeneralPath
from binpick.perception.pose.geom import principal_extents
from binpick.perception.pose.verify import FreeSpace
from binpick.types import FloatArray

#: ``perception.fast_first``: a box's fast-path pose of a segment that failed the gate stands when
#: its visible-surface violation (no slack) is at most this (ours, measured on 30-part deep piles
#: and 9-part tray piles, seeds 900-905, 86 box and cylinder segments: every fast pose at or under
#: 0.03 was within 5 mm / 10 deg of the truth, wrong ones had 0.09-0.93, but one cylinder at 0.04)
FAST_FIRST_VIOLATION = 0.03


class PoseEstimator(BoxPath, CylinderPath, GeneralPath):
    """Estimates poses of one part from segments (stateless apart from caches of the model): the
    model (:class:`~binpick.perception.pose.model.PoseModel`) with every path's methods."""

    # ---- gates -----------------------------------------------------------------------------
    def fits_inside(self, points: NDArray[np.floating]) -> bool:
        """True when the segment's principal extents are no larger than the part's (within
        ``bbox_tolerance``): it can show one part in some resting pose, a part on its end included."""
        p = np.asarray(points)
        if len(p) < 10:
            return False
        ext = principal_extents(p)
        return bool(np.all(ext[:2] <= (1 + self.pcfg.bbox_tolerance) * self.sorted_extents[:2]))

    def bbox_matches(self, points: NDArray[np.floating]) -> bool:
        """True when the segment's two largest principal extents match the part's two largest."""
        p = np.asarray(points)
        if len(p) < 10:
            return False
        c = p.mean(0)
        _w, V = np.linalg.eigh(np.cov((p - c).T))
        q = (p - c) @ V[:, ::-1]
        ext = np.sort(q.max(0) - q.min(0))[::-1]
        tol = self.pcfg.bbox_tolerance
        rel = np.abs(ext[:2] - self.sorted_extents[:2]) / self.sorted_extents[:2]
        return bool(np.all(rel <= tol))

    def reuse_check(self, points: NDArray[np.floating], normals: NDArray[np.floating] | None,
                    T: NDArray[np.floating], camera: NDArray[np.floating],
                    ) -> tuple[bool, dict[str, float]]:
        """Whether the segment still shows the part at ``T`` (the reuse criterion, module doc), and
        the figures it was judged on (metres, degrees; cheapest test first, missing once failed).

        The paper's test (the segment's points lie on the posed surface: median distance below
        0.6 ``reuse_distance``) is blind to a part turned or slid a few mm in its own plane under
        sensor noise. So for boxes and cylinders the cheap initial guess (no ICP) must also agree
        with ``T`` within ``reuse_distance`` and ``reuse_angle_deg``; for other meshes the converse
        test must pass instead (98 % of the posed model's camera-facing points within
        ``reuse_distance`` of the segment). ``info`` also holds fitness and rmse on the subsample.
        """
        from scipy.spatial import cKDTree

        P = np.asarray(points)
        r = self.pcfg.reuse_distance
        info: dict[str, float] = {}
        if len(P) < 10:
            return False, info
        cam = np.asarray(camera, dtype=np.float64)
        d = self.surface_distance(P[:: max(1, len(P) // 400)], T)
        info["median"] = float(np.median(d))
        if info["median"] >= 0.6 * r:
            return False, info
        g = self._quick_guess(P, normals, cam)
        if g is not None:
            info["guess_t"] = float(np.linalg.norm(g[:3, 3] - T[:3, 3]))
            info["guess_deg"] = float(np.degrees(self.part.symmetry.rotation_error(g[:3, :3], T[:3, :3])))
            if info["guess_t"] >= r or info["guess_deg"] >= self.pcfg.reuse_angle_deg:
                return False, info
        inl = d < self.pcfg.inlier_distance
        info["fitness"] = float(inl.mean())
        info["rmse"] = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else np.inf
        if g is not None:
            return True, info
        mp = self.model_points @ T[:3, :3].T + T[:3, 3]
        mn = self.model_normals @ T[:3, :3].T
        view = cam - mp
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        facing = np.einsum("ij,ij->i", mn, view) > np.cos(np.radians(35))
        if facing.any():
            cover, _ = cKDTree(P).query(mp[facing], k=1)
            info["cover"] = float(np.percentile(cover, 98))
            if info["cover"] >= r:
                return False, info
        return True, info

    def reusable(self, points: NDArray[np.floating], normals: NDArray[np.floating] | None,
                 T: NDArray[np.floating], camera: NDArray[np.floating]) -> bool:
        """True when the segment still shows the part at ``T`` (see :meth:`reuse_check`)."""
        return self.reuse_check(points, normals, T, camera)[0]

    def _quick_guess(self, P: FloatArray, normals: NDArray[np.floating] | None,
                     cam: FloatArray) -> FloatArray | None:
        if self.part.kind == "box" and normals is not None:
            g = self.box_guess(P, np.asarray(normals), cam)
            return g[0] if g else None
        if self.part.kind == "cylinder" and len(P) >= 10:
            return self.cyl_guess(P, cam, normals)[0]
        return None

    # ---- initial guesses -------------------------------------------------------------------
    def _pca_guesses(self, P: FloatArray) -> list[FloatArray]:
        c = P.mean(0)
        _w, V = np.linalg.eigh(np.cov((P - c).T))
        S = V[:, ::-1]
        out: list[FloatArray] = []
        for sx in (1, -1):
            for sy in (1, -1):
                D = np.diag([sx, sy, sx * sy * np.linalg.det(S) * np.linalg.det(self.model_axes)])
                R = S @ D @ self.model_axes.T
                if any(self.part.symmetry.rotation_error(R, T[:3, :3]) < 1e-3 for T in out):
                    continue  # the same guess modulo the part's symmetry
                out.append(make_pose(R, c - R @ self.model_center))
        return out

    # ---- refinement ------------------------------------------------------------------------
    def estimate(self, points: NDArray[np.floating], normals: NDArray[np.floating] | None,
                 camera: NDArray[np.floating], view: FreeSpace | None = None,
                 general: bool = False) -> tuple[FloatArray, float, float] | None:
        """Pose ``T_world_obj (4, 4)``, fitness and rmse of the part from one segment, or None.

        points: ``(n, 3)`` world metres; normals: ``(n, 3)`` patch normals towards the camera (or
        None); camera: ``(3,)`` camera position; view: the frame's measured depth, for the
        free-space test of the general path. ``general=True`` takes the general path for a box or
        cylinder too (a segment its fast path's gate refused, e.g. a part standing on its end).
        """
        P = np.asarray(points, dtype=np.float64)
        if len(P) < 10:
            return None
        cam = np.asarray(camera, dtype=np.float64)
        if self.part.kind == "mesh":
            return self.estimate_general(P, cam, view)
        if general:
            if self.pcfg.fast_first and view is not None and self.part.kind == "box":
                fast = self.estimate_fast(P, normals, cam, view)
                if fast is not None and self.fast_verified(fast[0], view):
                    return fast
            return self.estimate_general(P, cam, view)
        return self.estimate_fast(P, normals, cam, view)

    def fast_verified(self, T: NDArray[np.floating], view: FreeSpace) -> bool:
        """Whether a fast-path pose of a segment that failed the bounding-box gate may stand: its
        visible-surface violation against the frame's depth, without slack, is at most
        ``FAST_FIRST_VIOLATION`` (a face pose whose hidden part was put where the sensor saw the
        floor or a neighbour overhangs the measured outline)."""
        return self.visible_surface_violation(T, view, 0) <= FAST_FIRST_VIOLATION

    def estimate_fast(self, P: FloatArray, normals: NDArray[np.floating] | None,
                       cam: FloatArray, view: FreeSpace | None = None,
                       ) -> tuple[FloatArray, float, float] | None:
        """The built-ins' path: face / mantle guesses (boxes, cylinders), ICP, FPFH fallback. Where
        there are several guesses (a cylinder lying or standing) and the frame's depth is given, each
        is judged by its fitness less its visible-surface violation: a cylinder laid down where it
        stands overhangs the measured outline."""
        o3d = self._o3d
        kind = self.part.kind
        if kind == "box" and normals is not None:
            floor_z = view.floor_z if view is not None else None
            guesses = self.box_guess(P, np.asarray(normals), cam, floor_z) or self._pca_guesses(P)
        elif kind == "cylinder":
            guesses = self.cyl_guess(P, cam, normals)
        else:
            guesses = self._pca_guesses(P)
        Pd = voxel_downsample(P, self.pcfg.icp_voxel)
        if kind == "box" and self.pcfg.box_refine == "face" and guesses:
            fit, rmse = self.score(Pd, guesses[0])
            if fit >= self.pcfg.min_fitness:
                return self.hold_by_side_faces(P, np.asarray(normals), cam, Pd, (guesses[0], fit, rmse))
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(Pd))
        best: tuple[FloatArray, float, float] | None = None
        judge = view is not None and len(guesses) > 1
        best_key = (-np.inf, -np.inf)
        for T0 in guesses:
            T = self.icp(src, T0)
            if self.pcfg.translation_from_guess and kind in ("box", "cylinder"):
                # ICP cannot hold a flat face or a mantle along itself; the guess' extents can.
                T[:3, 3] = T0[:3, 3]
            fit, rmse = self.score(Pd, T)
            key = (fit - (self.visible_surface_violation(T, view) if judge else 0.0), -rmse)
            if best is None or key > best_key:
                best, best_key = (T, fit, rmse), key
        if best is None or best[1] < self.pcfg.min_fitness:
            Tg = self.fpfh(src, Pd)
            if Tg is not None:
                T = self.icp(src, Tg)
                fit, rmse = self.score(Pd, T)
                if best is None or fit > best[1]:
                    best = (T, fit, rmse)
        if best is None or best[1] < self.pcfg.min_fitness:
            return None
        return best
