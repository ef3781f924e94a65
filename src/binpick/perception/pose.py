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
  Other meshes take the **general path**: hypotheses from the part's stable resting poses
  (trimesh's quasi-static estimate; each turned about the vertical so the top-view principal axes
  meet, or in 10-degree yaw steps over one symmetry period when the top view has none or the
  segment is well short of the resting part, a piece of a partly hidden part), each
  placed by its visible centroid (and also at its resting height on the floor), and from the
  segment's principal axes in every assignment to the model's and every sign (those that would
  make the segment longer than the part along an axis left out), each placed by the centroid of
  the model points the camera would see, the part's own occlusion included (a ray cast); all
  distinct modulo the part's symmetry and tried at 25 shifts of up to 16 mm across the view (the
  best ``6 refine_hypotheses`` then at 4 and 2 mm steps around their best, along the view too:
  the visible centroid misplaces a part whose segment lost a piece). All are pre-scored
  in one batch by the truncated mean distance of the segment to the model (a 1 mm distance field)
  plus the free-space violation (model points in front of the measured depth, or below the
  floor); the best ``3 refine_hypotheses`` get a short ICP, the best ``refine_hypotheses`` a full
  one, both onto the model points facing the camera only (a far side close by, such as a ring's
  inner mantle, would otherwise capture the segment). **Verification** renders each candidate
  into the frame (ray casting) and compares it with the measured depth pixel by pixel: the
  fraction of the model's pixels where the sensor saw a surface more than ``free_space_margin``
  behind the model (it saw through it; a tall part turned onto its neighbouring face, or a bracket
  turned over, overhangs the measured outline), letting the model's image slide by
  ``verify_slack_px`` pixels so that a 1-3 mm offset, which the refinement removes, does not
  decide between rotations. Candidates are ranked by fitness minus this violation (and minus the
  share of model points below the floor); the best ``verify_finalists`` distinct ones within
  ``FINALIST_MARGIN`` are each refined: polished (the model's visible points registered
  point-to-point onto the segment, against ICP's slide along flat faces; kept when it costs
  nothing, since in a pile it can tilt a part), and, lying on the floor within ``rest_snap_deg``
  of a resting pose (modulo the part's symmetry: a ring on its mantle rests so at any turn),
  tilted onto it and placed horizontally by the middle of its top face's measured extents
  (``top_face_centre``: point-to-plane ICP lets a flat top slide by 1-3 mm); the refinement's own
  test allows one pixel of slack (``REFINE_SLACK_PX``). The best refined finalist wins. FPFH +
  RANSAC is the fallback. A box or cylinder segment that fails its gate but
  is no larger than the part (a part on its end) is re-tried on this path.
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
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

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
#: general path: a candidate is refined for the final choice only when its verified value (fitness
#: minus visible-surface violation) is within this of the best candidate's (ours)
FINALIST_MARGIN = 0.1
#: general path: the refinement steps' visible-surface test lets the model's image move by one pixel
#: (a silhouette's ragged pixels must not decide a 1-2 mm step; ours, measured on pose_timing's piles)
REFINE_SLACK_PX = 1
#: general path: a segment shorter than this share of a resting pose's top-view extent (along
#: either axis) is a partly hidden part, whose own principal axis says nothing of the part's: that
#: resting pose is tried at every 10 degree yaw (ours, measured on pose_timing's piles)
PARTIAL_EXTENT = 0.8
#: general path: the coarse shifts' free-space term looks at every 20th model point (40-50 of the
#: example shapes' 700-1000), the finer levels at every 5th (ours: the term took 90 % of the
#: general path's time once partly hidden parts were tried at every yaw)
COARSE_MODEL_STRIDE = 20
#: general path: the shifts (m, along both directions across the view) at which every rotation
#: is pre-scored, then the finer levels (across and along the view: the visible centroid also
#: misplaces the depth) around the best shift of the most promising rotations
#: (ours: in pose_timing's piles a bracket whose upright leg the segmentation cut off had its
#: visible centroid 15 mm off the part's)
SHIFT_LEVELS = ((-0.016, -0.008, 0.0, 0.008, 0.016), (-0.004, 0.0, 0.004), (-0.002, 0.0, 0.002))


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

        o3d.utility.set_max_threads(pcfg.open3d_threads)  # 1: the same frame, the same poses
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
            self.rest_angles.append(_top_view_axis(q[up] if up.sum() >= 10 else q))
        self.rest_extents = [_top_view_extents(self.model_points @ R.T) for R in self.rest_rotations]
        self._sdf: tuple[FloatArray, NDArray[np.float32]] | None = None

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

    def visible_surface_violation(self, T: NDArray[np.floating], view: FreeSpace | None,
                                  slack_px: int = 0) -> float:
        """The visible-surface test of a pose: the fraction of the pixels the posed model covers (it
        ray-cast into the frame, see :meth:`render_check`) where the sensor measured a surface more
        than ``free_space_margin`` behind the model's (it saw through the model), among those where
        it measured the model's surface or behind it, plus the fraction of the model's points more
        than that below the floor; 0 without a ``view``. A measured surface in front of the model
        (occlusion) and pixels without a measurement are no evidence either way. With ``slack_px``
        the model's image may move by up to that many pixels in each image direction and the least
        fraction counts: a pose that a refinement can still slide into place is not penalised for
        the band along its outline that a 1-3 mm offset shows. A tall part turned onto its
        neighbouring face, or a bracket turned over, overhangs the measured outline by more: the
        sensor saw the floor or a neighbour where the model would be."""
        if view is None:
            return 0.0
        margin = self.pcfg.free_space_margin
        below = 0.0
        if view.floor_z is not None:
            z = self.model_points @ T[2, :3] + T[2, 3]
            below = float(np.mean(z < view.floor_z - margin))
        counts = self.render_check(T, view, slack_px)
        fractions = [th / (mt + th) for mt, th, _oc in counts if mt + th > 0]
        return (min(fractions) if fractions else 1.0) + below

    def render_check(self, T: NDArray[np.floating], view: FreeSpace, slack_px: int = 0,
                     max_rays: int = 6000) -> list[tuple[int, int, int]]:
        """The posed model ray-cast into the frame and compared with the measured depth, pixel by
        pixel (every pixel of the model's image bounding box, or every ``step``-th in both directions
        so that at most ``max_rays`` are cast): counts ``(matched, seen through, occluded)`` of the
        pixels where the measurement lies within ``free_space_margin`` of the model's surface, behind
        it by more (the sensor saw through the model: it cannot be there) and in front of it by more.
        Pixels without a measurement (or off the image) are not counted. One triple per image shift
        of the model by ``(du, dv)`` steps, ``|du|, |dv| <= slack_px`` (at most ``_RENDER_PAD``
        pixels; the unshifted one first); ``[(0, 0, 0)]`` for a model at or behind the camera."""
        Tc = view.T_world_cam
        K = view.K
        h, w = view.depth.shape
        lo, hi = self.part.mesh.bounds
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        q = (corners @ T[:3, :3].T + T[:3, 3] - Tc[:3, 3]) @ Tc[:3, :3]
        if np.any(q[:, 2] <= 1e-3):
            return [(0, 0, 0)]
        u = K[0, 0] * q[:, 0] / q[:, 2] + K[0, 2]
        v = K[1, 1] * q[:, 1] / q[:, 2] + K[1, 2]
        step = max(1, int(np.ceil(np.sqrt((u.max() - u.min() + 1) * (v.max() - v.min() + 1) / max_rays))))
        k = min(int(slack_px), _RENDER_PAD // step)
        # the model's image bounding box, clipped to the image (the rays), and the measured depth
        # around it with k steps to spare (from the zero-padded depth: no measurement off the image)
        u0, u1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())) + 1, w)
        v0, v1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())) + 1, h)
        if u1 <= u0 or v1 <= v0:
            return [(0, 0, 0)] * (2 * k + 1) ** 2
        d_cam = view.pixel_rays[v0:v1:step, u0:u1:step].reshape(-1, 3)
        R_oc = T[:3, :3].T @ Tc[:3, :3]
        origin = T[:3, :3].T @ (Tc[:3, 3] - T[:3, 3])
        dirs = d_cam @ R_oc.T
        rays = np.hstack([np.broadcast_to(origin, dirs.shape), dirs]).astype(np.float32)
        # directions with camera z = 1, so t_hit = depth
        z = self.scene.cast_rays(self._o3d.core.Tensor(rays))["t_hit"].numpy()  # type: ignore[call-overload]
        hit = np.isfinite(z)
        gv, gu = np.divmod(np.flatnonzero(hit), len(range(u0, u1, step)))
        rows = v0 + step * gv + _RENDER_PAD
        cols = u0 + step * gu + _RENDER_PAD
        zm = z[hit]
        m = self.pcfg.free_space_margin
        shifts = np.array([(0, 0)] + [(du, dv) for dv in range(-k, k + 1) for du in range(-k, k + 1)
                                      if (du, dv) != (0, 0)])
        # the model's depth image moved by (du, dv) grid steps, compared with the measurement there
        ms = view.padded_depth[rows[None] + step * shifts[:, 1, None], cols[None] + step * shifts[:, 0, None]]
        dz = ms - zm[None]
        known = ms > 0
        through = np.count_nonzero(known & (dz > m), axis=1)
        occluded = np.count_nonzero(known & (dz < -m), axis=1)
        matched = np.count_nonzero(known, axis=1) - through - occluded
        return [(int(a), int(b), int(o)) for a, b, o in zip(matched, through, occluded, strict=True)]

    # ---- gates -----------------------------------------------------------------------------
    def fits_inside(self, points: NDArray[np.floating]) -> bool:
        """True when the segment's principal extents are no larger than the part's (within
        ``bbox_tolerance``): it can show one part in some resting pose, a part on its end included."""
        p = np.asarray(points)
        if len(p) < 10:
            return False
        ext = _principal_extents(p)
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
        cc = _fit_circle(q, r, q.mean(0) + (vd / vn * r * 0.5 if vn > 1e-9 else 0.0), 8)
        t = c + mid * ax + cc[0] * e1 + cc[1] * e2
        out = [make_pose(R0, t)]
        end = self._cyl_end_guess(P, camera, normals)
        if end is not None:
            out.append(end)
        return out

    def _cyl_end_guess(self, P: FloatArray, camera: FloatArray,
                       normals: NDArray[np.floating] | None) -> FloatArray | None:
        """A standing (or steeply tilted) cylinder seen end-on: most of the segment is one flat,
        round end face, whose normals all agree. The mantle guess then takes the disk's widest
        direction for the axis and lays the part down (an upright cylinder 23 mm and 88 deg off, seen
        in piles). This guess puts the axis along the face's mean normal and the face's circle centre
        on it, the part behind the face; None when there is no such face."""
        if normals is None:
            return None
        r, length = float(self.part.dims[0]), float(self.part.dims[1])
        Nn = np.asarray(normals, dtype=np.float64)
        ok = np.linalg.norm(Nn, axis=1) > 0.5
        if ok.sum() < 30:
            return None
        n = Nn[ok].mean(0)
        if np.linalg.norm(n) < 0.5:
            return None
        cos = np.cos(np.radians(END_FACE_DEG))
        for _ in range(4):  # the dominant direction: mean shift away from the mantle's normals
            n /= np.linalg.norm(n)
            near = ok & (Nn @ n > cos)
            if not near.any():
                return None
            n = Nn[near].mean(0)
        n /= np.linalg.norm(n)
        face = ok & (Nn @ n > cos)
        if face.sum() < max(30, 0.4 * ok.sum()):
            return None
        F = P[face]
        if (camera - F.mean(0)) @ n < 0:
            n = -n
        h = (F - F.mean(0)) @ n
        F = F[np.abs(h - np.median(h)) < END_FACE_BAND]  # the face's plane: not the mantle under its rim
        if len(F) < 30:
            return None
        R0 = _rotation_about(n)
        q = np.c_[(F - F.mean(0)) @ R0[:, 1], (F - F.mean(0)) @ R0[:, 2]]
        if np.ptp(q, axis=0).max() > 2 * r + 0.006:
            return None  # wider than the end face: a flat piece of something else
        from scipy.spatial import ConvexHull, QhullError

        try:
            rim = q[ConvexHull(q).vertices]  # the face's outline: its rim where it was seen
        except QhullError:  # degenerate (collinear) points: no face
            return None
        cc = _fit_circle(rim, r, q.mean(0), 10)  # the rim is a circle of radius r
        if np.linalg.norm(cc - q.mean(0)) > r:
            return None
        top = float(np.median((F - F.mean(0)) @ n))
        t = F.mean(0) + top * n + cc[0] * R0[:, 1] + cc[1] * R0[:, 2] - n * (length / 2)
        return make_pose(R0, t)

    def _visible_offset(self, R: FloatArray, view_dir: FloatArray) -> FloatArray:
        """Centroid (part frame rotated by ``R``) of the model points facing ``view_dir``: where the
        segment's centroid sits relative to the part's origin."""
        facing = (self.model_normals @ R.T) @ view_dir > 0.2
        q = self.model_points[facing] if facing.sum() >= 10 else self.model_points
        return np.asarray(q.mean(0) @ R.T)

    def _dedup(self, poses: list[FloatArray], R: FloatArray, t: FloatArray) -> None:
        """Append the pose ``(R, t)`` unless one within 3 degrees (modulo symmetry) and 2 mm is there."""
        if poses:
            Ts = np.asarray(poses)
            near = np.linalg.norm(Ts[:, :3, 3] - t, axis=1) < 0.002
            errs = self.part.symmetry.rotation_errors(Ts[near, :3, :3], R) if near.any() else np.zeros(0)
            if np.any(errs < np.radians(3.0)):
                return
        poses.append(make_pose(R, t))

    def _order_about(self, a: FloatArray) -> float:
        """Order of the part's symmetry about the part-frame axis ``a`` (inf for an axis of
        revolution): yaws about it beyond ``360 / order`` degrees repeat."""
        sym = self.part.symmetry
        if sym.axis is not None and abs(float(sym.axis @ a)) > 0.999:
            return np.inf
        return float(sum(1 for S in sym.discrete if np.linalg.norm(S @ a - a) < 1e-6))

    def _general_guesses(self, P: FloatArray, camera: FloatArray,
                         floor_z: float | None = None) -> list[FloatArray]:
        """Hypotheses for any mesh: each stable resting orientation turned about the vertical so
        the top-view principal axis of its visible points meets the segment's (both directions, or
        yaws every ``10 deg`` where the top view has no principal axis), each placed so its visible
        centroid meets the segment's and also at its resting height on the floor (``floor_z``, when
        known); then the rotations of :meth:`_axis_rotations`, each placed so the centroid of what the
        camera would see of it (:meth:`_seen_offsets`) meets the segment's. Duplicates modulo the
        part's symmetry are dropped."""
        c = P.mean(0)
        view_dir = camera - c
        view_dir /= np.linalg.norm(view_dir)
        seg_angle, seg_aniso = _top_view_axis(P)
        seg_ext = _top_view_extents(P)
        out: list[FloatArray] = []
        for R0, (ang, aniso), ext, h in zip(self.rest_rotations, self.rest_angles, self.rest_extents,
                                            self.rest_heights, strict=True):
            if np.any(ext < 0.75 * seg_ext):
                continue  # resting so, the part would look smaller from above than the segment does
            # a segment well short of the resting part's top-view extents shows a piece of it (a
            # neighbour hides the rest), whose principal axis need not be the part's
            partial = bool(np.any(seg_ext < PARTIAL_EXTENT * ext))
            if aniso < 0.75 and seg_aniso < 0.85 and not partial:
                yaws = [seg_angle - ang, seg_angle - ang + np.pi]
            else:
                period = 360.0 / self._order_about(R0.T[:, 2])
                yaws = list(np.radians(np.arange(0.0, period - 1e-6, 10.0))) if period > 1e-6 else [0.0]
            for yaw in yaws:
                cz, sz = np.cos(yaw), np.sin(yaw)
                R = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]]) @ R0
                t = c - self._visible_offset(R, view_dir)
                self._dedup(out, R, t)
                if floor_z is not None:  # resting on the floor: its height is known
                    self._dedup(out, R, np.array([t[0], t[1], floor_z + h]))
        rots = self._axis_rotations(P)
        for R, off in zip(rots, self._seen_offsets(rots, camera - c), strict=True):
            self._dedup(out, R, c - off)
        return out

    def _axis_rotations(self, P: FloatArray) -> list[FloatArray]:
        """Rotations that put the model's principal axes onto the segment's in every assignment and
        sign (24, fewer modulo the part's symmetry): a partial view's principal axes need not be in
        the order of the whole part's (the top arc of a ring standing on its rim is longest along the
        ring's plane and thinnest along its radius, not along its axis). An assignment that would
        make the segment longer along a model axis than the part (by 20 % and 3 mm) is left out
        (all but the least long one when every assignment does)."""
        c = P.mean(0)
        _w, V = np.linalg.eigh(np.cov((P - c).T))
        S = V[:, ::-1]
        q = (P - c) @ S
        seg_ext = q.max(0) - q.min(0)
        perms = [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]
        excess = [float(np.max(seg_ext[list(p)] - 1.2 * self.model_extents - 0.003)) for p in perms]
        fits = [p for p, e in zip(perms, excess, strict=True) if e <= 0]
        out: list[FloatArray] = []
        for perm in fits or [perms[int(np.argmin(excess))]]:
            Sp = S[:, perm]
            for sx in (1, -1):
                for sy in (1, -1):
                    D = np.diag([sx, sy, sx * sy * np.linalg.det(Sp) * np.linalg.det(self.model_axes)])
                    R = Sp @ D @ self.model_axes.T
                    if not out or np.all(self.part.symmetry.rotation_errors(np.asarray(out), R) >= 1e-3):
                        out.append(R)
        return out

    def _seen_offsets(self, rotations: list[FloatArray], cam_rel: FloatArray) -> list[FloatArray]:
        """For each rotation ``R``, the centroid (part frame rotated by ``R``) of the model points a
        camera at ``cam_rel`` (relative to the part's origin) sees, the part's own occlusion included
        (one batch of rays): a ring standing on its rim shows the top of its outer mantle only, not
        the lower half of its inner mantle that faces the camera too."""
        if not rotations:
            return []
        Rs = np.asarray(rotations)
        pts = self.model_points
        facing, seen = self._seen_from(np.einsum("kji,j->ki", Rs, cam_rel))
        out = []
        for r, R in enumerate(Rs):
            q = pts[seen[r]] if seen[r].sum() >= 10 else pts[facing[r]]
            if len(q) < 10:
                q = self.model_points
            out.append(np.asarray(q.mean(0) @ R.T))
        return out

    def _seen_from(self, c_obj: FloatArray) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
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
    def _icp(self, src: object, T0: FloatArray, max_distance: float | None = None,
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
        if general or self.part.kind == "mesh":
            return self._estimate_general(P, cam, view)
        return self._estimate_fast(P, normals, cam, view)

    def _estimate_general(self, P: FloatArray, cam: FloatArray,
                          view: FreeSpace | None) -> tuple[FloatArray, float, float] | None:
        """The general path (module doc): hypotheses, pre-scores, a short ICP on the best, a full ICP
        on the ``refine_hypotheses`` best of those, verification against the measured depth, the
        refinement of the ``verify_finalists`` best and the final choice between them."""
        o3d = self._o3d
        pc = self.pcfg
        Pd = voxel_downsample(P, pc.icp_voxel)
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(Pd))
        sub = Pd[:: max(1, len(Pd) // 80)]
        cap = 2.0 * pc.icp_max_distance
        guesses = self._general_guesses(P, cam, None if view is None else view.floor_z)
        # a cheap look at every hypothesis (truncated mean distance), a short ICP on the best few
        def costs(Ts: NDArray[np.floating] | list[FloatArray], stride: int = 5) -> FloatArray:
            return self._costs(sub, np.asarray(Ts), cam, view, cap, stride)  # mean distance + violation

        def coarse_costs(Ts: NDArray[np.floating]) -> FloatArray:
            return costs(Ts, COARSE_MODEL_STRIDE)

        # the visible centroid misplaces a partly hidden part: every rotation also tries the
        # position moved across the view (SHIFT_LEVELS[0]) and keeps its best; the best
        # 6 refine_hypotheses rotations then try the finer levels around it, along the view too
        E = _rotation_about(cam - P.mean(0))
        shifted, c = self._best_shifts(np.asarray(guesses), _shifts(E[:, 1:], SHIFT_LEVELS[0]), coarse_costs)
        top = np.argsort(c, kind="stable")[: 6 * pc.refine_hypotheses]
        c[top] = costs(shifted[top])
        for steps in SHIFT_LEVELS[1:]:
            shifted[top], c[top] = self._best_shifts(shifted[top], _shifts(E, steps), costs)
        order = np.argsort(c, kind="stable")[: 3 * pc.refine_hypotheses]
        refined = [self._icp(src, shifted[i], cap, 10, cam) for i in order]
        c2 = costs(refined)
        coarse = [(-float(c2[i]), refined[i]) for i in np.argsort(c2, kind="stable")]
        # Verification: fitness minus the visible-surface violation (render and compare), with
        # the model's image free to slide by verify_slack_px pixels (an offset the refinement
        # below still removes); min_fitness gates on it too.
        slack = pc.verify_slack_px
        scored = []
        for _f, T in coarse[: pc.refine_hypotheses]:
            T = self._icp(src, T, None, 2 * pc.icp_iterations, cam)
            scored.append((self.score(Pd, T)[0], T))
        cands = self._verified(scored, view, slack)
        if not cands or cands[0][0] < pc.min_fitness:
            Tg = self._fpfh(src, Pd)
            if Tg is not None:
                T = self._icp(src, Tg)
                cands = self._verified([*scored, (self.score(Pd, T)[0], T)], view, slack)
        if not cands or cands[0][0] < pc.min_fitness:
            return None
        # the best verify_finalists distinct candidates (5 mm or 10 degrees apart, modulo symmetry)
        # within FINALIST_MARGIN of the best are refined, and the final choice is made between the
        # refined poses
        finalists: list[tuple[float, FloatArray]] = []
        floor = max(pc.min_fitness, cands[0][0] - FINALIST_MARGIN)
        for v, T in cands:
            if v < floor or len(finalists) >= pc.verify_finalists:
                break
            if not any(self._same_pose(T, Q) for _v, Q in finalists):
                finalists.append((v, T))
        best: tuple[float, FloatArray, float, float] | None = None
        for _v, T0 in finalists:
            T, fit, rmse = self._refine(src, Pd, P, T0, cam, view)
            val = fit - self.visible_surface_violation(T, view, slack) if len(finalists) > 1 else fit
            if best is None or (val, -rmse) > (best[0], -best[3]):
                best = (val, T, fit, rmse)
        assert best is not None
        return best[1], best[2], best[3]

    @staticmethod
    def _best_shifts(Ts: FloatArray, offs: FloatArray, costs: Callable[[FloatArray], FloatArray],
                     ) -> tuple[FloatArray, FloatArray]:
        """Each pose of ``Ts (H, 4, 4)`` moved by the offset of ``offs (K, 3)`` (metres, world)
        that costs least: ``(H, 4, 4)`` poses and ``(H,)`` their costs, one batch of ``costs``."""
        G = np.repeat(Ts, len(offs), axis=0)
        G[:, :3, 3] += np.tile(offs, (len(Ts), 1))
        c = costs(G).reshape(len(Ts), len(offs))
        j = np.argmin(c, axis=1)
        rows = np.arange(len(Ts))
        return G.reshape(len(Ts), len(offs), 4, 4)[rows, j], c[rows, j]

    def _verified(self, scored: list[tuple[float, FloatArray]], view: FreeSpace | None, slack: int,
                  ) -> list[tuple[float, FloatArray]]:
        """``(fitness - visible-surface violation with slack, pose)`` of candidates given as
        ``(fitness, pose)``, best first; a candidate within 2 mm and 3 degrees of a fitter one is
        dropped (ICP led both to the same pose), and one whose fitness is below the best value found so
        far cannot win and is not rendered (it keeps its fitness minus 1)."""
        out: list[tuple[float, FloatArray]] = []
        top = -np.inf
        for fit, T in sorted(scored, key=lambda c: -c[0]):
            if any(self._same_pose(T, Q, 0.002, 3.0) for _v, Q in out):
                continue
            if fit < top:
                out.append((fit - 1.0, T))
                continue
            v = fit - self.visible_surface_violation(T, view, slack)
            top = max(top, v)
            out.append((v, T))
        return sorted(out, key=lambda c: -c[0])

    def _same_pose(self, A: FloatArray, B: FloatArray, t_tol: float = 0.005, deg_tol: float = 10.0) -> bool:
        """Poses within ``t_tol`` (m) and ``deg_tol`` of each other, modulo the part's symmetry."""
        return bool(np.linalg.norm(A[:3, 3] - B[:3, 3]) < t_tol
                    and self.part.symmetry.rotation_error(A[:3, :3], B[:3, :3]) < np.radians(deg_tol))

    def _refine(self, src: object, Pd: FloatArray, P: FloatArray, T: FloatArray, cam: FloatArray,
                view: FreeSpace | None) -> tuple[FloatArray, float, float]:
        """One candidate's refinement (module doc): the outline polish, kept when fitness minus the
        visible-surface violation (``REFINE_SLACK_PX``) does not drop, then, on the floor, the tilt
        onto a resting pose and the top face's centre, each kept when it drops by at most 0.03.
        Returns (pose, fitness, rmse)."""
        pc = self.pcfg

        val = -np.inf

        def value(Q: FloatArray) -> tuple[float, float, float]:
            fit, rmse = self.score(Pd, Q)
            if fit < val - 0.03:  # fails every test below whatever its violation
                return fit - 1.0, fit, rmse
            return fit - self.visible_surface_violation(Q, view, REFINE_SLACK_PX), fit, rmse

        val, fit, rmse = value(T)
        if pc.outline_polish:
            Q = self._polish(src, T, cam)
            v2 = value(Q)
            if v2[0] >= val:  # the polish may tilt a part off the floor: it must not cost anything
                T, (val, fit, rmse) = Q, v2
        if view is not None and view.floor_z is not None and pc.rest_snap_deg > 0:
            Q2 = self._rest_snap(T, view.floor_z)
            if Q2 is not None:
                v2 = value(Q2)
                if v2[0] >= val - 0.03:
                    T, (val, fit, rmse) = Q2, v2
                    if pc.top_face_centre:
                        Q3 = self._centre_on_top_face(T, P, cam)
                        if Q3 is not None:
                            v3 = value(Q3)
                            if v3[0] >= val - 0.03:
                                T, (val, fit, rmse) = Q3, v3
        return T, fit, rmse

    @cached_property
    def _dense_surface(self) -> tuple[FloatArray, FloatArray]:
        """``(20000, 3)`` points evenly spread on the part's surface (part frame) and their normals."""
        import trimesh

        pts, fid = trimesh.sample.sample_surface_even(self.part.mesh, 20000, seed=0)
        return np.asarray(pts, np.float64), np.asarray(self.part.mesh.face_normals)[fid]

    def _centre_on_top_face(self, T: FloatArray, P: FloatArray, cam: FloatArray) -> FloatArray | None:
        """A part resting on the floor, its horizontal position from its top face's extents: along
        the two top-view principal axes of the posed model's top band (its surface within
        ``_TOP_BAND`` of its top that the camera sees within 75 deg of the normal, from a dense
        sample), the segment's points in the same band span an interval whose middle must meet the
        model's. The sensor loses about as much of the outline on either side, so the middles agree
        where point-to-plane ICP lets a flat face slide. An axis along which the measured extent is
        more than 5 mm short or 2.5 mm long of the model's (the part partly hidden, or a
        neighbour's points) is left alone; None when no axis could be used."""
        R, t = T[:3, :3], T[:3, 3]
        dense, dense_n = self._dense_surface
        mp = dense @ R.T + t
        mn = dense_n @ R.T
        z_top = float(mp[:, 2].max())
        band = _TOP_BAND
        # what the sensor sees of the model within the band: surfaces within 75 deg of the camera ray
        d = cam - mp
        seen = np.einsum("ij,ij->i", mn, d) > _COS75 * np.linalg.norm(d, axis=1)
        face = mp[(mp[:, 2] > z_top - band) & seen]
        meas = P[(P[:, 2] > z_top - band) & (P[:, 2] < z_top + 0.002)]
        if len(face) < 30 or len(meas) < 30:
            return None
        xy = face[:, :2] - face[:, :2].mean(0)
        _w, V = np.linalg.eigh(np.cov(xy.T))
        shift = np.zeros(2)
        used = False
        for a in V.T:
            fm, pm = face[:, :2] @ a, meas[:, :2] @ a
            f_lo, f_hi = np.percentile(fm, [0.5, 99.5])
            p_lo, p_hi = np.percentile(pm, [0.5, 99.5])
            short = (f_hi - f_lo) - (p_hi - p_lo)
            if -0.0025 <= short <= 0.005:
                shift += (0.5 * (p_lo + p_hi) - 0.5 * (f_lo + f_hi)) * a
                used = True
        if not used:
            return None
        out = T.copy()
        out[:2, 3] += shift
        return out

    def _rest_snap(self, T: FloatArray, floor_z: float) -> FloatArray | None:
        """A pose on the floor lies in a stable resting pose: when ``T`` tilts less than
        ``rest_snap_deg`` from one (modulo the part's symmetry) and its lowest point is within 3 mm
        of the floor, the pose tilted onto it by the least rotation (yaw and horizontal position
        kept, resting height), else None. ICP holds a flat part's tilt by little more than its top
        face's noise, and a ring on its mantle's by less (ring piles: 5-11 deg)."""
        R = T[:3, :3]
        u = R.T @ np.array([0.0, 0.0, 1.0])  # world up in the part frame
        low = float((self.model_points @ R.T)[:, 2].min() + T[2, 3])
        if abs(low - floor_z) > 0.003:
            return None
        best: tuple[float, FloatArray, float] | None = None
        for R0, h in zip(self.rest_rotations, self.rest_heights, strict=True):
            # the resting pose's up modulo the symmetry: a ring on its mantle rests so at any turn
            rad, u0 = self.part.symmetry.closest_direction(u, R0.T @ np.array([0.0, 0.0, 1.0]))
            ang = float(np.degrees(rad))
            if ang < self.pcfg.rest_snap_deg and (best is None or ang < best[0]):
                best = (ang, u0, float(h))
        if best is None:
            return None
        _a, u0, h = best
        axis = np.cross(u, u0)
        s = float(np.linalg.norm(axis))
        Q = np.eye(3) if s < 1e-12 else _axis_angle(axis / s, float(np.arctan2(s, u @ u0)))
        out = T.copy()
        out[:3, :3] = R @ Q.T
        out[2, 3] = floor_z + h
        return out

    def _distance_field(self, q: FloatArray, cap: float) -> FloatArray:
        """``(n,)`` distances (m) of part-frame points ``q (n, 3)`` to the surface, interpolated
        (trilinear) in a 1 mm grid computed once; ``cap`` beyond the grid (a cheap pre-score only)."""
        from scipy import ndimage

        if self._sdf is None:
            lo = self.part.mesh.bounds[0] - cap
            hi = self.part.mesh.bounds[1] + cap
            n = np.ceil((hi - lo) / _SDF_CELL).astype(int) + 1
            axes = [lo[i] + _SDF_CELL * np.arange(n[i]) for i in range(3)]
            g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.float32)
            d = self.scene.compute_distance(self._o3d.core.Tensor(g)).numpy()  # type: ignore[call-overload]
            self._sdf = (lo, d.reshape(tuple(n)).astype(np.float32))
        lo, grid = self._sdf
        idx = ((q - lo) / _SDF_CELL).T
        return np.asarray(ndimage.map_coordinates(grid, idx, order=1, mode="constant", cval=cap), np.float64)

    def _costs(self, sub: FloatArray, Ts: NDArray[np.floating], cam: FloatArray, view: FreeSpace | None,
               cap: float, stride: int = 5) -> FloatArray:
        """``(H,)`` cheap scores of poses ``Ts (H, 4, 4)`` (lower is better): the mean distance of
        ``sub`` to the posed surface, truncated at ``cap`` and divided by it, plus the free-space
        violation of every ``stride``-th model point (one distance-field look-up for all poses)."""
        H = len(Ts)
        if H == 0:
            return np.zeros(0)
        R, t = Ts[:, :3, :3], Ts[:, :3, 3]
        q = np.matmul(sub[None] - t[:, None], R).reshape(-1, 3)
        d = self._distance_field(q, cap).reshape(H, -1)
        out = np.minimum(d, cap).mean(1) / cap
        if view is not None:
            Rt = R.transpose(0, 2, 1)
            mp = np.matmul(self.model_points[None, ::stride], Rt) + t[:, None]
            mn = np.matmul(self.model_normals[None, ::stride], Rt)
            dv = cam - mp
            facing = (mn * dv).sum(2) > 0.1 * np.linalg.norm(dv, axis=2)
            out += view.violations(mp, facing, self.pcfg.free_space_margin)
            if view.floor_z is not None:
                out += (mp[..., 2] < view.floor_z - self.pcfg.free_space_margin).mean(1)
        return np.asarray(out)

    def visible_model_points(self, T: NDArray[np.floating], camera: NDArray[np.floating]) -> FloatArray:
        """World points of the posed model that the camera sees (facing it and not hidden by the
        part itself: the first hit of the ray from the camera)."""
        _facing, seen = self._seen_from(((np.asarray(camera) - T[:3, 3]) @ T[:3, :3])[None])
        return np.asarray(self.model_points[seen[0]] @ T[:3, :3].T + T[:3, 3])

    def _polish(self, src: object, T: FloatArray, cam: FloatArray) -> FloatArray:
        """Against ICP's slide along flat faces: the model's visible points are registered
        point-to-point onto the segment (a model outline sticking out beyond the segment's is pulled
        in), then the segment once more point-to-plane onto the model."""
        o3d = self._o3d
        reg = o3d.pipelines.registration
        for _ in range(2):
            T = self._icp(src, T, None, self.pcfg.icp_iterations)
            vis = self.visible_model_points(T, cam)
            if len(vis) < 10:
                break
            res = reg.registration_icp(
                o3d.geometry.PointCloud(o3d.utility.Vector3dVector(vis)), src, 2 * self.pcfg.inlier_distance,
                np.eye(4), reg.TransformationEstimationPointToPoint(False),
                reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=30))
            T = np.asarray(res.transformation) @ T
        return self._icp(src, T, None, self.pcfg.icp_iterations)

    def _estimate_fast(self, P: FloatArray, normals: NDArray[np.floating] | None,
                       cam: FloatArray, view: FreeSpace | None = None,
                       ) -> tuple[FloatArray, float, float] | None:
        """The built-ins' path: face / mantle guesses (boxes, cylinders), ICP, FPFH fallback. Where
        there are several guesses (a cylinder lying or standing) and the frame's depth is given, each
        is judged by its fitness less its visible-surface violation: a cylinder laid down where it
        stands overhangs the measured outline."""
        o3d = self._o3d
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
        judge = view is not None and len(guesses) > 1
        best_key = (-np.inf, -np.inf)
        for T0 in guesses:
            T = self._icp(src, T0)
            if self.pcfg.translation_from_guess and kind in ("box", "cylinder"):
                # ICP cannot hold a flat face or a mantle along itself; the guess' extents can.
                T[:3, 3] = T0[:3, 3]
            fit, rmse = self.score(Pd, T)
            key = (fit - (self.visible_surface_violation(T, view) if judge else 0.0), -rmse)
            if best is None or key > best_key:
                best, best_key = (T, fit, rmse), key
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


