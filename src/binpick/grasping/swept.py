"""The swept-volume feature of Section 3: where the neighbours' points lie in the fingers' path.

**The swept volume ``V``** of one grasp, in its TCP frame at the preshape pose (z = approach,
y = closing, x normal to the fingers' motion plane; ``theta`` = preshape opening, ``w, t, L`` =
finger width, thickness, length, ``D`` = approach distance, ``m`` = ``swept_margin``,
``Y = theta/2 + t + m``):

* approach phase: each finger, moving from the approach pose (``D`` back along -z) to the
  preshape pose, sweeps ``|x| <= w/2 + m``, ``theta/2 - m <= |y| <= Y``, ``-L - D - m <= z <= m``;
* grasp phase: the fingers closing from ``theta`` sweep the whole gap between them,
  ``|x| <= w/2 + m``, ``|y| <= Y``, ``-L - m <= z <= m`` (the target, which stops them, is
  removed from the cloud first, so whatever remains there is a neighbour in the fingers' way).

**Our reading of d(p) and h(p).** ``d(p)`` is measured along y inside the cross-section of ``V``
through ``p`` (the line through ``p`` parallel to y): the distance from ``p`` to the nearer end
of the segment of that line that lies in ``V`` and contains ``p``. In the grasp-phase zone this
segment is ``[-Y, Y]``, so ``d = Y - |y|``: 0 at a finger's outer face (plus margin), growing
towards the middle of the hand. Above the fingers (only swept while approaching) the segment is
one finger's slab, ``d = min(|y| - (theta/2 - m), Y - |y|)``. ``h(p)`` is the height of ``p``
above the bottom of ``V`` (the fingertip plane plus margin): ``h = m - z``. Front view (x out of
the page), TCP frame, z pointing down the page (not to scale)::

      y = -Y  -theta/2+m            0            theta/2-m  +Y
         |       |                  |                  |      |
         +-------+                                     +------+  z = -L - D - m (approach pose)
         |#######|  approach phase only: the two       |######|
         |#######|  finger slabs; d = distance to the  |######|
         |#######|  nearer y-face of the slab          |######|
         +-------+-------------------------------------+------+  z = -L - m (palm end of fingers)
         |                                                    |
         |<--- d --->p         grasp phase: the whole gap     |  ^
         |                     between the fingers (target    |  |
         |                     points removed); d = Y - |y|,  |  | h = m - z
         |                     to the nearer end (-Y or +Y)   |  |
         +----------------------------------------------------+  v z = +m: bottom of V
                                                                   (fingertips + margin)

Bins: ``j_y = min(floor(d / w_y), b_y - 1)`` and ``j_z = min(floor(h / w_z), b_z - 1)`` (the
paper's ``min(d/w_y, b_y)`` with 1-based bins: points beyond ``b * w`` go to the last bin).
The feature is the count of points per bin, flattened as ``f[j_y * b_z + j_z]``
(``(b_y * b_z,)`` float64; 25 values for the paper's 5 x 5).

**Chamfered fingertips** (``tip_chamfer_width`` c_w, ``tip_chamfer_height`` c_h, see
:mod:`binpick.hand`): near the tip the fingers' outer face is bevelled, so ``V``'s outer
bound in the grasp-phase zone is ``Y(z) = theta/2 + t(z) + m`` with ``t(z)`` falling linearly from
``t`` at ``z = -c_h`` to ``t - c_w`` at the tip, and ``d = Y(z) - |y|``. A neighbour's edge under
the bevel (which the finger never reaches) is outside ``V``; one the bevel slides on lies in the
bins of small ``d`` and ``h``.

**Target removal.** Points whose signed distance to the part mesh at the hypothesis pose is
below ``target_distance`` (on or inside the estimated target) are dropped.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from binpick.config import GraspingConfig, HandConfig
from binpick.geometry import FloatArray
from binpick.parts import Part
from binpick.types import ObjectHypothesis

if TYPE_CHECKING:
    from open3d.t.geometry import RaycastingScene


@dataclass(frozen=True)
class FeatureParams:
    """The parameters that define the feature (a trained model is only valid for the same ones)."""

    b_y: int
    b_z: int
    w_y: float
    w_z: float
    margin: float
    target_distance: float
    finger_width: float
    finger_thickness: float
    finger_length: float
    approach_distance: float
    tip_chamfer_width: float = 0.0
    tip_chamfer_height: float = 0.0

    @classmethod
    def from_config(cls, gcfg: GraspingConfig, hand: HandConfig) -> FeatureParams:
        return cls(
            gcfg.b_y,
            gcfg.b_z,
            gcfg.w_y,
            gcfg.w_z,
            gcfg.swept_margin,
            gcfg.target_distance,
            hand.finger_width,
            hand.finger_thickness,
            hand.finger_length,
            hand.approach_distance,
            hand.tip_chamfer_width,
            hand.tip_chamfer_height,
        )

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)

    @property
    def size(self) -> int:
        return self.b_y * self.b_z


def to_tcp(points: FloatArray, T_world_tcp: FloatArray) -> FloatArray:
    """World ``points (K, 3)`` into their candidates' TCP frames ``T_world_tcp (K, 4, 4)``."""
    R, t = T_world_tcp[:, :3, :3], T_world_tcp[:, :3, 3]
    return np.einsum("kji,kj->ki", R, points - t)


