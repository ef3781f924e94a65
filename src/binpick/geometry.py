"""SE(3) helpers and the pinhole camera model, in one place.

Conventions used everywhere in binpick:

* A pose is a ``(4, 4) float64`` homogeneous transform ``T_a_b`` that maps points in frame
  ``b`` to frame ``a``: ``p_a = T_a_b @ p_b``.
* Units are metres and radians.
* The world frame has its origin at the centre of the bin's inner floor, z up.
* Camera frames follow the OpenCV convention: z forward (optical axis), x right, y down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

FloatArray = NDArray[np.float64]


def make_pose(R: NDArray[np.floating] | None = None, t: NDArray[np.floating] | None = None) -> FloatArray:
    """Build a pose from a ``(3, 3)`` rotation and a ``(3,)`` translation (metres)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def invert(T: NDArray[np.floating]) -> FloatArray:
    """Inverse of a rigid transform ``(..., 4, 4)`` without a general matrix inverse."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def backed_off(T: NDArray[np.floating], distance: float) -> FloatArray:
    """``(4, 4)`` copy of pose ``T`` moved ``distance`` (m) back along its own z axis: where a tool
    approaching along z starts (a grasp's or a push's approach pose, the rise after a stroke)."""
    A = np.array(T, dtype=np.float64)
    A[:3, 3] -= distance * A[:3, 2]
    return A


def transform_points(T: NDArray[np.floating], points: NDArray[np.floating]) -> FloatArray:
    """Apply pose ``T (4, 4)`` to ``points (N, 3)``; returns ``(N, 3)``."""
    P = np.asarray(points, dtype=np.float64)
    return P @ T[:3, :3].T + T[:3, 3]


def rotation_from_euler(seq: str, angles: NDArray[np.floating] | list[float]) -> FloatArray:
    """Rotation matrix ``(3, 3)`` from Euler angles (radians), e.g. ``("xyz", [r, p, y])``."""
    return Rotation.from_euler(seq, angles).as_matrix()


def random_rotation(rng: np.random.Generator) -> FloatArray:
    """A uniformly random rotation ``(3, 3)`` drawn from ``rng``."""
    return Rotation.random(random_state=rng).as_matrix()


def rotation_angle(R: NDArray[np.floating]) -> float:
    """Angle (radians) of rotation matrix ``R (3, 3)``, in ``[0, pi]``."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def look_at(eye: NDArray[np.floating], target: NDArray[np.floating],
            up: NDArray[np.floating] | None = None) -> FloatArray:
    """Camera pose ``T_world_cam`` at ``eye`` looking at ``target`` (OpenCV camera axes).

    ``up`` is the world direction that should appear towards the top of the image
    (default +x of the world, away from the robot, falls back to +y if parallel).
    """
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    z = target - eye
    n = np.linalg.norm(z)
    if n < 1e-12:
        raise ValueError("look_at: eye and target coincide")
    z /= n
    up_v = np.array([1.0, 0.0, 0.0]) if up is None else np.asarray(up, dtype=np.float64)
    if abs(float(np.dot(up_v, z))) > 0.999 * np.linalg.norm(up_v):
        up_v = np.array([0.0, 1.0, 0.0])
    y = -up_v + np.dot(up_v, z) * z  # image y points down, away from "up"
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return make_pose(np.column_stack([x, y, z]), eye)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a depth camera (pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, width: int, height: int, fov_x_deg: float, fov_y_deg: float) -> Intrinsics:
        """Intrinsics with the principal point at the image centre and the given full FOVs."""
        fx = (width / 2.0) / np.tan(np.radians(fov_x_deg) / 2.0)
        fy = (height / 2.0) / np.tan(np.radians(fov_y_deg) / 2.0)
        return cls(width, height, float(fx), float(fy), (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def K(self) -> FloatArray:
        """The ``(3, 3)`` camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_K(cls, K: NDArray[np.floating], width: int, height: int) -> Intrinsics:
        """Intrinsics from a ``(3, 3)`` camera matrix and the image size."""
        return cls(int(width), int(height), float(K[0, 0]), float(K[1, 1]),
                   float(K[0, 2]), float(K[1, 2]))


def rigid_pose(value: object, what: str = "pose") -> FloatArray:
    """``(4, 4)`` rigid transform from a ``(4, 4)`` nested list/array or 7 numbers ``x, y, z, qx, qy,
    qz, qw`` (metres; quaternion xyzw, normalised here). Raises ``ValueError`` naming ``what`` when
    the value is neither, not finite, or not rigid (rotation not orthonormal within 1e-6, a
    reflection, or a last row other than ``0 0 0 1``)."""
    try:
        A = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a 4x4 matrix or [x, y, z, qx, qy, qz, qw]") from None
    if not np.all(np.isfinite(A)):
        raise ValueError(f"{what} contains NaN or inf")
    if A.shape == (7,):
        q = A[3:]
        n = float(np.linalg.norm(q))
        if n < 1e-9:
            raise ValueError(f"{what}: the quaternion [qx, qy, qz, qw] is zero")
        return make_pose(Rotation.from_quat(q / n).as_matrix(), A[:3])
    if A.shape != (4, 4):
        raise ValueError(f"{what} must be a 4x4 matrix or [x, y, z, qx, qy, qz, qw] (got shape {A.shape})")
    R = A[:3, :3]
    err = float(np.abs(R @ R.T - np.eye(3)).max())
    if err > 1e-6 or np.linalg.det(R) < 0:
        raise ValueError(f"{what} is not a rigid transform: its rotation part is not a rotation "
                         f"(|R R^T - I| = {err:.2e}, det {np.linalg.det(R):.3f})")
    if not np.allclose(A[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{what} is not a rigid transform: last row {A[3].tolist()} is not [0, 0, 0, 1]")
    return A.copy()


def pose_xyz_quat(T: NDArray[np.floating]) -> tuple[list[float], list[float]]:
    """Position ``[x, y, z]`` (m) and quaternion ``[qx, qy, qz, qw]`` (scipy's xyzw order, w >= 0) of
    a pose ``(4, 4)``."""
    A = np.asarray(T, dtype=np.float64)
    q = Rotation.from_matrix(A[:3, :3]).as_quat()
    if q[3] < 0:
        q = -q
    return [float(v) for v in A[:3, 3]], [float(v) for v in q]
