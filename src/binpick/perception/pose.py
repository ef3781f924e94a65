"""Per-segment pose estimation: bounding-box gate, reuse, initial guess, point-to-plane ICP.

For each segment whose bounding box matches the part's (``bbox_tolerance``):

* **Reuse** (Section 5): when the segment's current points lie on the surface of a pose
  estimated in the previous trial (median distance below 0.6 ``reuse_distance``), and moreover
  the cheap initial guess agrees with that pose (boxes, cylinders: a part turned in place still
  lies on its old top plane) or, for meshes, the segment covers the pose's camera-facing surface
  (98 % of its model points within ``reuse_distance``), the pose is carried over unchanged.
* **Initial guess.** Boxes: the dominant face (the largest cluster of patch normals, then a
  least-squares plane through the points near it) gives the face normal; the face's in-plane
  moments give its axes, and its extent, matched against the box's faces, tells which box axis
  is which; the face centre comes from the extent, anchored on the edge facing the camera when
  the far edge is hidden. Cylinders: the axis is the direction of least variance of the mantle's
  normals (the principal axis of the segment to start), the extent along it gives the centre
  along the axis, and a least-squares circle of the known radius the centre across it.
  Other meshes: principal axes of segment and model in every sign combination that is distinct
  modulo the part's symmetry.
* **Refinement.** Open3D point-to-plane ICP of the downsampled segment against a model cloud
  with normals. The best candidate by fitness, then RMS error, wins; when its fitness is below
  ``min_fitness`` FPFH + RANSAC global registration is tried as a fallback. Boxes with
  ``box_refine = "face"`` (default) keep the face-based pose when it scores at least
  ``min_fitness``: measured on the simulator's sensor (ragged edges, lateral noise) ICP turned
  a box's yaw by a median 2.1 degrees (p90 4.6) with little but its top face to hold, while the
  face moments gave 0.7 degrees; ICP remains the fallback. With ``translation_from_guess`` boxes
  and cylinders refined by ICP keep the guess' position (ICP cannot hold a flat face or a mantle
  along itself) and take ICP's rotation.

Fitness and RMS error are measured against the exact posed mesh (Open3D ``RaycastingScene``
distances): fitness = fraction of segment points within ``inlier_distance``.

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
from binpick.geometry import invert, make_pose
from binpick.parts import Part
from binpick.perception.cloud import voxel_downsample
from binpick.types import FloatArray, ObjectHypothesis

#: boxes seen obliquely (:meth:`PoseEstimator._hold_by_side_faces`), all ours, measured on 42 deg views:
#: the top face more than this far from facing the camera, deg
SIDE_FACE_TILT_DEG = 20.0
#: points whose normals lie within 30 deg of a box axis for its side face to count as seen
SIDE_FACE_POINTS = 30
#: the corrected pose is kept unless its fitness is lower than the face pose's by more than this
SIDE_FACE_FITNESS_LOSS = 0.02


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


def _rotation_about(axis: NDArray[np.floating]) -> FloatArray:
    """Any rotation whose first column is the unit ``axis (3,)``."""
    x = np.asarray(axis, dtype=np.float64)
    x = x / np.linalg.norm(x)
    h = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(h, x)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


class PoseEstimator:
    """Estimates poses of one part from segments (stateless apart from caches of the model)."""

    def __init__(self, part: Part, pcfg: PerceptionConfig) -> None:
        import open3d as o3d

        self.part = part
        self.pcfg = pcfg
        rng = np.random.default_rng(0)  # model sampling only: fixed, deterministic
        area = float(part.mesh.area)
        n = int(np.clip(4 * area / pcfg.model_voxel ** 2, 2000, 40000))
        pts, fid = _sample(part, n, rng)
        model = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        model.normals = o3d.utility.Vector3dVector(np.asarray(part.mesh.face_normals)[fid])
        self.model = model.voxel_down_sample(pcfg.model_voxel)
        self.model_points = np.asarray(self.model.points)
        self.model_normals = np.asarray(self.model.normals)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.asarray(part.mesh.vertices, np.float32)),  # type: ignore[call-overload]
                                 o3d.core.Tensor(np.asarray(part.mesh.faces, np.uint32)))  # type: ignore[call-overload]
        self._o3d = o3d
        ext = np.sort(part.extents)[::-1]
        self.sorted_extents = ext
        c = self.model_points.mean(0)
        _w, V = np.linalg.eigh(np.cov((self.model_points - c).T))
        self.model_axes = V[:, ::-1]
        self.model_center = c

    # ---- scoring ---------------------------------------------------------------------------
    def surface_distance(self, points: NDArray[np.floating], T_world_obj: NDArray[np.floating]) -> FloatArray:
        """``(n,)`` distances (m) of world ``points (n, 3)`` to the part's surface at ``T_world_obj``."""
        if len(points) == 0:
            return np.zeros(0)
        q = (np.asarray(points) - T_world_obj[:3, 3]) @ T_world_obj[:3, :3]
        d = self.scene.compute_distance(self._o3d.core.Tensor(q.astype(np.float32)))  # type: ignore[call-overload]
        return d.numpy().astype(np.float64)

    def score(self, points: NDArray[np.floating], T: NDArray[np.floating]) -> tuple[float, float]:
        """(fitness, rmse) of ``points`` against the posed part (see module doc)."""
        d = self.surface_distance(points, T)
        if len(d) == 0:
            return 0.0, np.inf
        inl = d < self.pcfg.inlier_distance
        fit = float(inl.mean())
        rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else np.inf
        return fit, rmse

    # ---- gates -----------------------------------------------------------------------------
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
            g = self._box_guess(P, np.asarray(normals), cam)
            return g[0] if g else None
        if self.part.kind == "cylinder" and len(P) >= 10:
            return self._cyl_guess(P, cam, normals)[0]
        return None

    # ---- initial guesses -------------------------------------------------------------------
    def _box_guess(self, P: FloatArray, Nrm: FloatArray, camera: FloatArray) -> list[FloatArray]:
        good = np.linalg.norm(Nrm, axis=1) > 0.5
        if good.sum() < 10:
            return []
        Ng = Nrm[good]
        cand = Ng[:: max(1, len(Ng) // 40)]
        votes = (cand @ Ng.T > np.cos(np.radians(15))).sum(1)
        n = cand[int(np.argmax(votes))]
        inl = Ng @ n > np.cos(np.radians(15))
        n = Ng[inl].mean(0)
        n /= np.linalg.norm(n)
        Pg = P[good]
        o_face = np.median(Pg[inl], axis=0)
        h = (P - o_face) @ n
        face = P[np.abs(h) < 0.003]  # by plane distance: keeps the edge pixels whose normals bend
        if len(face) < 10:
            return []
        for _ in range(2):  # refine the plane by a least-squares fit to the face points
            fc = face.mean(0)
            _w, Vf = np.linalg.eigh(np.cov((face - fc).T))
            nf = Vf[:, 0] * np.sign(Vf[:, 0] @ n)
            if nf @ n < np.cos(np.radians(10)):
                break
            n = nf
            face2 = P[np.abs((P - fc) @ n) < 0.003]
            if len(face2) < 10:
                break
            face = face2
        if np.dot(camera - face.mean(0), n) < 0:
            n = -n
        R0 = _rotation_about(n)
        e1, e2 = R0[:, 1], R0[:, 2]
        q = np.c_[(face - face.mean(0)) @ e1, (face - face.mean(0)) @ e2]
        _w, V = np.linalg.eigh(np.cov(q.T))
        u2 = V[:, 1]
        u = u2[0] * e1 + u2[1] * e2
        v = np.cross(n, u)
        o = face.mean(0)
        pu, pv = (face - o) @ u, (face - o) @ v
        ext_u, ext_v = pu.max() - pu.min(), pv.max() - pv.min()
        dims = np.asarray(self.part.dims, dtype=np.float64)
        best = None
        for k in range(3):
            a, b = [i for i in range(3) if i != k]
            if dims[a] < dims[b]:
                a, b = b, a
            err = abs(ext_u - dims[a]) + abs(ext_v - dims[b])
            if best is None or err < best[0]:
                best = (err, a, b, k)
        assert best is not None
        _, ia, ib, ik = best
        cam_u, cam_v = (camera - o) @ u, (camera - o) @ v

        def centre(lo: float, hi: float, full: float, cam: float) -> float:
            if (hi - lo) > full - 0.004:
                return 0.5 * (lo + hi)
            return hi - full / 2 if abs(cam - hi) < abs(cam - lo) else lo + full / 2

        cu = centre(pu.min(), pu.max(), dims[ia], cam_u)
        cv = centre(pv.min(), pv.max(), dims[ib], cam_v)
        t = o + cu * u + cv * v - n * dims[ik] / 2
        R = np.zeros((3, 3))
        R[:, ia], R[:, ib], R[:, ik] = u, v, n
        if np.linalg.det(R) < 0:
            R[:, ib] = -v
        return [make_pose(R, t)]

    def _hold_by_side_faces(self, P: FloatArray, Nrm: FloatArray, camera: FloatArray, Pd: FloatArray,
                            face_pose: tuple[FloatArray, float, float]) -> tuple[FloatArray, float, float]:
        """A box pose from its top face (``face_pose``: pose, fitness, rmse), corrected along the
        box axes whose side faces the camera sees.

        Seen obliquely, the top face loses a band at its far edge (a depth jump: edge dropout and
        ragged pixels) but not at its near edge (a crease into a visible side face), so its extent
        centre shifts towards the camera (about 2 mm at 42 deg). Along a box axis with at least
        ``SIDE_FACE_POINTS`` points whose normals lie within 30 deg of it, ICP's position is taken
        (point-to-plane on the side face holds it); the height and the other axes stay the face's.
        Views within ``SIDE_FACE_TILT_DEG`` of facing the top are left alone (both far edges are
        jumps there, so the extents stay centred). ``perception.box_side_faces`` turns it off."""
        T0, fit0, _rmse0 = face_pose
        if not self.pcfg.box_side_faces:
            return face_pose
        R, t0 = T0[:3, :3], T0[:3, 3]
        ray = camera - t0
        ray = ray / max(float(np.linalg.norm(ray)), 1e-12)
        top = R[:, int(np.argmax(np.abs(R.T @ ray)))]  # the box axis most nearly facing the camera
        if np.degrees(np.arccos(min(1.0, abs(float(top @ ray))))) <= SIDE_FACE_TILT_DEG:
            return face_pose
        ok = np.linalg.norm(Nrm, axis=1) > 0.5
        seen = [a for a in range(3) if abs(float(R[:, a] @ top)) < 0.5
                and int((np.abs(Nrm[ok] @ R[:, a]) > np.cos(np.radians(30))).sum()) >= SIDE_FACE_POINTS]
        if not seen:
            return face_pose
        src = self._o3d.geometry.PointCloud(self._o3d.utility.Vector3dVector(Pd))
        T = self._icp(src, T0)
        t = t0.copy()
        for a in seen:
            t += float((T[:3, 3] - t0) @ R[:, a]) * R[:, a]
        T1 = T0.copy()
        T1[:3, 3] = t
        fit, rmse = self.score(Pd, T1)
        return (T1, fit, rmse) if fit >= fit0 - SIDE_FACE_FITNESS_LOSS else face_pose

    def _cyl_guess(self, P: FloatArray, camera: FloatArray,
                   normals: NDArray[np.floating] | None = None) -> list[FloatArray]:
        r, length = float(self.part.dims[0]), float(self.part.dims[1])
        c = P.mean(0)
        _w, V = np.linalg.eigh(np.cov((P - c).T))
        ax = V[:, 2]
        if normals is not None:
            # The mantle's normals are perpendicular to the axis: the axis is the direction of least
            # normal variance (end-face normals, parallel to the axis, left out).
            Nn = np.asarray(normals)
            ok = (np.linalg.norm(Nn, axis=1) > 0.5) & (np.abs(Nn @ ax) < 0.5)
            if ok.sum() > 30:
                _w2, V2 = np.linalg.eigh(Nn[ok].T @ Nn[ok])
                ax = V2[:, 0] * np.sign(V2[:, 0] @ ax)
        s = (P - c) @ ax
        cam_s = (camera - c) @ ax
        lo, hi = s.min(), s.max()
        if hi - lo > length - 0.004:
            mid = 0.5 * (lo + hi)
        else:
            mid = hi - length / 2 if abs(cam_s - hi) < abs(cam_s - lo) else lo + length / 2
        R0 = _rotation_about(ax)
        e1, e2 = R0[:, 1], R0[:, 2]
        q = np.c_[(P - c) @ e1, (P - c) @ e2]
        view = c - camera
        vd = np.array([view @ e1, view @ e2])
        vn = np.linalg.norm(vd)
        cc = q.mean(0) + (vd / vn * r * 0.5 if vn > 1e-9 else 0.0)
        for _ in range(8):  # Gauss-Newton on |q - cc| - r
            dq = q - cc
            dist = np.linalg.norm(dq, axis=1) + 1e-12
            res = dist - r
            J = -dq / dist[:, None]
            step, *_ = np.linalg.lstsq(J, -res, rcond=None)
            cc = cc + step
            if np.linalg.norm(step) < 1e-6:
                break
        t = c + mid * ax + cc[0] * e1 + cc[1] * e2
        return [make_pose(R0, t)]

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
    def _icp(self, src: object, T0: FloatArray) -> FloatArray:
        reg = self._o3d.pipelines.registration
        res = reg.registration_icp(
            src, self.model, self.pcfg.icp_max_distance, invert(T0),
            reg.TransformationEstimationPointToPlane(),
            reg.ICPConvergenceCriteria(relative_fitness=1e-4, relative_rmse=1e-4,
                                       max_iteration=self.pcfg.icp_iterations))
        return invert(np.asarray(res.transformation))

    def _fpfh(self, src: object, P: FloatArray) -> FloatArray | None:
        o3d = self._o3d
        reg = o3d.pipelines.registration
        v = self.pcfg.icp_voxel
        src.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * v, max_nn=30))  # type: ignore[attr-defined]
        f_src = reg.compute_fpfh_feature(src, o3d.geometry.KDTreeSearchParamHybrid(radius=6 * v, max_nn=60))
        f_mod = reg.compute_fpfh_feature(self.model, o3d.geometry.KDTreeSearchParamHybrid(radius=6 * v,
                                                                                           max_nn=60))
        o3d.utility.random.seed(0)
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        res = reg.registration_ransac_based_on_feature_matching(
            src, self.model, f_src, f_mod, True, 2 * v, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnDistance(2 * v)], reg.RANSACConvergenceCriteria(20000, 0.999))
        if res.fitness <= 0:
            return None
        return invert(np.asarray(res.transformation))

    def estimate(self, points: NDArray[np.floating], normals: NDArray[np.floating] | None,
                 camera: NDArray[np.floating]) -> tuple[FloatArray, float, float] | None:
        """Pose ``T_world_obj (4, 4)``, fitness and rmse of the part from one segment, or None.

        points: ``(n, 3)`` world metres; normals: ``(n, 3)`` patch normals towards the camera (or
        None); camera: ``(3,)`` camera position.
        """
        o3d = self._o3d
        P = np.asarray(points, dtype=np.float64)
        if len(P) < 10:
            return None
        cam = np.asarray(camera, dtype=np.float64)
        kind = self.part.kind
        if kind == "box" and normals is not None:
            guesses = self._box_guess(P, np.asarray(normals), cam) or self._pca_guesses(P)
        elif kind == "cylinder":
            guesses = self._cyl_guess(P, cam, normals)
        else:
            guesses = self._pca_guesses(P)
        Pd = voxel_downsample(P, self.pcfg.icp_voxel)
        if kind == "box" and self.pcfg.box_refine == "face" and guesses:
            fit, rmse = self.score(Pd, guesses[0])
            if fit >= self.pcfg.min_fitness:
                return self._hold_by_side_faces(P, np.asarray(normals), cam, Pd, (guesses[0], fit, rmse))
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(Pd))
        best: tuple[FloatArray, float, float] | None = None
        for T0 in guesses:
            T = self._icp(src, T0)
            if self.pcfg.translation_from_guess and kind in ("box", "cylinder"):
                # ICP cannot hold a flat face or a mantle along itself; the guess' extents can.
                T[:3, 3] = T0[:3, 3]
            fit, rmse = self.score(Pd, T)
            if best is None or (fit, -rmse) > (best[1], -best[2]):
                best = (T, fit, rmse)
        if best is None or best[1] < self.pcfg.min_fitness:
            Tg = self._fpfh(src, Pd)
            if Tg is not None:
                T = self._icp(src, Tg)
                fit, rmse = self.score(Pd, T)
                if best is None or fit > best[1]:
                    best = (T, fit, rmse)
        if best is None or best[1] < self.pcfg.min_fitness:
            return None
        return best


