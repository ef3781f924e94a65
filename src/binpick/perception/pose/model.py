"""The part's model for pose estimation (:class:`PoseModel`), shared by every path.

Fitness and RMS error are measured against the exact posed mesh (Open3D ``RaycastingScene``
distances): fitness = fraction of segment points within ``inlier_distance``. Refinement is Open3D
point-to-plane ICP of the downsampled segment against the model cloud with normals
(:meth:`PoseModel.icp`), optionally onto the model points facing the camera only; FPFH + RANSAC
(:meth:`PoseModel.fpfh`) is the global fallback.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from binpick.config import PerceptionConfig
from binpick.geometry import invert
from binpick.parts import Part
from binpick.perception.pose.geom import sample_surface, top_view_axis, top_view_extents
from binpick.types import FloatArray


class PoseModel:
    """The part as pose estimation sees it, built once per part: a voxel-downsampled model cloud
    with normals (``model_points``, ``model_normals``: ``(n, 3)``, part frame), the exact mesh for
    distances and rays (an Open3D ``RaycastingScene``), the principal axes and extents, and the
    stable resting poses; with the registrations (ICP, FPFH + RANSAC) and scores every path uses."""

    def __init__(self, part: Part, pcfg: PerceptionConfig) -> None:
        import open3d as o3d

        o3d.utility.set_max_threads(pcfg.open3d_threads)  # 1: the same frame, the same poses
        self.part = part
        self.pcfg = pcfg
        rng = np.random.default_rng(0)  # model sampling only: fixed, deterministic
        area = float(part.mesh.area)
        n = int(np.clip(4 * area / pcfg.model_voxel ** 2, 2000, 40000))
        pts, fid = sample_surface(part, n, rng)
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
        qm = (self.model_points - c) @ self.model_axes
        self.model_extents = qm.max(0) - qm.min(0)  # along the model's principal axes, m
        # General meshes: the part's resting orientations modulo symmetry (most probable first, at most
        # ``max_rest_poses``), and for each the top-view principal angle and anisotropy of the points
        # a camera above would see (upward normals).
        Ts, probs = part.resting_poses
        self.rest_rotations = np.asarray(Ts[: pcfg.max_rest_poses, :3, :3])
        self.rest_heights = np.asarray(Ts[: pcfg.max_rest_poses, 2, 3])  # part origin above the floor
        self.rest_probabilities = np.asarray(probs[: pcfg.max_rest_poses])
        self.rest_angles: list[tuple[float, float]] = []
        for R in self.rest_rotations:
            q = self.model_points @ R.T
            up = (self.model_normals @ R.T)[:, 2] > 0.3
            self.rest_angles.append(top_view_axis(q[up] if up.sum() >= 10 else q))
        self.rest_extents = [top_view_extents(self.model_points @ R.T) for R in self.rest_rotations]

    # ---- scoring ---------------------------------------------------------------------------
    def surface_distance(self, points: NDArray[np.floating], T_world_obj: NDArray[np.floating]) -> FloatArray:
        """``(n,)`` distances (m) of world ``points (n, 3)`` to the part's surface at ``T_world_obj``."""
        if len(points) == 0:
            return np.zeros(0)
        q = (np.asarray(points) - T_world_obj[:3, 3]) @ T_world_obj[:3, :3]
        d = self.scene.compute_distance(self._o3d.core.Tensor(q.astype(np.float32)))  # type: ignore[call-overload]
        return d.numpy().astype(np.float64)

    def score(self, points: NDArray[np.floating], T: NDArray[np.floating]) -> tuple[float, float]:
        """(fitness, rmse) of ``points`` against the posed part: the fraction of points within
        ``inlier_distance`` of the exact posed mesh and their RMS distance (m; inf without inliers)."""
        d = self.surface_distance(points, T)
        if len(d) == 0:
            return 0.0, np.inf
        inl = d < self.pcfg.inlier_distance
        fit = float(inl.mean())
        rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else np.inf
        return fit, rmse

    def icp(self, src: object, T0: FloatArray, max_distance: float | None = None,
             iterations: int | None = None, camera: FloatArray | None = None) -> FloatArray:
        """Point-to-plane ICP of the segment ``src`` onto the model from ``T0``; with ``camera``
        (world, ``(3,)``) onto the model points facing it at ``T0`` only: the segment shows
        camera-facing surface, and a far side close by (the inner mantle of a ring, the back of a
        thin wall) would otherwise capture its points."""
        reg = self._o3d.pipelines.registration
        target = self.model
        if camera is not None:
            c_obj = (np.asarray(camera) - T0[:3, 3]) @ T0[:3, :3]
            facing = np.einsum("ij,ij->i", self.model_normals, c_obj - self.model_points) > 0
            if facing.sum() >= 30:
                target = self.model.select_by_index(np.flatnonzero(facing).tolist())
        res = reg.registration_icp(
            src, target, self.pcfg.icp_max_distance if max_distance is None else max_distance,
            invert(T0), reg.TransformationEstimationPointToPlane(),
            reg.ICPConvergenceCriteria(relative_fitness=1e-4, relative_rmse=1e-4,
                                       max_iteration=self.pcfg.icp_iterations if iterations is None
                                       else iterations))
        return invert(np.asarray(res.transformation))

    def fpfh(self, src: object, P: FloatArray) -> FloatArray | None:
        """FPFH features + RANSAC global registration of the segment ``src`` onto the model (the
        fallback when no guess reaches ``min_fitness``): a pose, or None when RANSAC found nothing."""
        o3d = self._o3d
        reg = o3d.pipelines.registration
        v = self.pcfg.icp_voxel
        src.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * v, max_nn=30))  # type: ignore[attr-defined]
        f_src = reg.compute_fpfh_feature(src, o3d.geometry.KDTreeSearchParamHybrid(radius=6 * v, max_nn=60))
        f_mod = self._model_fpfh
        o3d.utility.random.seed(0)
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        res = reg.registration_ransac_based_on_feature_matching(
            src, self.model, f_src, f_mod, True, 2 * v, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnDistance(2 * v)], reg.RANSACConvergenceCriteria(20000, 0.999))
        if res.fitness <= 0:
            return None
        return invert(np.asarray(res.transformation))

    @cached_property
    def _model_fpfh(self) -> object:
        """The model cloud's FPFH features (:meth:`fpfh`), computed once per part."""
        reg = self._o3d.pipelines.registration
        v = self.pcfg.icp_voxel
        return reg.compute_fpfh_feature(self.model, self._o3d.geometry.KDTreeSearchParamHybrid(radius=6 * v,
                                                                                                max_nn=60))

    def seen_from(self, c_obj: FloatArray) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """Which model points cameras at ``c_obj (K, 3)`` (part frame) see: ``(K, n)`` masks of the
        points facing each camera, and of those among them that are not hidden by the part itself
        (the first hit of the ray from the camera; one batch of rays)."""
        pts, nrm = self.model_points, self.model_normals
        d = c_obj[:, None, :] - pts[None]  # (K, n, 3)
        dist = np.linalg.norm(d, axis=2)
        facing = np.einsum("nj,knj->kn", nrm, d) > 0.1 * dist
        seen = np.zeros_like(facing)
        k, i = np.nonzero(facing)
        if len(k):
            dirs = -d[k, i] / dist[k, i, None]
            rays = np.hstack([c_obj[k], dirs]).astype(np.float32)
            hit = self.scene.cast_rays(self._o3d.core.Tensor(rays))["t_hit"].numpy()  # type: ignore[call-overload]
            seen[k, i] = hit > dist[k, i] - 0.001
        return facing, seen

    def visible_model_points(self, T: NDArray[np.floating], camera: NDArray[np.floating]) -> FloatArray:
        """World points of the posed model that the camera sees (facing it and not hidden by the
        part itself: the first hit of the ray from the camera)."""
        _facing, seen = self.seen_from(((np.asarray(camera) - T[:3, 3]) @ T[:3, :3])[None])
        return np.asarray(self.model_points[seen[0]] @ T[:3, :3].T + T[:3, 3])

    def same_pose(self, A: FloatArray, B: FloatArray, t_tol: float = 0.005, deg_tol: float = 10.0) -> bool:
        """Poses within ``t_tol`` (m) and ``deg_tol`` of each other, modulo the part's symmetry."""
        return bool(np.linalg.norm(A[:3, 3] - B[:3, 3]) < t_tol
                    and self.part.symmetry.rotation_error(A[:3, :3], B[:3, :3]) < np.radians(deg_tol))

    def order_about(self, a: FloatArray) -> float:
        """Order of the part's symmetry about the part-frame axis ``a`` (inf for an axis of
        revolution): yaws about it beyond ``360 / order`` degrees repeat."""
        sym = self.part.symmetry
        if sym.axis is not None and abs(float(sym.axis @ a)) > 0.999:
            return np.inf
        return float(sum(1 for S in sym.discrete if np.linalg.norm(S @ a - a) < 1e-6))
