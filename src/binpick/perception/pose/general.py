"""The general path: the pose of any mesh part from one segment.

Hypotheses from the part's stable resting poses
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
inner mantle, would otherwise capture the segment). Each is then verified against the
measured depth (:mod:`binpick.perception.pose.verify`, with ``verify_slack_px`` pixels of slack);
when none passes, each resting pose's best pre-scored hypothesis is verified as it is
(``verify_unrefined``: ICP slides the end face of a pin standing on its collar onto a lying one).
Candidates are ranked by fitness minus this violation (and minus the
share of model points below the floor); the best ``verify_finalists`` distinct ones within
``FINALIST_MARGIN`` are each refined: polished (the model's visible points registered
point-to-point onto the segment, against ICP's slide along flat faces; kept when it costs
nothing, since in a pile it can tilt a part); lying on the floor within ``rest_snap_deg``
of a resting pose (modulo the part's symmetry: a ring on its mantle rests so at any turn),
tilted onto it; with its top face in view, turned about that face's normal to fit the face's
measured outline (``outline_yaw``: point-to-plane ICP leaves a flat top free to turn, a prism
standing on its end face by 3-14 deg); and, on the floor, placed horizontally by the middle of
its top face's measured extents (``top_face_centre``: point-to-plane ICP lets a flat top slide by
1-3 mm); the refinement's own
test allows one pixel of slack (``REFINE_SLACK_PX``). The best refined finalist wins. FPFH +
RANSAC is the fallback. A box or cylinder segment that fails its gate but
is no larger than the part (a part on its end) is re-tried on this path.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from binpick.geometry import make_pose
from binpick.perception.cloud import voxel_downsample
from binpick.perception.pose.geom import axis_angle, rotation_about, shifts, top_view_axis, top_view_extents
from binpick.perception.pose.verify import FreeSpace, Verification
from binpick.types import FloatArray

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

#: general path: the best this many times ``refine_hypotheses`` rotations (by their coarse shift's
#: cost) try the finer shift levels (ours)
FINE_SHIFT_FACTOR = 6

#: general path: a hypothesis within this of a resting pose's tilt (modulo symmetry) counts as that
#: resting pose when each resting pose's best is verified without ICP (``verify_unrefined``), deg (ours)
REST_CLASS_DEG = 5.0

#: general path, the outline yaw (``perception.outline_yaw``): the top face is the largest flat face
#: whose normal lies within this of the camera ray, deg (ours)
OUTLINE_FACE_DEG = 40.0
#: the outline yaw's support-function directions, and the segment's largest extents averaged in
#: each (ours: 72 directions or the single largest extent left 1.2-1.3 deg median on the hexagonal
#: prism's flat scenes, 144 and 3 left 0.7)
OUTLINE_DIRECTIONS = 144
OUTLINE_TOP_K = 3
#: the turns the outline yaw tries (either way, at most half the symmetry period), and their step, deg
#: (ours: ICP left the hexagonal prism 0-14 deg off)
OUTLINE_WINDOW_DEG = 15.0
OUTLINE_STEP_DEG = 0.25
#: the outline yaw is not used when the outlines' residual exceeds this, m (ours: the right fits of
#: pose_timing's prisms left 0.3-1.2 mm; partly hidden ones in piles 1.5-3.5 mm, some turned by 5-15 deg)
OUTLINE_MAX_RMS = 0.0015
#: the outline yaw is used only where the seen model's outline has no principal axis across the top
#: face's normal (the second moments' ratio at least this, the hypotheses' rule too): a regular prism
#: on its end, a gear blank. An elongated outline's axis holds the turn for ICP and the polish
#: (ours: with the outline yaw the tall trapezoid went 0.26 -> 0.71 deg median, a 50 mm hexagonal bar
#: on its side 0.29 -> 0.59)
OUTLINE_ISOTROPY = 0.75

_TOP_BAND = 0.002  # the top face of a resting part: points this far below its top, m (ours)
_COS75 = float(np.cos(np.radians(75.0)))
_SDF_CELL = 0.001  # distance-field grid of the general path's pre-scores, m (ours)


def _seen_within_75(normals: FloatArray, to_camera: FloatArray) -> NDArray[np.bool_]:
    """``(n,)`` whether surface elements of unit ``normals (n, 3)`` face the camera within 75 deg of
    their normal (the sensor's incidence limit) along ``to_camera (n, 3)`` (element to camera)."""
    return np.asarray(np.einsum("ij,ij->i", normals, to_camera) > _COS75 * np.linalg.norm(to_camera, axis=1))


class GeneralPath(Verification):
    """The general path for any mesh (module doc): :meth:`estimate_general`."""

    _sdf: tuple[FloatArray, NDArray[np.float32]] | None = None  # the distance field, built on first use

    def _visible_offset(self, R: FloatArray, view_dir: FloatArray) -> FloatArray:
        """Centroid (part frame rotated by ``R``) of the model points facing ``view_dir``: where the
        segment's centroid sits relative to the part's origin."""
        facing = (self.model_normals @ R.T) @ view_dir > 0.2
        q = self.model_points[facing] if facing.sum() >= 10 else self.model_points
        return np.asarray(q.mean(0) @ R.T)

    def _distinct(self, poses: list[tuple[FloatArray, FloatArray]]) -> list[FloatArray]:
        """The poses ``(R, t)`` in order, each left out when one kept before it lies within 3 degrees
        (modulo symmetry) and 2 mm (all pairs compared in one batch)."""
        if not poses:
            return []
        Rs = np.asarray([R for R, _t in poses])
        ts = np.asarray([t for _R, t in poses])
        near = np.linalg.norm(ts[:, None] - ts[None], axis=2) < 0.002
        same = near & (self.part.symmetry.pairwise_errors(Rs) < np.radians(3.0))
        keep = np.zeros(len(poses), bool)
        for i in range(len(poses)):
            keep[i] = not np.any(same[i, :i] & keep[:i])
        return [make_pose(Rs[i], ts[i]) for i in np.flatnonzero(keep)]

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
        seg_angle, seg_aniso = top_view_axis(P)
        seg_ext = top_view_extents(P)
        out: list[tuple[FloatArray, FloatArray]] = []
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
                period = 360.0 / self.order_about(R0.T[:, 2])
                yaws = list(np.radians(np.arange(0.0, period - 1e-6, 10.0))) if period > 1e-6 else [0.0]
            for yaw in yaws:
                cz, sz = np.cos(yaw), np.sin(yaw)
                R = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]]) @ R0
                t = c - self._visible_offset(R, view_dir)
                out.append((R, t))
                if floor_z is not None:  # resting on the floor: its height is known
                    out.append((R, np.array([t[0], t[1], floor_z + h])))
        rots = self._axis_rotations(P)
        for R, off in zip(rots, self._seen_offsets(rots, camera - c), strict=True):
            out.append((R, c - off))
        return self._distinct(out)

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
        facing, seen = self.seen_from(np.einsum("kji,j->ki", Rs, cam_rel))
        out = []
        for r, R in enumerate(Rs):
            q = pts[seen[r]] if seen[r].sum() >= 10 else pts[facing[r]]
            if len(q) < 10:
                q = self.model_points
            out.append(np.asarray(q.mean(0) @ R.T))
        return out

    def estimate_general(self, P: FloatArray, cam: FloatArray,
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
        E = rotation_about(cam - P.mean(0))
        shifted, c = self._best_shifts(np.asarray(guesses), shifts(E[:, 1:], SHIFT_LEVELS[0]), coarse_costs)
        top = np.argsort(c, kind="stable")[: FINE_SHIFT_FACTOR * pc.refine_hypotheses]
        c[top] = costs(shifted[top])
        for steps in SHIFT_LEVELS[1:]:
            shifted[top], c[top] = self._best_shifts(shifted[top], shifts(E, steps), costs)
        order = np.argsort(c, kind="stable")[: 3 * pc.refine_hypotheses]
        refined = [self.icp(src, shifted[i], cap, 10, cam) for i in order]
        c2 = costs(refined)
        coarse = [(-float(c2[i]), refined[i]) for i in np.argsort(c2, kind="stable")]
        # Verification: fitness minus the visible-surface violation (render and compare), with
        # the model's image free to slide by verify_slack_px pixels (an offset the refinement
        # below still removes); min_fitness gates on it too.
        slack = pc.verify_slack_px
        scored = []
        for _f, T in coarse[: pc.refine_hypotheses]:
            T = self.icp(src, T, None, 2 * pc.icp_iterations, cam)
            scored.append((self.score(Pd, T)[0], T))
        cands = self._verified(scored, view, slack)
        if pc.verify_unrefined and (not cands or cands[0][0] < pc.min_fitness):
            # none verified: each resting pose's best pre-scored hypothesis is verified as it is (ICP
            # can slide a small segment, a standing pin's end face, off a right pose onto another)
            unrefined = self._best_per_rest(shifted[top], c[top], top)
            scored += [(self.score(Pd, shifted[i])[0], shifted[i]) for i in unrefined]
            cands = self._verified(scored, view, slack)
        if not cands or cands[0][0] < pc.min_fitness:
            Tg = self.fpfh(src, Pd)
            if Tg is not None:
                T = self.icp(src, Tg)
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
            if not any(self.same_pose(T, Q) for _v, Q in finalists):
                finalists.append((v, T))
        best: tuple[float, FloatArray, float, float] | None = None
        for _v, T0 in finalists:
            T, fit, rmse = self._refine(src, Pd, P, T0, cam, view)
            val = fit - self.visible_surface_violation(T, view, slack) if len(finalists) > 1 else fit
            if best is None or (val, -rmse) > (best[0], -best[3]):
                best = (val, T, fit, rmse)
        assert best is not None
        return best[1], best[2], best[3]

    def _best_per_rest(self, Ts: FloatArray, costs: FloatArray, index: NDArray[np.int64]) -> list[int]:
        """For each resting pose, the entry of ``index`` whose pose of ``Ts (H, 4, 4)`` tilts within
        ``REST_CLASS_DEG`` of it (modulo the part's symmetry) at the least of ``costs (H,)``."""
        best: dict[int, tuple[float, int]] = {}
        for T, cost, i in zip(Ts, costs, index, strict=True):
            u = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # the world's up in the part frame
            for k, R0 in enumerate(self.rest_rotations):
                ang, _w = self.part.symmetry.closest_direction(u, R0.T @ np.array([0.0, 0.0, 1.0]))
                if ang < np.radians(REST_CLASS_DEG):
                    if k not in best or cost < best[k][0]:
                        best[k] = (float(cost), int(i))
                    break
        return [i for _c, i in best.values()]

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
            if any(self.same_pose(T, Q, 0.002, 3.0) for _v, Q in out):
                continue
            if fit < top:
                out.append((fit - 1.0, T))
                continue
            v = fit - self.visible_surface_violation(T, view, slack)
            top = max(top, v)
            out.append((v, T))
        return sorted(out, key=lambda c: -c[0])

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
        snapped = False
        if view is not None and view.floor_z is not None and pc.rest_snap_deg > 0:
            Q2 = self._rest_snap(T, view.floor_z)
            if Q2 is not None:
                v2 = value(Q2)
                if v2[0] >= val - 0.03:
                    T, (val, fit, rmse) = Q2, v2
                    snapped = True
        steps: list[Callable[[FloatArray], FloatArray | None]] = []
        if pc.outline_yaw:
            steps.append(lambda Q: self._outline_yaw(Q, P, cam))
        if snapped and pc.top_face_centre:
            steps.append(lambda Q: self._centre_on_top_face(Q, P, cam))
        for step in steps:  # each kept when fitness minus violation drops by at most 0.03
            Q3 = step(T)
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
        seen = _seen_within_75(mn, d)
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

    @cached_property
    def _top_facets(self) -> tuple[FloatArray, FloatArray]:
        """The part's flat faces (trimesh's coplanar facets and its single triangles, part frame):
        ``(k, 3)`` unit normals and ``(k,)`` areas (m^2)."""
        mesh = self.part.mesh
        in_facet = np.zeros(len(mesh.faces), bool)
        for f in mesh.facets:
            in_facet[f] = True
        normals = np.vstack([np.reshape(mesh.facets_normal, (-1, 3)), mesh.face_normals[~in_facet]])
        areas = np.r_[np.reshape(mesh.facets_area, -1), mesh.area_faces[~in_facet]]
        return normals, areas

    def _outline_yaw(self, T: FloatArray, P: FloatArray, cam: FloatArray) -> FloatArray | None:
        """The turn about the normal of the posed part's top face (its largest flat face within
        ``OUTLINE_FACE_DEG`` of the camera ray) that fits the segment's outline: point-to-plane ICP
        leaves a flat top free to turn about its normal (a prism standing on its end face: 3-14 deg
        off), and only its outline holds it.

        Seen along that normal, the outline of the model's surface that the camera sees within
        75 deg (its convex hull) and that of the segment's points are compared by their support
        functions ``h(phi)`` (the largest extent along each of ``OUTLINE_DIRECTIONS`` directions,
        the segment's as the mean of its ``OUTLINE_TOP_K`` largest against noise): for each turn
        within ``OUTLINE_WINDOW_DEG`` (at most half the part's symmetry period about the normal) in
        ``OUTLINE_STEP_DEG`` steps the difference is fitted by least squares with an offset and a
        shift (the sensor loses a band of the outline at the depth edge, and not quite the same on
        every side), and the turn leaving the least residual wins (interpolated between steps). The
        pose turned so about the normal through its origin (position kept), or None: no top face
        in view, a face of a body of revolution's axis, an outline with a principal axis (the seen
        model's second moments across the normal in a ratio under ``OUTLINE_ISOTROPY``), or a
        residual over ``OUTLINE_MAX_RMS`` (a partly hidden part, a neighbour's points)."""
        from scipy.spatial import ConvexHull, QhullError

        R, t = T[:3, :3], T[:3, 3]
        view = cam - t
        view /= np.linalg.norm(view)
        normals, areas = self._top_facets
        up = (normals @ R.T) @ view > np.cos(np.radians(OUTLINE_FACE_DEG))
        if not up.any():
            return None
        k = np.flatnonzero(up)[int(np.argmax(areas[up]))]
        order = self.order_about(normals[k])
        if not np.isfinite(order):
            return None  # the end face of a body of revolution: turning it changes nothing
        a = R @ normals[k]
        E = rotation_about(a)[:, 1:]  # (3, 2): a right-handed basis of the plane across a
        p = self.model_points @ R.T
        d = cam - t - p
        seen_pts = _seen_within_75(self.model_normals @ R.T, d)
        if seen_pts.sum() < 10:
            return None
        w = np.linalg.eigvalsh(np.cov((p[seen_pts] @ E).T))
        if w[0] < OUTLINE_ISOTROPY * w[1]:
            return None  # an elongated outline: its principal axis holds the turn
        mesh = self.part.mesh
        V = np.asarray(mesh.vertices) @ R.T  # relative to the part's origin
        centres = V[mesh.faces].mean(1)
        d = cam - t - centres
        seen = _seen_within_75(np.asarray(mesh.face_normals) @ R.T, d)
        if not seen.any():
            return None
        model = V[np.unique(mesh.faces[seen])] @ E
        q = (P - t) @ E
        try:
            model = model[ConvexHull(model).vertices]
            rim = q[ConvexHull(q).vertices]
        except QhullError:  # fewer than 3 points, or all on a line
            return None
        # the model's support function on the turns' fine grid of directions, once: turned by th
        # it is h(phi - th), an index shift (OUTLINE_DIRECTIONS divides the fine grid)
        fine = round(360.0 / OUTLINE_STEP_DEG)
        step = 2 * np.pi / fine
        psi = np.arange(fine) * step
        h_fine = (model @ np.stack([np.cos(psi), np.sin(psi)])).max(0)
        every = fine // OUTLINE_DIRECTIONS
        phi = psi[::every]
        U = np.c_[np.cos(phi), np.sin(phi)]
        # a segment point among the OUTLINE_TOP_K largest along some direction lies beyond the
        # least extent of the segment's hull (less the spread of a few points): the rest are left out
        reach = max(float((rim @ U.T).max(0).min()) - 0.003, 0.0)
        q = q[np.einsum("ij,ij->i", q, q) >= reach ** 2]
        if len(q) < OUTLINE_TOP_K:
            return None
        proj = q @ U.T  # (n, D)
        h_seg = -np.partition(-proj, OUTLINE_TOP_K - 1, axis=0)[:OUTLINE_TOP_K].mean(0)
        half = min(OUTLINE_WINDOW_DEG, 180.0 / order)
        n_half = int(np.floor(half / OUTLINE_STEP_DEG + 1e-9))
        shift = np.arange(-n_half, n_half + 1)
        turns = shift * step
        h_model = h_fine[(np.arange(len(phi))[None] * every - shift[:, None]) % fine]  # (K, D)
        Q, _r = np.linalg.qr(np.c_[np.ones(len(phi)), U])  # the offset and the shift
        res = h_seg[None] - h_model
        res -= (res @ Q) @ Q.T
        cost = (res ** 2).mean(1)
        i = int(np.argmin(cost))
        if cost[i] > OUTLINE_MAX_RMS ** 2:
            return None
        turn = float(turns[i])
        if 0 < i < len(turns) - 1:
            den = cost[i - 1] - 2 * cost[i] + cost[i + 1]
            if den > 0:
                turn += 0.5 * float(cost[i - 1] - cost[i + 1]) / float(den) * step
        out = T.copy()
        out[:3, :3] = axis_angle(a, turn) @ R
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
        Q = np.eye(3) if s < 1e-12 else axis_angle(axis / s, float(np.arctan2(s, u @ u0)))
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
            pts, nrm = self.model_points[::stride], self.model_normals[::stride]
            # facing the camera, n . (c - p) > 0.1 |c - p|, from part-frame products (c: the camera
            # in each pose's part frame), without posing the model's normals
            c = np.einsum("hi,hij->hj", cam - t, R)
            dot = c @ nrm.T - (nrm * pts).sum(1)
            dist2 = (c * c).sum(1)[:, None] - 2.0 * (c @ pts.T) + (pts * pts).sum(1)
            facing = (dot > 0) & (dot * dot > 0.01 * dist2)
            # the posed model points straight into the camera frame: p (R^T Rc) + (t - tc) Rc
            Tc = view.T_world_cam
            A = np.matmul(R.transpose(0, 2, 1), Tc[:3, :3])
            qc = np.matmul(pts[None], A) + ((t - Tc[:3, 3]) @ Tc[:3, :3])[:, None]
            margin = self.pcfg.free_space_margin
            out += view.violations_cam(qc, facing, margin)
            if view.floor_z is not None:
                z = pts @ R[:, 2, :].T + t[:, 2]  # (m, H) world heights
                out += (z < view.floor_z - margin).mean(0)
        return np.asarray(out)

    def _polish(self, src: object, T: FloatArray, cam: FloatArray) -> FloatArray:
        """Against ICP's slide along flat faces: the model's visible points are registered
        point-to-point onto the segment (a model outline sticking out beyond the segment's is pulled
        in), then the segment once more point-to-plane onto the model."""
        o3d = self._o3d
        reg = o3d.pipelines.registration
        for _ in range(2):
            T = self.icp(src, T, None, self.pcfg.icp_iterations)
            vis = self.visible_model_points(T, cam)
            if len(vis) < 10:
                break
            res = reg.registration_icp(
                o3d.geometry.PointCloud(o3d.utility.Vector3dVector(vis)), src, 2 * self.pcfg.inlier_distance,
                np.eye(4), reg.TransformationEstimationPointToPoint(False),
                reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=30))
            T = np.asarray(res.transformation) @ T
        return self.icp(src, T, None, self.pcfg.icp_iterations)