def _sample(part: Part, n: int, rng: np.random.Generator) -> tuple[FloatArray, NDArray[np.int64]]:
    import trimesh

    pts, fid = trimesh.sample.sample_surface_even(part.mesh, n, seed=int(rng.integers(2**31)))
    return np.asarray(pts, dtype=np.float64), np.asarray(fid, dtype=np.int64)


# ---- the per-cycle entry point and its pool ---------------------------------------------------

_WORKER: PoseEstimator | None = None


def _init_worker(part: Part, pcfg: PerceptionConfig) -> None:
    global _WORKER
    _WORKER = PoseEstimator(part, pcfg)


def _work(args: tuple[int, FloatArray, FloatArray, FloatArray],
          ) -> tuple[int, FloatArray | None, float, float]:
    label, P, N, cam = args
    assert _WORKER is not None
    r = _WORKER.estimate(P, N, cam)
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

    def estimate(self, segments: list[SegmentInput], camera: NDArray[np.floating],
                 previous: list[ObjectHypothesis] | tuple[ObjectHypothesis, ...] = (),
                 ) -> list[ObjectHypothesis]:
        """Hypotheses for ``segments`` (largest first, at most ``max_objects``).

        A segment that lies on a ``previous`` pose's surface reuses it (``reused=True``); the others
        are estimated (in parallel when ``workers > 1``). Segments failing the bounding-box gate (on
        all their points and on their current view) or ``min_fitness`` give no hypothesis.
        """
        cam = np.asarray(camera, dtype=np.float64)
        est = self.estimator
        # The gate sees the merged segment, or else its current view: points carried over from
        # where a part lay before a neighbour's pick pushed it make the merged segment too big,
        # while the current view still shows one part (and is what it is then registered on).
        cands = [s for s in sorted(segments, key=lambda s: (-len(s.points), s.label))
                 if est.bbox_matches(s.points) or (self.pcfg.pose_from_current and s.current is not None
                                                   and est.bbox_matches(s.current_view()[0]))]
        cands = cands[: self.pcfg.max_objects]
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
            args.append((s.label, P, N, cam))
        if self._pool is None or len(args) <= 1:
            results = [(a[0], *(est.estimate(a[1], a[2], cam) or (None, 0.0, np.inf))) for a in args]
        else:
            results = list(self._pool.map(_work, args))
        for label, T, fit, rmse in results:
            if T is not None:
                out[label] = ObjectHypothesis(self.part.name, np.asarray(T), float(fit), float(rmse), label,
                                              False)
        return [out[s.label] for s in cands if s.label in out]


def _noop(i: int) -> int:
    return i
