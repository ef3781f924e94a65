"""A part's proper rotational symmetry group, found from its mesh.

:func:`find_symmetry` tests candidate rotations about axes through the centre of mass (the part
frame's origin) on points sampled over the surface: a rotation is a symmetry when every rotated
sample (and every rotated vertex) lies within ``tolerance`` metres of the surface.

Candidate axes are the principal axes of inertia; when two or three principal moments coincide
(a square prism, a hexagonal prism, a cube: the principal axes are not unique) the directions
of the convex hull's facet normals, vertices and edge midpoints are added, and for a unique axis
the directions in the plane perpendicular to it. About each axis the largest ``n`` in 2..``max_order``
with a rotation by ``2 pi / n`` that passes is its order; an axis about which rotations by
angles that are no rational fraction of a turn (1 rad, 2.5 rad) pass is an axis of continuous
symmetry (a body of revolution). The group is the closure of the passing rotations.

The result is a :class:`Symmetry`: the discrete rotations and, for a body of revolution, its axis
(then only the 2-fold flips perpendicular to the axis are kept as discrete elements: rotations
about the axis are covered by the axis).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from binpick.geometry import FloatArray, rotation_angle

DEFAULT_TOLERANCE_M = 0.0005  # (ours) half a millimetre: well below the sensor's noise
MAX_ORDER = 12
_CONTINUOUS_ANGLES = (1.0, 2.5, 0.37)  # no rational fraction of a turn


@dataclass(frozen=True)
class Symmetry:
    """The part's symmetry group, for pose scoring.

    discrete: ``(K, 3, 3)`` rotations (object frame) that map the part onto itself,
        identity included.
    axis: ``(3,)`` unit axis of continuous rotational symmetry (object frame), or None.
    """

    discrete: NDArray[np.float64]
    axis: NDArray[np.float64] | None = None

    @property
    def order(self) -> int:
        """Number of discrete elements (0 stands for infinitely many is not used: see ``axis``)."""
        return len(self.discrete)

    def describe(self) -> str:
        """A short human-readable name of the group (e.g. ``"D6 (12 rotations)"``, ``"revolution
        about (1, 0, 0) with flips"``)."""
        if self.axis is not None:
            a = ", ".join(f"{v:.2f}" for v in self.axis)
            return f"revolution about ({a})" + (" with flips" if self.order > 1 else "")
        k = self.order
        if k == 1:
            return "none (C1)"
        if k == 24:
            return "cube (O, 24 rotations)"
        if k == 12 and _has_order(self.discrete, 3) and not _has_order(self.discrete, 6):
            return "tetrahedral (T, 12 rotations)"
        n = max(_axis_orders(self.discrete).values(), default=1)
        if k == n:
            return f"C{n} ({k} rotations)"
        if k == 2 * n or (n == 2 and k == 4):
            return f"D{n} ({k} rotations)"
        return f"{k} rotations"

    def rotation_error(self, R_est: NDArray[np.floating], R_true: NDArray[np.floating]) -> float:
        """Smallest rotation angle (radians) between two part orientations, modulo symmetry."""
        best = np.pi
        for S in self.discrete:
            R_rel = (R_true @ S).T @ R_est  # residual in the object frame
            if self.axis is None:
                ang = rotation_angle(R_rel)
            else:
                # Remove the free rotation about the axis: only the axis' own tilt counts.
                a = self.axis
                cosang = float(np.clip(np.dot(R_rel @ a, a), -1.0, 1.0))
                ang = float(np.arccos(cosang))
            best = min(best, ang)
        return best

    def rotation_errors(self, R_est: NDArray[np.floating], R_true: NDArray[np.floating]) -> FloatArray:
        """``(N,)`` :meth:`rotation_error` of each of ``R_est (N, 3, 3)`` against one ``R_true``."""
        Re = np.asarray(R_est, np.float64).reshape(-1, 3, 3)
        Rt = np.asarray(R_true, np.float64)
        return self._relative_errors(np.einsum("ji,njk->nik", Rt, Re))

    def pairwise_errors(self, R: NDArray[np.floating]) -> FloatArray:
        """``(N, N)`` :meth:`rotation_error` between every two of ``R (N, 3, 3)``."""
        Rs = np.asarray(R, np.float64).reshape(-1, 3, 3)
        n = len(Rs)
        M = np.einsum("aji,bjk->abik", Rs, Rs).reshape(n * n, 3, 3)  # R_a^T R_b
        return self._relative_errors(M).reshape(n, n)

    def _relative_errors(self, M: FloatArray) -> FloatArray:
        """``(K,)`` :meth:`rotation_error` of relative rotations ``M (K, 3, 3)`` (``R_true^T R_est``;
        that of element S is ``S^T M``), for every element at once."""
        S = np.asarray(self.discrete, np.float64)
        if self.axis is None:  # trace(S^T M) = <S, M>
            c = (M.reshape(-1, 9) @ S.reshape(-1, 9).T - 1.0) / 2.0
        else:  # a^T S^T M a = (S a) . (M a)
            c = (M @ self.axis) @ (S @ self.axis).T
        return np.asarray(np.arccos(np.clip(c.max(axis=1), -1.0, 1.0)), np.float64)

    def same_direction(self, u: NDArray[np.floating], v: NDArray[np.floating],
                       tol: float = np.radians(1.0)) -> bool:
        """Whether the part-frame unit directions ``u`` and ``v (3,)`` are one direction modulo the
        group (an element maps ``v`` within ``tol`` radians of ``u``): two resting poses whose world up
        they are are one resting pose, turned about the vertical."""
        return self.closest_direction(u, v)[0] < tol

    def closest_direction(self, u: NDArray[np.floating], v: NDArray[np.floating]) -> tuple[float, FloatArray]:
        """The image of the part-frame unit direction ``v (3,)`` under the group that lies closest
        to ``u (3,)``: ``(angle (rad) between them, that image (3,))``; for a body of revolution the
        image turned about the axis towards ``u``."""
        u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
        best: tuple[float, FloatArray] = (np.inf, np.asarray(v, np.float64))
        for S in self.discrete:
            w = S @ v
            if self.axis is not None:
                a = self.axis
                u_perp, w_perp = u - (u @ a) * a, w - (w @ a) * a
                n = float(np.linalg.norm(u_perp))
                if n > 1e-9:
                    w = (w @ a) * a + float(np.linalg.norm(w_perp)) * u_perp / n
            ang = float(np.arccos(np.clip(w @ u, -1.0, 1.0)))
            if ang < best[0]:
                best = (ang, w)
        return best

    def equivalents(self, steps: int = 12) -> FloatArray:
        """``(M, 3, 3)`` rotations standing for the whole group: the discrete elements, and for a
        body of revolution each combined with ``steps`` turns about the axis (for comparing or
        de-duplicating poses)."""
        if self.axis is None:
            return np.asarray(self.discrete)
        turns = Rotation.from_rotvec(np.outer(np.arange(steps) * 2 * np.pi / steps, self.axis)).as_matrix()
        return np.einsum("aij,bjk->abik", self.discrete, turns).reshape(-1, 3, 3)


def _axis_orders(G: NDArray[np.floating]) -> dict[int, int]:
    out: dict[int, int] = {}
    for i, R in enumerate(G):
        ang = rotation_angle(R)
        if ang > 1e-6:
            out[i] = round(2 * np.pi / ang)
    return out


def _has_order(G: NDArray[np.floating], n: int) -> bool:
    return any(v == n for v in _axis_orders(G).values())


class _Tester:
    """Whether a rotation maps the mesh onto itself within a tolerance."""

    def __init__(self, mesh: trimesh.Trimesh, tolerance: float, samples: int, seed: int) -> None:
        import open3d as o3d

        self._o3d = o3d
        pts, _ = trimesh.sample.sample_surface_even(mesh, samples, seed=seed)
        self.points = np.vstack([np.asarray(pts, np.float64), np.asarray(mesh.vertices, np.float64)])
        self.tolerance = tolerance
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),  # type: ignore[call-overload]
                                 o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))  # type: ignore[call-overload]

    def error(self, R: NDArray[np.floating]) -> float:
        """Largest distance (m) of a rotated sample to the surface."""
        q = (self.points @ np.asarray(R).T).astype(np.float32)
        d = self.scene.compute_distance(self._o3d.core.Tensor(q)).numpy()  # type: ignore[call-overload]
        return float(d.max())

    def passes(self, R: NDArray[np.floating]) -> bool:
        """``error(R) <= tolerance``, rejecting most failures on a 1-in-16 subsample first."""
        q = (self.points[::16] @ np.asarray(R).T).astype(np.float32)
        d = self.scene.compute_distance(self._o3d.core.Tensor(q)).numpy()  # type: ignore[call-overload]
        if float(d.max()) > self.tolerance:
            return False
        return self.error(R) <= self.tolerance