def finger_thickness_at(fp: FeatureParams, z: FloatArray) -> FloatArray:
    """Finger thickness (m) at TCP-frame heights ``z (K,)``: ``t`` above the fingertip chamfer,
    down to ``t - c_w`` at the tip (the profile of :func:`binpick.hand.finger_outer_y`)."""
    t, cw, ch = fp.finger_thickness, fp.tip_chamfer_width, fp.tip_chamfer_height
    if cw <= 0 or ch <= 0:
        return np.full(np.shape(z), t)
    return t - cw * (1.0 - np.clip(-np.asarray(z, dtype=np.float64) / ch, 0.0, 1.0))


def volume_dh(
    local: FloatArray, opening: FloatArray, fp: FeatureParams
) -> tuple[NDArray[np.bool_], FloatArray, FloatArray]:
    """Membership of TCP-frame points ``local (K, 3)`` in ``V`` (opening ``(K,)``) and their d, h (m)."""
    m = fp.margin
    x, y, z = local[:, 0], local[:, 1], local[:, 2]
    ay = np.abs(y)
    inner = opening / 2 - m
    in_x = np.abs(x) <= fp.finger_width / 2 + m
    grasp_zone = (z >= -fp.finger_length - m) & (z <= m)
    approach_zone = (z >= -fp.finger_length - fp.approach_distance - m) & (z < -fp.finger_length - m)
    Y = opening / 2 + finger_thickness_at(fp, z) + m  # the chamfered outer face near the tip
    inside = in_x & (ay <= Y) & (grasp_zone | (approach_zone & (ay >= inner)))
    d = np.where(grasp_zone, Y - ay, np.minimum(ay - inner, Y - ay))
    h = m - z
    return inside, d, h


def bin_index(d: FloatArray, h: FloatArray, fp: FeatureParams) -> NDArray[np.int64]:
    """Flat bin ``j_y * b_z + j_z`` of each ``(d, h)`` (m), beyond ``b * w`` clamped to the last bin."""
    jy = np.clip(np.floor(d / fp.w_y), 0, fp.b_y - 1).astype(np.int64)
    jz = np.clip(np.floor(h / fp.w_z), 0, fp.b_z - 1).astype(np.int64)
    return jy * fp.b_z + jz