def _fit_circle(q: FloatArray, r: float, cc: FloatArray, iterations: int) -> FloatArray:
    """Centre ``(2,)`` of the circle of radius ``r`` through the 2-D points ``q (n, 2)``: Gauss-Newton
    on ``|q - cc| - r`` from ``cc``, at most ``iterations`` steps."""
    for _ in range(iterations):
        dq = q - cc
        dist = np.linalg.norm(dq, axis=1) + 1e-12
        step, *_ = np.linalg.lstsq(-dq / dist[:, None], -(dist - r), rcond=None)
        cc = cc + step
        if np.linalg.norm(step) < 1e-6:
            break
    return np.asarray(cc)


END_FACE_DEG = 15.0  # a cylinder's end face: normals within this of their mean (ours)
END_FACE_BAND = 0.002  # ... and points within this of its plane, m (smoothed normals pass the
#                        angle test on the mantle's first mm below the rim; ours)


def _shifts(E: FloatArray, steps: tuple[float, ...]) -> FloatArray:
    """``(len(steps) ** k, 3)`` offsets: every combination of ``steps`` (metres) along the ``k``
    columns of ``E (3, k)``."""
    grids = np.meshgrid(*([np.asarray(steps)] * E.shape[1]), indexing="ij")
    return np.asarray(np.stack([g.ravel() for g in grids], axis=1) @ E.T)