def _rot(axis: NDArray[np.floating], angle: float) -> FloatArray:
    return np.asarray(Rotation.from_rotvec(np.asarray(axis, np.float64) * angle).as_matrix())


def _unique_axes(dirs: list[FloatArray], cos_tol: float = np.cos(np.radians(1.0))) -> list[FloatArray]:
    out: list[FloatArray] = []
    for d in dirs:
        n = float(np.linalg.norm(d))
        if n < 1e-9:
            continue
        u = d / n
        if all(abs(float(u @ v)) < cos_tol for v in out):
            out.append(u)
    return out


def _close_group(gens: list[FloatArray], limit: int = 200) -> FloatArray:
    G = [np.eye(3)]
    frontier = [np.eye(3)]

    def known(R: FloatArray) -> bool:
        return any(np.allclose(R, S, atol=1e-6) for S in G)

    while frontier and len(G) < limit:
        nxt = []
        for A in frontier:
            for B in gens:
                C = A @ B
                U, _s, Vt = np.linalg.svd(C)  # keep it orthonormal
                C = U @ Vt
                if not known(C):
                    G.append(C)
                    nxt.append(C)
        frontier = nxt
    return np.stack(G)


def _canonical_axis(a: FloatArray) -> FloatArray:
    """``a`` with the sign that makes its largest component positive."""
    return a if a[int(np.argmax(np.abs(a)))] > 0 else -a