class XYGrid:
    """Points bucketed in a uniform grid over world x-y (the cloud of a bin is nearly 2.5-D).

    ``query_boxes`` returns every point whose (x, y) lies in the cells overlapping each query
    rectangle, fully vectorised: within one grid row the cells' points are contiguous.
    """

    def __init__(self, points: FloatArray, cell: float = 0.005):
        self.points = points
        self.cell = float(cell)
        if len(points) == 0:
            self.origin, self.nx, self.ny = np.zeros(2), 0, 0
            self.order, self.start = np.zeros(0, np.int64), np.zeros(1, np.int64)
            return
        self.origin = points[:, :2].min(axis=0)
        ij = np.floor((points[:, :2] - self.origin) / self.cell).astype(np.int64)
        self.nx, self.ny = int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1
        flat = ij[:, 1] * self.nx + ij[:, 0]
        self.order = np.argsort(flat, kind="stable")
        counts = np.bincount(flat, minlength=self.nx * self.ny)
        self.start = np.concatenate([[0], np.cumsum(counts)])

    def query_boxes(self, lo: FloatArray, hi: FloatArray) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """``(box, point)`` pairs for x-y rectangles ``lo, hi (N, 2)`` (world, m)."""
        n = len(lo)
        if self.nx == 0 or n == 0:
            e = np.zeros(0, dtype=np.int64)
            return e, e
        i0 = np.clip(np.floor((lo[:, 0] - self.origin[0]) / self.cell), 0, self.nx - 1).astype(np.int64)
        i1 = np.clip(np.floor((hi[:, 0] - self.origin[0]) / self.cell), 0, self.nx - 1).astype(np.int64)
        j0 = np.clip(np.floor((lo[:, 1] - self.origin[1]) / self.cell), 0, self.ny - 1).astype(np.int64)
        j1 = np.clip(np.floor((hi[:, 1] - self.origin[1]) / self.cell), 0, self.ny - 1).astype(np.int64)
        far = self.origin + self.cell * np.array([self.nx, self.ny])
        empty = np.any(hi < self.origin, axis=1) | np.any(lo >= far, axis=1)
        rows = np.where(empty, 0, j1 - j0 + 1)
        box = np.repeat(np.arange(n), rows)
        j = j0[box] + (np.arange(len(box)) - np.repeat(np.cumsum(rows) - rows, rows))
        a = self.start[j * self.nx + i0[box]]
        b = self.start[j * self.nx + i1[box] + 1]
        ln = b - a
        total = int(ln.sum())
        seg = np.repeat(np.arange(len(a)), ln)
        pos = np.arange(total) - np.repeat(np.cumsum(ln) - ln, ln) + a[seg]
        return box[seg], self.order[pos]


class TargetMasks:
    """Which cloud points lie on each hypothesis' target, computed lazily per hypothesis.

    ``masks[j]`` is ``(P,)`` bool: True where world ``points (P, 3)`` have a signed distance to
    the part mesh placed at ``hypotheses[j].T_world_obj`` below ``distance`` (m; negative =
    inside), i.e. points on or inside the estimated target.
    """

    def __init__(
        self,
        points: ArrayLike,
        part: Part,
        hypotheses: list[ObjectHypothesis] | tuple,
        distance: float,
        grid: XYGrid | None = None,
    ):
        self.points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        self.part, self.hypotheses, self.distance = part, list(hypotheses), float(distance)
        self.grid = grid if grid is not None else XYGrid(self.points)
        self._scene: RaycastingScene | None = None
        self._cache: dict[int, NDArray[np.bool_]] = {}
        self._radius = float(np.max(np.linalg.norm(part.mesh.vertices, axis=1))) + self.distance

    def __len__(self) -> int:
        return len(self.hypotheses)

    def __getitem__(self, j: int) -> NDArray[np.bool_]:
        j = int(j)
        if j not in self._cache:
            self._cache[j] = self._compute(j)
        return self._cache[j]

    def _compute(self, j: int) -> NDArray[np.bool_]:
        out = np.zeros(len(self.points), dtype=bool)
        T = np.asarray(self.hypotheses[j].T_world_obj, dtype=np.float64)
        c = T[None, :2, 3]
        _, idx = self.grid.query_boxes(c - self._radius, c + self._radius)
        if idx.size:
            local = (self.points[idx] - T[:3, 3]) @ T[:3, :3]
            out[idx[self.signed_distance(local) < self.distance]] = True
        return out

    def signed_distance(self, local: FloatArray) -> FloatArray:
        """Signed distance (m, negative inside) of part-frame points ``(K, 3)`` to the part.

        Exact formulas for the built-in primitives (box, cylinder along x), Open3D otherwise.
        """
        part = self.part
        if part.kind in ("box", "cylinder"):
            if part.kind == "box":
                q = np.abs(local) - np.asarray(part.dims) / 2
            else:
                r, length = part.dims
                q = np.stack(
                    [np.abs(local[:, 0]) - length / 2, np.hypot(local[:, 1], local[:, 2]) - r], axis=1
                )
            return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
        import open3d as o3d

        # the ignores: open3d's stub of Tensor(np_array, dtype=None, device=None) lacks the defaults
        if self._scene is None:
            self._scene = o3d.t.geometry.RaycastingScene()
            self._scene.add_triangles(
                o3d.core.Tensor(np.asarray(self.part.mesh.vertices, dtype=np.float32)),  # type: ignore[call-overload]
                o3d.core.Tensor(np.asarray(self.part.mesh.faces, dtype=np.uint32)),  # type: ignore[call-overload]
            )
        return self._scene.compute_signed_distance(o3d.core.Tensor(local.astype(np.float32))).numpy()  # type: ignore[call-overload]


