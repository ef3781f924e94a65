"""The box fast path: a box's pose from its dominant face.

The dominant face (the largest cluster of patch normals, then a least-squares plane through the
points near it) gives the face normal; the face's in-plane moments give its axes, and its extent,
matched against the box's faces, tells which box axis is which; the face centre comes from the
extent, anchored on the edge facing the camera when the far edge is hidden
(:meth:`BoxPath.box_guess`). With ``box_refine = "face"`` (default) the face-based pose is kept
when it scores at least ``min_fitness``: measured on the simulator's sensor (ragged edges, lateral
noise) ICP turned a box's yaw by a median 2.1 degrees (p90 4.6) with little but its top face to
hold, while the face moments gave 0.7 degrees. Seen obliquely, the position is corrected along the
axes whose side faces the camera sees (:meth:`BoxPath.hold_by_side_faces`).
"""

from __future__ import annotations

import numpy as np

from binpick.geometry import make_pose
from binpick.perception.pose.geom import rotation_about
from binpick.perception.pose.model import PoseModel
from binpick.types import FloatArray

#: boxes seen obliquely (:meth:`BoxPath.hold_by_side_faces`), all ours, measured on 42 deg views:
#: the top face more than this far from facing the camera, deg
SIDE_FACE_TILT_DEG = 20.0
#: points whose normals lie within 30 deg of a box axis for its side face to count as seen
SIDE_FACE_POINTS = 30
#: how far below the floor a face assignment may put the box before it is the last choice (m; the
#: floor estimate and the face plane are each good to about a millimetre)
FLOOR_SLACK = 0.005
#: the corrected pose is kept unless its fitness is lower than the face pose's by more than this
SIDE_FACE_FITNESS_LOSS = 0.02


class BoxPath(PoseModel):
    """The box part's face-based guess and its side-face correction."""

    def box_guess(self, P: FloatArray, Nrm: FloatArray, camera: FloatArray,
                  floor_z: float | None = None) -> list[FloatArray]:
        """``[T_world_obj]`` from the segment's dominant face (module doc), or ``[]`` when fewer
        than 10 points have normals or the face has fewer than 10 points. ``P``, ``Nrm``: ``(n, 3)``
        world points and their normals; ``camera``: ``(3,)`` camera position; ``floor_z``: the bin
        floor's height (world z, m), or None. With a floor, a face that faces up is not taken for
        a face whose box would then reach more than ``FLOOR_SLACK`` below the floor: a partly
        hidden 60 x 30 mm top showing 30 x 20 mm is not a block standing on its end 40 mm into the
        floor (the only part a 30-part deep demo left, seed 0)."""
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
        R0 = rotation_about(n)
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
            low = face.mean(0)[2] - dims[k] * n[2]  # the box's far face, for a face that faces up
            if floor_z is not None and n[2] > 0.5 and low < floor_z - FLOOR_SLACK:
                err += 1.0  # through the floor: only when every other face is too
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

    def hold_by_side_faces(self, P: FloatArray, Nrm: FloatArray, camera: FloatArray, Pd: FloatArray,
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
        T = self.icp(src, T0)
        t = t0.copy()
        for a in seen:
            t += float((T[:3, 3] - t0) @ R[:, a]) * R[:, a]
        T1 = T0.copy()
        T1[:3, 3] = t
        fit, rmse = self.score(Pd, T1)
        return (T1, fit, rmse) if fit >= fit0 - SIDE_FACE_FITNESS_LOSS else face_pose