def _axis_angle(axis: FloatArray, angle: float) -> FloatArray:
    """``(3, 3)`` rotation by ``angle`` (rad) about the unit ``axis``."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _principal_extents(P: FloatArray) -> FloatArray:
    """``(3,)`` extents of ``P (n, 3)`` along its principal axes, largest first."""
    c = P.mean(0)
    _w, V = np.linalg.eigh(np.cov((P - c).T))
    q = (P - c) @ V[:, ::-1]
    return np.sort(q.max(0) - q.min(0))[::-1]


def _top_view_axis(P: NDArray[np.floating]) -> tuple[float, float]:
    """Angle (rad) of the x-y principal axis of ``P (n, 3)`` and its anisotropy (minor / major
    eigenvalue: 1 = no principal axis)."""
    xy = np.asarray(P)[:, :2]
    w, V = np.linalg.eigh(np.cov((xy - xy.mean(0)).T))
    return float(np.arctan2(V[1, 1], V[0, 1])), float(w[0] / max(w[1], 1e-18))


def _top_view_extents(P: NDArray[np.floating]) -> FloatArray:
    """``(2,)`` extents of the x-y projection of ``P (n, 3)`` along its principal axes, largest first."""
    xy = np.asarray(P)[:, :2]
    c = xy.mean(0)
    _w, V = np.linalg.eigh(np.cov((xy - c).T))
    q = (xy - c) @ V[:, ::-1]
    return np.asarray(q.max(0) - q.min(0))


@dataclass(frozen=True)
class FreeSpace:
    """The measured depth of one frame, for the free-space test of pose hypotheses.

    depth: ``(H, W)`` metres (0 = no measurement); K: ``(3, 3)``; T_world_cam: ``(4, 4)``;
    floor_z: height of the bin floor (world z, m), or None: a part cannot reach below it.
    """

    depth: NDArray[np.float32]
    K: FloatArray
    T_world_cam: FloatArray
    floor_z: float | None = None

    @cached_property
    def nearest_depth(self) -> NDArray[np.float32]:
        """``(H, W)`` smallest depth within 2 pixels (0 where any of them has no measurement): a
        model point near a silhouette is not in free space because of a pixel's misalignment."""
        from scipy import ndimage

        return np.asarray(ndimage.minimum_filter(self.depth, size=5, mode="nearest"), np.float32)

    @cached_property
    def pixel_rays(self) -> FloatArray:
        """``(H, W, 3)`` camera-frame ray of each pixel, scaled to camera z = 1."""
        h, w = self.depth.shape
        vv, uu = np.mgrid[0:h, 0:w]
        return np.stack([(uu - self.K[0, 2]) / self.K[0, 0], (vv - self.K[1, 2]) / self.K[1, 1],
                         np.ones((h, w))], -1)

    @cached_property
    def padded_depth(self) -> NDArray[np.float64]:
        """The depth with ``_RENDER_PAD`` pixels of no measurement (0) around it."""
        return np.pad(np.asarray(self.depth, np.float64), _RENDER_PAD)

    def violations(self, points: NDArray[np.floating], mask: NDArray[np.bool_], margin: float) -> FloatArray:
        """``(H,)`` for each set of world points ``points[h][mask[h]]`` (``points (H, n, 3)``), the
        fraction of those with a measurement (:attr:`nearest_depth`) that lie more than ``margin`` (m)
        in front of it (in space the sensor saw through); 0 when none has a measurement (1 for an
        empty set). The cheap free-space term of the general path's pre-scores."""
        T = self.T_world_cam
        depth = self.nearest_depth
        H, n, _ = points.shape
        q = (np.asarray(points).reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]
        z = np.maximum(q[:, 2], 1e-6)
        with np.errstate(invalid="ignore", over="ignore"):
            uf = self.K[0, 0] * q[:, 0] / z + self.K[0, 2]
            vf = self.K[1, 1] * q[:, 1] / z + self.K[1, 2]
        front = (q[:, 2] > 1e-6) & np.isfinite(uf) & np.isfinite(vf) & (np.abs(uf) < 1e7) & (np.abs(vf) < 1e7)
        u = np.where(front, np.round(uf), -1).astype(np.int64)  # behind the camera or off any image: -1
        v = np.where(front, np.round(vf), -1).astype(np.int64)
        h, w = depth.shape
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h) & front & mask.reshape(-1)
        d = np.zeros(len(u))
        d[inside] = depth[v[inside], u[inside]]
        meas = (d > 0).reshape(H, n)
        bad = ((z < d - margin) & (d > 0)).reshape(H, n)
        cnt = meas.sum(1)
        return np.where(cnt > 0, bad.sum(1) / np.maximum(cnt, 1), np.where(mask.any(1), 0.0, 1.0))


