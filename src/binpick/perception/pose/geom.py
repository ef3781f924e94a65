"""Small geometry helpers of pose estimation (rotations, circle fit, principal and top-view extents,
shift grids); every array in world or part-frame metres."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from binpick.parts import Part
from binpick.types import FloatArray


def rotation_about(axis: NDArray[np.floating]) -> FloatArray:
    """Any rotation whose first column is the unit ``axis (3,)``."""
    x = np.asarray(axis, dtype=np.float64)
    x = x / np.linalg.norm(x)
    h = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(h, x)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])



def fit_circle(q: FloatArray, r: float, cc: FloatArray, iterations: int) -> FloatArray:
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



def shifts(E: FloatArray, steps: tuple[float, ...]) -> FloatArray:
    """``(len(steps) ** k, 3)`` offsets: every combination of ``steps`` (metres) along the ``k``
    columns of ``E (3, k)``."""
    grids = np.meshgrid(*([np.asarray(steps)] * E.shape[1]), indexing="ij")
    return np.asarray(np.stack([g.ravel() for g in grids], axis=1) @ E.T)


def axis_angle(axis: FloatArray, angle: float) -> FloatArray:
    """``(3, 3)`` rotation by ``angle`` (rad) about the unit ``axis``."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def principal_extents(P: FloatArray) -> FloatArray:
    """``(3,)`` extents of ``P (n, 3)`` along its principal axes, largest first."""
    c = P.mean(0)
    _w, V = np.linalg.eigh(np.cov((P - c).T))
    q = (P - c) @ V[:, ::-1]
    return np.sort(q.max(0) - q.min(0))[::-1]


def top_view_axis(P: NDArray[np.floating]) -> tuple[float, float]:
    """Angle (rad) of the x-y principal axis of ``P (n, 3)`` and its anisotropy (minor / major
    eigenvalue: 1 = no principal axis)."""
    xy = np.asarray(P)[:, :2]
    w, V = np.linalg.eigh(np.cov((xy - xy.mean(0)).T))
    return float(np.arctan2(V[1, 1], V[0, 1])), float(w[0] / max(w[1], 1e-18))


def top_view_extents(P: NDArray[np.floating]) -> FloatArray:
    """``(2,)`` extents of the x-y projection of ``P (n, 3)`` along its principal axes, largest first."""
    xy = np.asarray(P)[:, :2]
    c = xy.mean(0)
    _w, V = np.linalg.eigh(np.cov((xy - c).T))
    q = (xy - c) @ V[:, ::-1]
    return np.asarray(q.max(0) - q.min(0))



def sample_surface(part: Part, n: int, rng: np.random.Generator) -> tuple[FloatArray, NDArray[np.int64]]:
    import trimesh

    pts, fid = trimesh.sample.sample_surface_even(part.mesh, n, seed=int(rng.integers(2**31)))
    return np.asarray(pts, dtype=np.float64), np.asarray(fid, dtype=np.int64)

