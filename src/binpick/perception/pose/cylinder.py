"""The cylinder fast path: a cylinder's pose from its mantle or its end face.

The axis is the direction of least variance of the mantle's normals (the principal axis of the
segment to start), the extent along it gives the centre along the axis (anchored on the end facing
the camera when the far end is hidden), and a least-squares circle of the known radius the centre
across it (:meth:`CylinderPath.cyl_guess`). A cylinder seen end-on also gets the end face's guess
(:meth:`CylinderPath.cyl_end_guess`): the axis along the face's normal, the centre from its rim.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from binpick.geometry import make_pose
from binpick.perception.pose.geom import fit_circle, rotation_about
from binpick.perception.pose.model import PoseModel
from binpick.types import FloatArray

END_FACE_DEG = 15.0  # a cylinder's end face: normals within this of their mean (ours)
END_FACE_BAND = 0.002  # ... and points within this of its plane, m (smoothed normals pass the
#                        angle test on the mantle's first mm below the rim; ours)


class CylinderPath(PoseModel):
    """The cylinder part's mantle and end-face guesses."""

    def cyl_guess(self, P: FloatArray, camera: FloatArray,
                   normals: NDArray[np.floating] | None = None) -> list[FloatArray]:
        """Guesses ``[T_world_obj, ...]`` for a cylinder segment ``P (n, 3)`` (module doc): the
        mantle guess, then the end-face guess where the segment shows one (:meth:`cyl_end_guess`)."""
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
        R0 = rotation_about(ax)
        e1, e2 = R0[:, 1], R0[:, 2]
        q = np.c_[(P - c) @ e1, (P - c) @ e2]
        view = c - camera
        vd = np.array([view @ e1, view @ e2])
        vn = np.linalg.norm(vd)
        cc = fit_circle(q, r, q.mean(0) + (vd / vn * r * 0.5 if vn > 1e-9 else 0.0), 8)
        t = c + mid * ax + cc[0] * e1 + cc[1] * e2
        out = [make_pose(R0, t)]
        end = self.cyl_end_guess(P, camera, normals)
        if end is not None:
            out.append(end)
        return out

    def cyl_end_guess(self, P: FloatArray, camera: FloatArray,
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
        R0 = rotation_about(n)
        q = np.c_[(F - F.mean(0)) @ R0[:, 1], (F - F.mean(0)) @ R0[:, 2]]
        if np.ptp(q, axis=0).max() > 2 * r + 0.006:
            return None  # wider than the end face: a flat piece of something else
        from scipy.spatial import ConvexHull, QhullError

        try:
            rim = q[ConvexHull(q).vertices]  # the face's outline: its rim where it was seen
        except QhullError:  # degenerate (collinear) points: no face
            return None
        cc = fit_circle(rim, r, q.mean(0), 10)  # the rim is a circle of radius r
        if np.linalg.norm(cc - q.mean(0)) > r:
            return None
        top = float(np.median((F - F.mean(0)) @ n))
        t = F.mean(0) + top * n + cc[0] * R0[:, 1] + cc[1] * R0[:, 2] - n * (length / 2)
        return make_pose(R0, t)