def _sample(part: Part, n: int, rng: np.random.Generator) -> tuple[FloatArray, NDArray[np.int64]]:
    import trimesh

    pts, fid = trimesh.sample.sample_surface_even(part.mesh, n, seed=int(rng.integers(2**31)))
    return np.asarray(pts, dtype=np.float64), np.asarray(fid, dtype=np.int64)


# ---- the per-cycle entry point and its pool ---------------------------------------------------

_TOP_BAND = 0.002  # the top face of a resting part: points this far below its top, m (ours)
_COS75 = float(np.cos(np.radians(75.0)))
_SDF_CELL = 0.001  # distance-field grid of the general path's pre-scores, m (ours)
_RENDER_PAD = 12  # the verification's image shifts reach at most this far, px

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

    def candidates(self, segments: list[SegmentInput]) -> list[SegmentInput]:
        """The ``segments`` that may be one part, best candidates first: the top layer first (the
        segment's highest points in steps of the part's smallest extent: what lies on top is what a
        pick can reach), then larger segments first. A box's or cylinder's segment that fails the
        bounding-box gate (on all its points and on its current view) but is no larger than the part
        (a part on its end, a part partly hidden) goes to the general path; a mesh's segment must be
        no larger than the part."""
        est = self.estimator
        # The gate sees the merged segment, or else its current view: points carried over from
        # where a part lay before a neighbour's pick pushed it make the merged segment too big,
        # while the current view still shows one part (and is what it is then registered on).
        cur_ok = self.pcfg.pose_from_current
        layer = max(float(est.sorted_extents[-1]), 1e-3)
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
            out.append((-round(top / layer), -len(s.points), s.label, s))
        return [t[-1] for t in sorted(out, key=lambda t: t[:3])]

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