def target_mask(
    points: FloatArray, part: Part, hypotheses: list[ObjectHypothesis], distance: float
) -> NDArray[np.bool_]:
    """``(e, P)`` bool: all of :class:`TargetMasks` at once."""
    tm = TargetMasks(points, part, hypotheses, distance)
    return np.stack([tm[j] for j in range(len(tm))]) if len(tm) else np.zeros((0, len(tm.points)), bool)


class SweptFeaturizer:
    """Swept-volume features of many candidates against one merged cloud.

    points: ``(P, 3)`` world, metres (the merged cloud); on_target: per hypothesis ``j`` a
    ``(P,)`` mask of the target's points, ``on_target[j]`` (a :class:`TargetMasks`, an ``(e, P)``
    array, or None: nothing removed). Build once per cloud, call for many grasps.
    """

    def __init__(self, points: ArrayLike, fp: FeatureParams, on_target=None):
        self.points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        self.fp = fp
        self.on_target = on_target
        self.grid = XYGrid(self.points)
        self._rows: NDArray[np.bool_] | None = None
        self._filled: set[int] = set()

    def _target_rows(self, js: NDArray[np.int64]) -> NDArray[np.bool_]:
        """``(e, P)`` target masks with at least rows ``js`` filled in."""
        ot = self.on_target
        if isinstance(ot, np.ndarray):
            return ot
        if self._rows is None:
            self._rows = np.zeros((len(ot), len(self.points)), dtype=bool)
        for j in js.tolist():
            if j not in self._filled:
                self._rows[j] = ot[j]
                self._filled.add(j)
        return self._rows

    @classmethod
    def for_scene(
        cls, points: ArrayLike, part: Part, hypotheses: list[ObjectHypothesis] | tuple, fp: FeatureParams
    ) -> SweptFeaturizer:
        """A featurizer that removes each hypothesis' target points (lazily, per hypothesis)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        f = cls(pts, fp)
        f.on_target = TargetMasks(pts, part, hypotheses, fp.target_distance, f.grid)
        return f

    def _pairs(
        self, T: FloatArray, opening: FloatArray
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        """Candidate/point pairs that may lie in V, and which of V's three boxes found them.

        V is covered by three boxes: 0 = the grasp-phase zone, 1/2 = the +y/-y finger slabs above
        it (approach phase only). Each box's world x-y bounding rectangle is queried and the hits
        outside its world z range dropped (in a 30-part pile most of a column); a point is
        later kept only for the box whose zone it lies in, so none is counted twice.
        """
        fp = self.fp
        n = len(T)
        m, t, L, D = fp.margin, fp.finger_thickness, fp.finger_length, fp.approach_distance
        hx = np.full(n, fp.finger_width / 2 + m)
        Y = opening / 2 + t + m
        slab_y = (Y + opening / 2 - m) / 2
        boxes = (  # (centre y, centre z, half y, half z) in the TCP frame
            (np.zeros(n), np.full(n, -L / 2), Y, np.full(n, L / 2 + m)),
            (slab_y, np.full(n, -L - m - D / 2), (Y - opening / 2 + m) / 2, np.full(n, D / 2)),
            (-slab_y, np.full(n, -L - m - D / 2), (Y - opening / 2 + m) / 2, np.full(n, D / 2)),
        )
        cs, ps, zs = [], [], []
        absR = np.abs(T[:, :3, :3])
        for k, (cy, cz, hy, hz) in enumerate(boxes):
            centre = T[:, :3, 3] + cy[:, None] * T[:, :3, 1] + cz[:, None] * T[:, :3, 2]
            reach = np.einsum("nij,nj->ni", absR, np.stack([hx, hy, hz], axis=1))
            c, p = self.grid.query_boxes(centre[:, :2] - reach[:, :2], centre[:, :2] + reach[:, :2])
            # the box's world z range too: in a pile most of an x-y column lies below the fingertips
            pz = self.points[p, 2]
            keep = (pz >= centre[c, 2] - reach[c, 2]) & (pz <= centre[c, 2] + reach[c, 2])
            c, p = c[keep], p[keep]
            cs.append(c)
            ps.append(p)
            zs.append(np.full(len(c), k, dtype=np.int64))
        return np.concatenate(cs), np.concatenate(ps), np.concatenate(zs)

    def inside(
        self,
        T_world_tcp: FloatArray,
        opening: ArrayLike,
        hyp_index: ArrayLike | None = None,
        remove_target: bool = True,
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray, FloatArray]:
        """Points in each candidate's V: ``(cand, point, d, h)`` flat arrays over the hits."""
        T = np.asarray(T_world_tcp, dtype=np.float64).reshape(-1, 4, 4)
        th = np.broadcast_to(np.asarray(opening, dtype=np.float64), (len(T),))
        c, p, box = self._pairs(T, th)
        if remove_target and self.on_target is not None and hyp_index is not None and len(c):
            hyp = np.broadcast_to(np.asarray(hyp_index, dtype=np.int64), (len(T),))
            rows = self._target_rows(np.unique(hyp))
            keep = ~rows[hyp[c], p]  # a cheap lookup before any transform
            c, p, box = c[keep], p[keep], box[keep]
        if len(c) == 0:
            e = np.zeros(0, dtype=np.int64)
            return e, e, np.zeros(0), np.zeros(0)
        R, t = T[:, :3, :3], T[:, :3, 3]
        q = self.points[p] - t[c]
        local = np.stack([np.einsum("kj,kj->k", q, R[c, :, i]) for i in range(3)], axis=1)
        ok, d, h = volume_dh(local, th[c], self.fp)
        in_grasp_zone = local[:, 2] >= -self.fp.finger_length - self.fp.margin
        ok &= np.where(box == 0, in_grasp_zone, ~in_grasp_zone & ((box == 1) == (local[:, 1] > 0)))
        c, p, d, h = c[ok], p[ok], d[ok], h[ok]
        return c, p, d, h

    def __call__(
        self, T_world_tcp: FloatArray, opening: ArrayLike, hyp_index: ArrayLike | None = None
    ) -> FloatArray:
        """Features ``(N, b_y*b_z)`` float64 (point counts) of candidates ``T_world_tcp (N, 4, 4)``."""
        T = np.asarray(T_world_tcp, dtype=np.float64).reshape(-1, 4, 4)
        c, _, d, h = self.inside(T, opening, hyp_index)
        b = bin_index(d, h, self.fp)
        k = self.fp.size
        return np.bincount(c * k + b, minlength=len(T) * k).reshape(len(T), k).astype(np.float64)
