"""Segmentation of one depth frame into part-sized segments.

1. **Bin removal.** The bin's geometry is known: points outside its inner volume (shrunk by
   ``wall_margin``) are walls or the outside world. The floor is the plane z = 0, *confirmed*
   by a least-squares plane fit to the points near it; when the fit disagrees by more than
   ``floor_check_tolerance`` (a bin that is not where the config says) the fitted plane is used.
   Points less than ``floor_margin`` above the floor are floor.
2. **Local convexity (in the spirit of LCCP, Stein 2014), in image space.** Each pixel stands for
   a small patch: the point image is smoothed over a ``normal_window`` window and a patch normal
   is taken from neighbours ``normal_step`` pixels apart. Two patches are joined across a convex
   (or flat) boundary and cut across a concave one sharper than ``concave_angle_deg``
   (``(n_a - n_b) . (x_a - x_b) < 0``). Neighbouring pixels whose depths jump by more than
   ``depth_jump`` are cut too (the probe found this necessary for touching round parts). Cut pixels
   are removed, the rest labelled by 4-connectivity, and the labels grown back into the cut pixels
   across depth-continuous neighbours.
   This runs on every ``seg_stride``-th pixel (rows and columns); labels and patch normals are
   carried back to every full-resolution pixel of the same depth, so pose estimation sees all
   points.
3. **Splitting flush tops.** Touching box tops at one height leave no geometric boundary. A
   segment whose top-view area exceeds ``split_area_ratio`` times the part's footprint (its largest
   face; for a mesh the area it covers seen from above in its most probable resting pose) is split
   into ``k = round(area / face area)`` pieces by k-means on x-y, then by alternately assigning
   each point to the nearest fitted part footprint (a rectangle of the part's two largest extents)
   and refitting the footprints.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from binpick.config import BinConfig, PerceptionConfig
from binpick.parts import Part
from binpick.perception.cloud import backproject, bin_mask, bin_roi, validate_frame
from binpick.types import DepthFrame, FloatArray

#: a part's segment may be as small as this share of its smallest stable top view: a pin standing on
#: its collar shows its shaft's end (28 % of the collar's disk) cut off from the collar by the depth
#: jump, less the sensor's dropout along the outline (ours, measured: on the simulated sensor's
#: default view, 4.25 mm^2 cells, the shafts' ends of 9 standing pins held 8-11 cells of the disk's
#: 67; 0.15 kept 7 of them, 0.1 all 9)
KEEP_VIEW_FRACTION = 0.1
#: ... and never smaller than this many cells (the pose gates need 10 points; ours)
MIN_SEGMENT_CELLS = 5


@dataclass(frozen=True)
class Segmentation:
    """Segmented object points of one frame (the bin removed).

    points: ``(N, 3)`` world, metres; normals: ``(N, 3)`` unit, towards the camera.
    labels: ``(N,)`` int64 segment label (0..S-1), ``-1`` for points in no segment.
    pixels: ``(N, 2)`` int (row, col) of each point in the frame, ``-1`` for points from earlier views.
    floor_offset: height of the floor the segmentation used at the bin centre, m (0 = as configured).
    """

    points: FloatArray
    normals: FloatArray
    labels: NDArray[np.int64]
    pixels: NDArray[np.int64]
    floor_offset: float = 0.0
    grid_points: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def n_segments(self) -> int:
        return int(self.labels.max()) + 1 if len(self.labels) and self.labels.max() >= 0 else 0

    def segment(self, label: int) -> FloatArray:
        """``(n, 3)`` points of segment ``label``."""
        return self.points[self.labels == label]


def _fit_floor(pw: FloatArray, cand: NDArray[np.bool_]) -> tuple[float, float, float] | None:
    """Least-squares plane z = a x + b y + c through the candidate floor points, refitted on its inliers.

    The floor is the lowest surface: when a good share of the candidates lie clearly below the
    fitted plane (the tops of thin parts covering much of the floor outnumber the floor pixels
    seen between them), the plane is fitted again to the points below it.
    """
    p = pw[cand]
    if len(p) < 50:
        return None
    if len(p) > 4000:
        p = p[:: len(p) // 4000]
    coef = np.zeros(3)
    for _lower in range(3):
        keep = np.ones(len(p), bool)
        for _ in range(3):
            A = np.c_[p[keep, 0], p[keep, 1], np.ones(int(keep.sum()))]
            coef, *_ = np.linalg.lstsq(A, p[keep, 2], rcond=None)
            res = p[:, 2] - (coef[0] * p[:, 0] + coef[1] * p[:, 1] + coef[2])
            keep = np.abs(res) < 0.003
            if keep.sum() < 30:
                return None
        below = res < -0.004
        if below.sum() < max(50, 0.05 * len(p)):
            break
        p = p[below]
    return float(coef[0]), float(coef[1]), float(coef[2])


def _shift(a: NDArray, dr: int, dc: int, fill: float | bool | int) -> NDArray:
    """``out[r, c] = a[r + dr, c + dc]`` with ``fill`` outside."""
    out = np.full_like(a, fill)
    h, w = a.shape[:2]
    rs, re = max(0, -dr), min(h, h - dr)
    cs, ce = max(0, -dc), min(w, w - dc)
    out[rs:re, cs:ce] = a[rs + dr:re + dr, cs + dc:ce + dc]
    return out


def object_mask(frame: DepthFrame, bin_cfg: BinConfig, pcfg: PerceptionConfig,
                ) -> tuple[FloatArray, NDArray[np.bool_], tuple[int, int, int, int], float]:
    """The bin removed from a frame.

    Returns the world point image of the bin's image region ``roi = (r0, r1, c0, c1)``
    (``(r1 - r0, c1 - c0, 3)``), the mask of its pixels on objects, ``roi`` and the floor offset
    used (m).
    """
    validate_frame(frame, pcfg.max_depth)
    roi = bin_roi(frame, bin_cfg)
    pw, valid = backproject(frame, roi)
    inside = valid & bin_mask(pw, bin_cfg, margin=pcfg.wall_margin)
    with np.errstate(invalid="ignore"):
        cand = inside & (np.abs(pw[..., 2]) < 0.012)
    height = pw[..., 2]
    offset = 0.0
    fit = _fit_floor(pw, cand)
    if fit is not None:
        a, b, c = fit
        lx, ly, _ = bin_cfg.inner_size
        corners = np.array([[sx * lx / 2, sy * ly / 2] for sx in (-1, 1) for sy in (-1, 1)])
        dev = np.abs(a * corners[:, 0] + b * corners[:, 1] + c)
        if dev.max() > pcfg.floor_check_tolerance:
            height = pw[..., 2] - (a * pw[..., 0] + b * pw[..., 1] + c)
            offset = c
    with np.errstate(invalid="ignore"):
        obj = inside & (height > pcfg.floor_margin)
    # Isolated floor-noise pixels: keep object pixels with at least 4 object pixels in their 3x3.
    obj &= ndimage.uniform_filter(obj.astype(np.float32), 3, mode="constant") > 3.5 / 9
    return pw, obj, roi, offset


def segment_frame(frame: DepthFrame, bin_cfg: BinConfig, pcfg: PerceptionConfig,
                  part: Part | Sequence[Part] | None = None) -> Segmentation:
    """Segment one frame (see the module docstring). With ``part``, oversized segments are split.
    A mixed bin's kinds (a sequence): fragments and segments are judged by the smallest kind, and
    segments split by the kind of the largest footprint (a segment larger than it holds several)."""
    kinds = (part,) if isinstance(part, Part) else tuple(part or ())
    pw, obj, roi, offset = object_mask(frame, bin_cfg, pcfg)
    st = pcfg.grid_ray_stride
    gp = pw[::st, ::st].reshape(-1, 3)
    gp = gp[bin_mask(gp, bin_cfg)]
    empty = Segmentation(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64),
                         np.zeros((0, 2), np.int64), offset, gp)
    if not obj.any():
        return empty
    rows, cols = np.nonzero(obj)
    pad = pcfg.normal_window + pcfg.normal_step + 1
    r0, r1 = max(0, rows.min() - pad), min(obj.shape[0], rows.max() + pad + 1)
    c0, c1 = max(0, cols.min() - pad), min(obj.shape[1], cols.max() + pad + 1)
    m_full = obj[r0:r1, c0:c1]
    depth_full = frame.depth[roi[0]:roi[1], roi[2]:roi[3]][r0:r1, c0:c1].astype(np.float64)
    k = pcfg.seg_stride
    m = m_full[::k, ::k]
    Pw = pw[r0:r1:k, c0:c1:k]
    P = [np.where(m, Pw[..., i], 0.0).astype(np.float32) for i in range(3)]
    depth = depth_full[::k, ::k]
    cam = frame.T_world_cam[:3, 3]
    jump = pcfg.depth_jump * (1.0 + 0.5 * (k - 1))

    # Patches: window-averaged points over object pixels (normalised box filter), float32.
    f32 = np.float32
    w = max(3, round(pcfg.normal_window / k))
    H, W = m.shape
    cnt = ndimage.uniform_filter(m.astype(f32), w, mode="constant")
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = np.where(cnt > 1e-6, 1.0 / cnt, np.nan).astype(f32)
    S = [ndimage.uniform_filter(P[i], w, mode="constant") * inv for i in range(3)]
    s = max(1, round(pcfg.normal_step / k))
    dx = [np.full((H, W), np.nan, f32) for _ in range(3)]
    dy = [np.full((H, W), np.nan, f32) for _ in range(3)]
    for i in range(3):
        dx[i][:, s:-s] = S[i][:, 2 * s:] - S[i][:, :-2 * s]
        dy[i][s:-s, :] = S[i][2 * s:, :] - S[i][:-2 * s, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        N = [dx[1] * dy[2] - dx[2] * dy[1], dx[2] * dy[0] - dx[0] * dy[2], dx[0] * dy[1] - dx[1] * dy[0]]
        nrm = np.sqrt(N[0] ** 2 + N[1] ** 2 + N[2] ** 2)
        facing = sum(N[i] * (f32(cam[i]) - S[i]) for i in range(3))
        sgn = np.where(facing < 0, -1.0, 1.0).astype(f32) / nrm
        N = [n * sgn for n in N]
    okn = m & np.isfinite(N[0]) & np.isfinite(N[1]) & np.isfinite(N[2])

    # Cuts: depth jumps to a 4-neighbour, concave boundaries between patches s pixels apart.
    cos_t = np.cos(np.radians(pcfg.concave_angle_deg))
    cut = np.zeros_like(m)
    d32 = depth.astype(f32)
    for a_, b_ in (((slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                   ((slice(None, -1), slice(None)), (slice(1, None), slice(None)))):
        dj = m[a_] & m[b_] & (np.abs(d32[b_] - d32[a_]) > jump)
        cut[a_] |= dj
        cut[b_] |= dj
    for a_, b_ in (((slice(None), slice(None, -s)), (slice(None), slice(s, None))),
                   ((slice(None, -s), slice(None)), (slice(s, None), slice(None)))):
        with np.errstate(invalid="ignore"):
            conv = sum((N[i][a_] - N[i][b_]) * (S[i][a_] - S[i][b_]) for i in range(3))
            ang = sum(N[i][a_] * N[i][b_] for i in range(3))
        cc_ = okn[a_] & okn[b_] & (conv < 0) & (ang < cos_t)
        cut[a_] |= cc_
        cut[b_] |= cc_
    core = m & ~cut
    if pcfg.erode_iterations > 0:  # break thin bridges through partly visible gaps
        core = ndimage.binary_erosion(core, iterations=pcfg.erode_iterations)
    lab, n = ndimage.label(core)
    if n == 0:
        return empty
    # Fragments much smaller than a part face: unlabel them and let the neighbours grow into them.
    px_area = (k * float(np.median(depth[m])) / frame.K[0, 0]) ** 2
    min_px = pcfg.min_segment_points  # fragments below this are absorbed by their neighbours
    if kinds:
        # a mesh's part on its end shows its smallest resting top view: fragments are judged by that
        least = min(footprint_area(p) if p.kind != "mesh" else p.smallest_view_area for p in kinds)
        min_px = max(min_px, int(pcfg.fragment_fraction * least / px_area))
    keep_px = min(min_segment_cells(p, pcfg, px_area) for p in kinds or (None,))  # smaller are dropped
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    small = sizes < min_px
    small[0] = False
    lab[small[lab]] = 0
    if pcfg.erode_iterations > 0:
        # A thin part (a ring's wall, a bracket's leg seen edge-on) can vanish under the erosion:
        # an uneroded component that kept no eroded one is labelled as it is.
        lab_u, nu = ndimage.label(m & ~cut)
        kept = np.zeros(nu + 1, bool)
        kept[lab_u[lab > 0]] = True
        add = ~kept & (np.bincount(lab_u.ravel(), minlength=nu + 1) >= min_px)
        add[0] = False
        if add.any():
            new_ids = np.where(add, lab.max() + np.cumsum(add), 0)
            lab = np.where(lab > 0, lab, new_ids[lab_u])
    # Grow labels back across depth-continuous neighbours.
    for _ in range(2 * s + 2 + 2 * pcfg.erode_iterations):
        todo = m & (lab == 0)
        if not todo.any():
            break
        grown = 0
        for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            lq = _shift(lab, dr, dc, 0)
            ok = todo & (lq > 0) & (np.abs(_shift(d32, dr, dc, 0.0) - d32) < jump)
            lab[ok] = lq[ok]
            todo &= ~ok
            grown += int(ok.sum())
        if grown == 0:
            break
    # A part too thin for the cuts (a thin wall seen edge-on, a part on its end: every pixel near a
    # depth jump) kept no label: a connected region of unlabelled object pixels large enough for a
    # part becomes a segment as it is.
    lab_m, nm = ndimage.label(m & (lab == 0))
    if nm:
        add = np.bincount(lab_m.ravel(), minlength=nm + 1) >= keep_px
        add[0] = False
        if add.any():
            new_ids = np.where(add, lab.max() + np.cumsum(add), 0)
            lab = np.where(lab > 0, lab, new_ids[lab_m])
    # Relabel 0..S-1, dropping segments below keep_px.
    sizes = np.bincount(lab.ravel(), minlength=lab.max() + 1)
    good = np.nonzero(sizes >= keep_px)[0]
    good = good[good > 0]
    remap = np.full(lab.max() + 1, -1, np.int64)
    remap[good] = np.arange(len(good))
    # Back to full resolution: each pixel takes the label and patch normal of its stride cell.
    rr, cc = np.nonzero(m_full)
    rs, cs = rr // k, cc // k
    labels = remap[lab[rs, cs]]
    if k > 1:
        labels[np.abs(depth_full[rr, cc] - depth[rs, cs]) > jump] = -1
    points = pw[r0:r1, c0:c1][rr, cc]
    normals = np.where(okn[rs, cs][:, None], np.stack([n[rs, cs] for n in N], axis=1), 0.0)
    normals = normals.astype(np.float64)
    pixels = np.c_[rr + r0 + roi[0], cc + c0 + roi[2]].astype(np.int64)
    if kinds:
        labels = split_oversized(points, labels, max(kinds, key=footprint_area), pcfg, offset)
    return Segmentation(points, normals, labels, pixels, offset, gp)


def min_segment_cells(part: Part | None, pcfg: PerceptionConfig, cell_area: float) -> int:
    """Segments of fewer segmentation cells (``seg_stride`` pixels apart, ``cell_area`` m^2 each at the
    scene's depth) are dropped: ``min_segment_points``, or fewer for a mesh part whose smallest stable
    top view (:attr:`~binpick.parts.Part.smallest_view_area`: a pin standing on its collar, a 4 mm
    cube) covers fewer, ``KEEP_VIEW_FRACTION`` of it and at least ``MIN_SEGMENT_CELLS``. The
    built-ins' tops are large, and their fragments would take the general path: they keep
    ``min_segment_points``."""
    if part is None or part.kind != "mesh":
        return pcfg.min_segment_points
    cells = KEEP_VIEW_FRACTION * part.smallest_view_area / max(cell_area, 1e-12)
    return int(np.clip(cells, min(MIN_SEGMENT_CELLS, pcfg.min_segment_points), pcfg.min_segment_points))


def top_view_area(points: NDArray[np.floating], cell: float = 0.002) -> float:
    """Area (m^2) of the x-y footprint of ``points (N, 3)``, rasterised at ``cell``."""
    if len(points) == 0:
        return 0.0
    keys = np.floor(np.asarray(points)[:, :2] / cell).astype(np.int64)
    keys = keys - keys.min(axis=0)
    return float(len(np.unique(keys[:, 0] * (keys[:, 1].max() + 1) + keys[:, 1])) * cell * cell)


def footprint_dims(part: Part) -> tuple[float, float]:
    """The part's two largest extents (m): its top-view footprint when lying on its largest face."""
    e = np.sort(part.extents)[::-1]
    return float(e[0]), float(e[1])


def footprint_area(part: Part) -> float:
    """Top-view area (m^2) of the part lying in its most probable resting pose: the rectangle of the
    two largest extents for a box or cylinder, the area the mesh covers for other meshes (a ring's
    hole left out)."""
    if part.kind in ("box", "cylinder"):
        dims = footprint_dims(part)
        return dims[0] * dims[1]
    return part.view_area


def _kmeans(xy: FloatArray, k: int, iters: int = 15) -> NDArray[np.int64]:
    """Deterministic k-means (farthest-point initialisation) on ``xy (N, 2)``."""
    c = [xy[np.argmax(np.linalg.norm(xy - xy.mean(0), axis=1))]]
    for _ in range(1, k):
        d = np.min(np.linalg.norm(xy[:, None] - np.array(c)[None], axis=2), axis=1)
        c.append(xy[np.argmax(d)])
    C = np.array(c)
    a = np.zeros(len(xy), np.int64)
    for _ in range(iters):
        a = np.argmin(np.linalg.norm(xy[:, None] - C[None], axis=2), axis=1)
        newC = np.array([xy[a == j].mean(0) if np.any(a == j) else C[j] for j in range(k)])
        if np.allclose(newC, C):
            break
        C = newC
    return a


def _rect_outside(xy: FloatArray, pts: FloatArray, dims: tuple[float, float]) -> FloatArray:
    """Distance of ``xy (N, 2)`` outside a rectangle ``dims`` fitted (centre, PCA yaw) to ``pts``."""
    c = 0.5 * (pts.min(0) + pts.max(0)) if len(pts) < 3 else pts.mean(0)
    if len(pts) >= 3:
        _w, V = np.linalg.eigh(np.cov((pts - c).T))
        u = V[:, 1]
    else:
        u = np.array([1.0, 0.0])
    v = np.array([-u[1], u[0]])
    q = xy - c
    du = np.abs(q @ u) - dims[0] / 2
    dv = np.abs(q @ v) - dims[1] / 2
    out = np.hypot(np.maximum(du, 0), np.maximum(dv, 0))
    inside = np.minimum(np.maximum(du, dv), 0)  # negative: depth inside
    return out + inside * 1e-3


def _partition_cost(xy: FloatArray, a: NDArray[np.int64], k: int, dims: tuple[float, float]) -> float:
    """How badly the pieces of partition ``a`` fit footprints of ``dims`` (m, summed over pieces)."""
    cost = 0.0
    rim = 0
    for j in range(k):
        q = xy[a == j]
        if len(q) < 3:
            return np.inf
        c = q.mean(0)
        _w, V = np.linalg.eigh(np.cov((q - c).T))
        r = (q - c) @ V[:, ::-1]
        lo, hi = r.min(0), r.max(0)
        ext = hi - lo
        cost += abs(ext[0] - dims[0]) + abs(ext[1] - dims[1])
        cost += float(np.mean(np.maximum(np.abs(r) - np.array(dims) / 2, 0).sum(1)))
        # Points hugging the piece's border: few where the border runs along a real (partly seen) gap.
        rim += int(np.sum(np.min(np.minimum(r - lo, hi - r), axis=1) < 0.0015))
    return cost + 0.02 * rim / len(xy)


def _strip_partitions(xy: FloatArray, k: int) -> list[NDArray[np.int64]]:
    """Partitions of ``xy`` into k strips along each principal axis, and grids for k = 4, 6, 8, 9."""
    c = xy.mean(0)
    _w, V = np.linalg.eigh(np.cov((xy - c).T))
    r = (xy - c) @ V[:, ::-1]
    out = []

    def bins(x: FloatArray, n: int) -> NDArray[np.int64]:
        edges = np.linspace(x.min(), x.max() + 1e-12, n + 1)
        return np.clip(np.searchsorted(edges, x, side="right") - 1, 0, n - 1)

    for ax in (0, 1):
        out.append(bins(r[:, ax], k))
    for n0 in range(2, k):
        if k % n0 == 0:
            out.append(bins(r[:, 0], n0) * (k // n0) + bins(r[:, 1], k // n0))
    return out


def _side_faces(part: Part) -> list[tuple[tuple[float, float], float]]:
    """A box's faces other than its largest, as ``((long, short) extents, height standing on it)``
    (m): the tops it shows lying on a side or standing on an end. None for other parts."""
    if part.kind != "box":
        return []
    e = sorted((float(x) for x in part.dims), reverse=True)
    return [((e[0], e[2]), e[1]), ((e[1], e[2]), e[0])]


def _best_partition(xy: FloatArray, k: int, dims: tuple[float, float]) -> tuple[float, NDArray[np.int64]]:
    """The partition of ``xy (N, 2)`` into ``k`` pieces that best fits footprints of ``dims``, and its
    cost (:func:`_partition_cost`): candidate partitions (k-means, strips along either principal
    axis, grids), each refined by alternately assigning points to the nearest fitted footprint and
    refitting."""
    best: tuple[float, NDArray[np.int64]] | None = None
    for a in [_kmeans(xy, k), *_strip_partitions(xy, k)]:
        for _ in range(6):
            D = np.stack([_rect_outside(xy, xy[a == j], dims) if np.any(a == j)
                          else np.full(len(xy), np.inf) for j in range(k)], axis=1)
            na = np.argmin(D, axis=1)
            if np.array_equal(na, a):
                break
            a = na
        cost = _partition_cost(xy, a, k, dims)
        if best is None or cost < best[0]:
            best = (cost, a)
    assert best is not None
    return best


#: a box standing on a side face shows a top at least this close to that face's height above the
#: floor (m; ours: the sensor's noise and the floor fit are a few mm)
STANDING_TOLERANCE = 0.005


def split_oversized(points: FloatArray, labels: NDArray[np.int64], part: Part,
                    pcfg: PerceptionConfig, floor: float = 0.0) -> NDArray[np.int64]:
    """Labels with every segment larger than ``split_area_ratio`` part faces split (see module doc).

    The partition whose pieces best fit the part's footprint wins (:func:`_best_partition`). A
    box's segment that is not oversized for its largest face is also tried against its other
    faces (parts lying on a side, standing on an end, flush side by side: the last two blocks
    of a bin stand so against each other), where its top is high enough above the floor (world
    z ``floor``, m) for a part standing on that face: split when the pieces fit those faces better
    than the whole segment fits one part lying flat.
    """
    dims = footprint_dims(part)
    face = footprint_area(part)
    out = labels.copy()
    nxt = int(labels.max()) + 1 if len(labels) else 0
    for s in range(int(labels.max()) + 1 if len(labels) else 0):
        idx = np.nonzero(labels == s)[0]
        area = top_view_area(points[idx])
        chosen: tuple[float, NDArray[np.int64], FloatArray, int, tuple[float, float]] | None = None
        if area > pcfg.split_area_ratio * face:
            k = max(2, round(area / face))
            xy = points[idx[::max(1, len(idx) // (600 * k))], :2]
            chosen = (*_best_partition(xy, k, dims), xy, k, dims)
        else:
            top = float(points[idx, 2].max()) - floor if len(idx) else 0.0
            for f_dims, height in _side_faces(part):
                f_area = f_dims[0] * f_dims[1]
                if area <= pcfg.split_area_ratio * f_area or top < height - STANDING_TOLERANCE:
                    continue
                k = max(2, round(area / f_area))
                xy = points[idx[::max(1, len(idx) // (600 * k))], :2]
                whole = _partition_cost(xy, np.zeros(len(xy), np.int64), 1, dims)
                cost, a = _best_partition(xy, k, f_dims)
                if cost < whole and (chosen is None or cost < chosen[0]):
                    chosen = (cost, a, xy, k, f_dims)
        if chosen is None:
            continue
        _, a, xy, k, dims_s = chosen
        xy_all = points[idx, :2]
        D = np.stack([_rect_outside(xy_all, xy[a == j], dims_s) if np.any(a == j)
                      else np.full(len(xy_all), np.inf) for j in range(k)], axis=1)
        a = np.argmin(D, axis=1)
        for j in range(k):
            sel = idx[a == j]
            if len(sel) < pcfg.min_segment_points:
                out[sel] = -1
            elif j > 0:
                out[sel] = nxt
                nxt += 1
    # Compact labels again.
    used = np.unique(out[out >= 0])
    remap = np.full(nxt + 1, -1, np.int64)
    remap[used] = np.arange(len(used))
    return np.where(out >= 0, remap[np.maximum(out, 0)], -1)