def find_symmetry(mesh: trimesh.Trimesh, tolerance: float = DEFAULT_TOLERANCE_M, max_order: int = MAX_ORDER,
                  samples: int = 3000, seed: int = 0) -> Symmetry:
    """The proper rotational symmetry group of ``mesh`` (part frame, centred on its centre of
    mass), within ``tolerance`` metres (see the module doc). Deterministic for a given ``seed``."""
    m = mesh
    test = _Tester(m, tolerance, samples, seed)
    moments, vecs = trimesh.inertia.principal_axis(m.moment_inertia)
    vecs = np.asarray(vecs, np.float64)  # rows are the axes
    moments = np.asarray(moments, np.float64)
    scale = max(float(np.max(np.abs(moments))), 1e-30)
    same = [[abs(moments[i] - moments[j]) < 1e-3 * scale for j in range(3)] for i in range(3)]
    n_same = sum(sum(r) for r in same) - 3  # ordered pairs of coinciding moments
    cands: list[FloatArray] = [vecs[i] for i in range(3)]
    if n_same == 2:  # one unique axis u
        k = next(i for i in range(3) if sum(same[i]) == 1)
        u = vecs[k]
        if all(test.passes(_rot(u, ang)) for ang in _CONTINUOUS_ANGLES):
            return _revolution(test, _canonical_axis(u))
        # 2-fold flip axes lie in the plane perpendicular to u: hull facet normals, vertices and edge
        # midpoints projected on it, and bisectors of the other principal axes
        hull = m.convex_hull
        e = hull.edges_unique
        mids = 0.5 * (hull.vertices[e[:, 0]] + hull.vertices[e[:, 1]])
        pts = np.vstack([hull.facets_normal, hull.vertices, mids])
        b1 = vecs[(k + 1) % 3]
        b2 = np.cross(u, b1)
        x, y = pts @ b1, pts @ b2
        ok = np.hypot(x, y) > 1e-6
        th = np.unique(np.round(np.degrees(np.mod(np.arctan2(y[ok], x[ok]), np.pi)) * 2) / 2)
        th = np.r_[th, [90.0 / n for n in range(1, max_order + 1)]]
        cands = [u, *[np.cos(np.radians(t)) * b1 + np.sin(np.radians(t)) * b2 for t in np.unique(th)]]
    elif n_same > 0:  # isotropic inertia (cube, regular polyhedra)
        hull = m.convex_hull
        e = hull.edges_unique
        cands += [np.asarray(n, np.float64) for n in hull.facets_normal]
        cands += [np.asarray(v, np.float64) for v in hull.vertices]
        cands += list(0.5 * (hull.vertices[e[:, 0]] + hull.vertices[e[:, 1]]))
    C = np.asarray(cands, np.float64)
    C = C[np.linalg.norm(C, axis=1) > 1e-9]
    C /= np.linalg.norm(C, axis=1, keepdims=True)
    C *= np.where(C[np.arange(len(C)), np.argmax(np.abs(C), axis=1)] < 0, -1.0, 1.0)[:, None]
    _, first = np.unique(np.round(C * 50), axis=0, return_index=True)  # coarse pre-filter
    axes = _unique_axes([C[i] for i in sorted(first)])
    if len(axes) > 200:
        axes = axes[:200]
    continuous: FloatArray | None = None
    gens: list[FloatArray] = []
    orders: list[tuple[FloatArray, int]] = []
    for a in axes:
        if continuous is not None and abs(float(a @ continuous)) > 0.999:
            continue
        if not test.passes(_rot(a, np.pi)) and not any(test.passes(_rot(a, 2 * np.pi / n))
                                                       for n in (3, 5, 7)):
            continue
        if all(test.passes(_rot(a, ang)) for ang in _CONTINUOUS_ANGLES):
            if continuous is None:
                continuous = _canonical_axis(a)
            continue
        for n in range(max_order, 1, -1):
            if test.passes(_rot(a, 2 * np.pi / n)):
                R = _rot(a, 2 * np.pi / n)
                # an axis a fraction of a degree off a found one passes within the tolerance too: it
                # adds nothing (and would keep the group from closing)
                G = _close_group(gens) if gens else np.eye(3)[None]
                if any(rotation_angle(R @ S.T) < np.radians(3.0) for S in G):
                    break
                orders.append((a, n))
                gens.append(R)
                break
    if continuous is not None:
        return _revolution(test, continuous)
    G = _close_group(gens) if gens else np.eye(3)[None]
    return Symmetry(G)


def _revolution(test: _Tester, axis: FloatArray) -> Symmetry:
    """A body of revolution about ``axis``: rotations about it are covered by the axis; a flip
    perpendicular to it (any such axis will do: a canonical one is tried) is kept when it passes."""
    h = np.eye(3)[int(np.argmin(np.abs(axis)))]
    p = np.cross(axis, h)
    p /= np.linalg.norm(p)
    flip = _rot(p, np.pi)
    discrete = np.stack([np.eye(3), flip]) if test.passes(flip) else np.eye(3)[None]
    return Symmetry(discrete, axis)


def same_group(a: Symmetry, b: Symmetry, trials: int = 64, seed: int = 0) -> bool:
    """True when two symmetries give the same error for random orientation pairs (they describe the
    same group, whatever their elements' order or the flip axis chosen)."""
    rng = np.random.default_rng(seed)
    Rs = Rotation.random(trials, random_state=rng).as_matrix()
    if (a.axis is None) != (b.axis is None):
        return False
    return all(abs(a.rotation_error(R, np.eye(3)) - b.rotation_error(R, np.eye(3))) < 1e-6 for R in Rs)
