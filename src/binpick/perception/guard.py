"""The frame guard: refuse a frame whose stated camera model does not show the bin where it is.

A wrong camera pose or camera matrix does not make a depth image look broken: the planner finds
"parts" in it and plans a confident grasp 5-20 cm from any real part. :func:`check_frame` compares
the frame with the bin model (``bin.inner_size``, ``bin.wall_thickness``; world origin = centre of
the inner floor, z up) seen from the stated ``T_world_cam`` through the stated ``K``:

1. **Expected depth.** Every ``guard.stride``-th pixel's ray is cast against the empty bin (inner
   floor, the inner and outer wall faces, the rim's top face); the first hit is the depth the
   pixel would measure if nothing lay in the bin. Pixels that miss the bin are not modelled (a
   real cell's surroundings are unknown).
2. **Nothing behind the bin.** Parts lie in front of the bin's surfaces, never behind them: the
   share of valid bin pixels measured more than ``guard.behind_distance`` beyond the model
   (``behind``) must stay below ``guard.max_behind``.
3. **Walls.** The share of valid wall pixels measured within ``guard.wall_tolerance`` of the
   model (``wall_agreement``) must reach ``guard.min_wall_agreement`` (parts against a wall lower
   it, a wrong pose removes it). A vertical wall does not move with the camera's height:
4. **Rim.** The same share on the rim's top face (``rim_agreement``, judged with at least
   ``guard.min_rim_pixels`` valid rim pixels) must reach ``guard.min_rim_agreement``: with the
   floor hidden by parts, the rim tells the camera's height.
5. **Floor.** The points of the pixels whose rays hit the floor are fitted with a plane by a
   seeded RANSAC that takes the best-supported plane with next to nothing behind it (the floor:
   parts lie in front of it). When it holds at least ``guard.min_floor_share`` of those pixels
   (and ``guard.min_floor_pixels``), its height at the bin centre (``floor_offset``) and its
   tilt from +z (``floor_tilt_deg``) must stay within ``guard.floor_tolerance`` /
   ``guard.tilt_tolerance_deg``. A bin full of parts hides the floor: the rim and walls decide.
6. **Footprint.** At least ``guard.min_footprint`` of the bin's floor must project into the image.

On a mismatch :class:`FrameGuardError` names the likely cause, found by trying corrected camera
models in turn (the inverse pose, K scaled to the image, the pose shifted along or turned about
the world z axis) and reporting the one the frame fits, with the measured offset; else the
floor's measured tilt. :func:`check_frame` costs 3-8 ms at 640x480 (``FrameCheck.seconds``;
``timings["guard_s"]`` of a :class:`~binpick.picking.PlanRound`); the cause search runs only on a
refusal. It never reads ground truth. With ``bin.localise`` :func:`guard_frame` first refines the
camera pose by ICP of the frame's floor, wall and rim pixels onto the bin model
(:func:`localise_bin`) and refuses a correction beyond a bound. :func:`check_intrinsics` refuses a
``K`` that does not belong to the image size (a principal point far from the centre names the
resolution K is for).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from binpick.config import Config, GuardConfig
from binpick.errors import DepthError
from binpick.types import DepthFrame, FloatArray

FLOOR, WALL, RIM = 1, 2, 3  # labels of the bin surfaces a pixel's ray hits first (0: none)
RANSAC_HYPOTHESES = 128  # plane hypotheses of the floor fit (ours: 3-point samples, seeded)
RANSAC_POINTS = 600  # points the hypotheses are scored on (ours)
YAW_STEP_DEG = 2.5  # the search for a turn about the vertical that explains a mismatch (ours)
HEIGHT_STEP = 0.005  # ... and for a shift along it, m (ours)
BODY_TO_OPTICAL = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0],
                            [0.0, 0.0, 0.0, 1.0]])  # T_body_optical (REP 103: body x forward, z up)


PRINCIPAL_OFF = 0.15  # largest principal point offset from the image centre, share of the size (ours:
# real depth cameras are within 2-5 %; a K of half the resolution is 25 % off)
FOCAL_RATIO = 1.2  # largest fx / fy (or fy / fx): pixels are square within a few % on depth cameras (ours)


def check_intrinsics(K: NDArray[np.floating], width: int, height: int, source: str = "K") -> None:
    """Refuse a camera matrix ``K (3, 3)`` that does not belong to a ``width`` x ``height`` image: a
    principal point outside it or far from its centre (K of another resolution), or fx and fy that
    disagree (a K of another aspect or binning). Raises :class:`DepthError`."""
    K = np.asarray(K, dtype=np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    kw, kh = round(2 * cx + 1), round(2 * cy + 1)
    hint = (f"K belongs to another image size (its principal point is that of a {kw}x{kh} image): "
            f"scale fx, fy, cx, cy by {width / max(kw, 1):.3g}" if kw > 0 and kh > 0
            and abs(kw / width - kh / height) < 0.05 else "K does not belong to this image size")
    if not (0 <= cx < width and 0 <= cy < height):
        raise DepthError(f"{source}: the principal point ({cx:g}, {cy:g}) lies outside the {width}x{height} "
                         f"image: {hint}")
    off_x, off_y = abs(cx - (width - 1) / 2) / width, abs(cy - (height - 1) / 2) / height
    if max(off_x, off_y) > PRINCIPAL_OFF:
        raise DepthError(f"{source}: the principal point ({cx:g}, {cy:g}) is far from the centre of the "
                         f"{width}x{height} image: {hint}")
    if max(fx / fy, fy / fx) > FOCAL_RATIO:
        raise DepthError(f"{source}: fx {fx:g} and fy {fy:g} differ by {100 * abs(fx / fy - 1):.0f} %: depth "
                         "cameras have square pixels; K belongs to another image size or binning")


class FrameGuardError(DepthError):
    """The frame does not show the bin where its camera model says it should be."""


@dataclass(frozen=True)
class FrameCheck:
    """What :func:`check_frame` measured (stated camera model; lengths m, angles deg).

    floor_offset: height of the fitted floor plane at the bin centre (0 for a right pose), or None
        when too little floor is visible (a full bin); floor_tilt_deg: its normal's angle from +z.
    floor_share: share of the floor pixels on that plane.
    wall_agreement: share of the valid wall pixels (inner and outer faces) measured within
        ``guard.wall_tolerance`` of the bin model (nan when none is valid). A vertical wall does not
        move with the camera's height: the floor and the rim tell the height.
    rim_agreement: the same share for the rim's top face (nan when fewer than
        ``guard.min_rim_pixels`` are valid); rim_offset: the median height of those points above
        the rim (None likewise).
    behind: share of the valid bin pixels measured beyond the bin's surfaces.
    footprint_in_view: share of the bin floor's area that projects into the image.
    pixels: valid pixels that the bin model explains (floor, walls, rim), at ``guard.stride``.
    seconds: the check's wall-clock time.
    """

    floor_offset: float | None
    floor_tilt_deg: float | None
    floor_share: float
    wall_agreement: float
    rim_agreement: float
    rim_offset: float | None
    behind: float
    footprint_in_view: float
    pixels: int
    seconds: float

    def problems(self, g: GuardConfig) -> list[str]:
        """The failed checks, each as a short phrase with the measured value (empty: accepted)."""
        out = []
        if self.footprint_in_view < g.min_footprint:
            out.append(f"only {100 * self.footprint_in_view:.0f} % of the bin floor projects into the image")
        if self.pixels < g.min_pixels:
            out.append(f"only {self.pixels} valid pixels where the bin should be")
            return out
        if self.behind > g.max_behind:
            out.append(f"{100 * self.behind:.0f} % of the bin's pixels are measured behind its floor "
                       "or walls")
        if self.wall_agreement < g.min_wall_agreement:
            out.append(f"only {100 * self.wall_agreement:.0f} % of the wall pixels agree with the bin model")
        if self.rim_agreement < g.min_rim_agreement:
            out.append(f"only {100 * self.rim_agreement:.0f} % of the rim pixels agree with the bin model")
        if self.floor_offset is not None and abs(self.floor_offset) > g.floor_tolerance:
            out.append(f"the floor is measured {_mm(self.floor_offset)} z = 0")
        if self.floor_tilt_deg is not None and self.floor_tilt_deg > g.tilt_tolerance_deg:
            out.append(f"the floor is tilted {self.floor_tilt_deg:.1f} deg")
        return out


def _mm(offset: float) -> str:
    """``0.05`` -> "50 mm above", ``-0.02`` -> "20 mm below"."""
    return f"{1000 * abs(offset):.0f} mm {'above' if offset > 0 else 'below'}"


def _bin_depth(frame: DepthFrame, cfg: Config, stride: int,
               T: FloatArray | None = None, K: FloatArray | None = None
               ) -> tuple[NDArray[np.int64], FloatArray, FloatArray, FloatArray]:
    """Ray-cast the empty bin from the (stated or given) camera at every ``stride``-th pixel.

    Only the pixels with a valid depth inside the bin's projected bounding box are cast (the others
    take part in no check). Returns ``label (P,)`` (0 none, FLOOR, WALL, RIM), the expected depth
    ``(P,)`` (nan where none), the measured depth ``(P,)`` (> 0) and the world rays ``(P, 3)``
    (camera z = 1, so a ray's parameter is the depth).
    """
    T = frame.T_world_cam if T is None else T
    K = frame.K if K is None else K
    lx, ly, lz = (float(v) for v in cfg.bin.inner_size)
    w = float(cfg.bin.wall_thickness)
    r0, r1, c0, c1 = 0, frame.height, 0, frame.width
    corners = np.array([[sx * (lx / 2 + w), sy * (ly / 2 + w), z] for sx in (-1, 1) for sy in (-1, 1)
                        for z in (-w, lz)])
    pc = (corners - T[:3, 3]) @ T[:3, :3]
    if np.all(pc[:, 2] > 1e-6):  # the bin wholly in front of the camera: cast only its box
        u = K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2]
        v = K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2]
        c0, c1 = (int(np.clip(x, 0, frame.width)) for x in (np.floor(u.min()), np.ceil(u.max()) + 1))
        r0, r1 = (int(np.clip(x, 0, frame.height)) for x in (np.floor(v.min()), np.ceil(v.max()) + 1))
    rows = np.arange(stride // 2, frame.height, stride)
    cols = np.arange(stride // 2, frame.width, stride)
    rows, cols = rows[(rows >= r0) & (rows < r1)], cols[(cols >= c0) & (cols < c1)]
    measured = frame.depth[np.ix_(rows, cols)].astype(np.float64)
    vi, ui = np.nonzero(measured > 0)
    measured = measured[vi, ui]
    u = (cols[ui].astype(np.float64) - K[0, 2]) / K[0, 0]
    v = (rows[vi].astype(np.float64) - K[1, 2]) / K[1, 1]
    R = T[:3, :3]
    rays = np.empty((len(u), 3))
    for i in range(3):
        rays[:, i] = R[i, 0] * u + R[i, 1] * v + R[i, 2]
    o = T[:3, 3]
    best = np.full(len(rays), np.inf)
    label = np.zeros(len(rays), dtype=np.int64)

    with np.errstate(divide="ignore", invalid="ignore"):
        planes = [(2, 0.0, FLOOR, True), (2, lz, RIM, True)]
        planes += [(axis, s * half, WALL, inner) for axis, half0 in ((0, lx / 2), (1, ly / 2))
                   for s in (-1.0, 1.0) for inner, half in ((True, half0), (False, half0 + w))]
        for axis, value, lab, inside in planes:
            d = rays[:, axis]
            t = (value - o[axis]) / d
            ax, ay = np.abs(o[0] + t * rays[:, 0]), np.abs(o[1] + t * rays[:, 1])
            az = o[2] + t * rays[:, 2]
            inner = (ax <= lx / 2) & (ay <= ly / 2)
            if lab == FLOOR:
                ok = inner & (d < 0)
            elif lab == RIM:
                ok = (ax <= lx / 2 + w) & (ay <= ly / 2 + w) & ~((ax < lx / 2) & (ay < ly / 2)) & (d < 0)
            elif inside:  # an inner wall, seen from inside the bin (the ray moves outwards)
                ok = (az >= 0) & (az <= lz) & (np.sign(d) == np.sign(value))
                ok &= (ay <= ly / 2) if axis == 0 else (ax <= lx / 2)
            else:  # an outer wall face, seen from outside (the ray moves inwards)
                ok = (az >= -w) & (az <= lz) & (np.sign(d) != np.sign(value))
                ok &= (ay <= ly / 2 + w) if axis == 0 else (ax <= lx / 2 + w)
            take = ok & (t > 1e-6) & (t < best)
            best[take] = t[take]
            label[take] = lab
    expected = np.where(label > 0, best, np.nan)
    return label, expected, measured, rays


def _floor_plane(points: FloatArray, cam: FloatArray, g: GuardConfig
                 ) -> tuple[FloatArray, float, int] | None:
    """Seeded RANSAC for the farthest well-supported plane among ``points (N, 3)`` seen from
    ``cam (3,)``: ``(unit normal (3,) pointing to the camera, offset d with n.p = d, inliers)``, or
    None. A plane with more than ``guard.max_behind`` of the points behind it (farther from the
    camera by over ``guard.behind_distance``) is not the floor: parts lie in front of the floor."""
    if len(points) < 3:
        return None
    rng = np.random.default_rng(0)
    every = points
    if len(points) > RANSAC_POINTS:  # hypotheses are scored on a seeded subset, refined on all
        points = points[rng.choice(len(points), RANSAC_POINTS, replace=False)]
    n = len(points)
    idx = rng.integers(0, n, size=(RANSAC_HYPOTHESES, 3))
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    nrm = np.cross(b - a, c - a)
    norm = np.linalg.norm(nrm, axis=1)
    good = norm > 1e-9
    if not good.any():
        return None
    nrm, a = nrm[good] / norm[good, None], a[good]
    flip = np.einsum("ij,ij->i", nrm, cam[None, :] - a) < 0
    nrm[flip] *= -1  # normals towards the camera: "behind" = negative signed distance
    d = np.einsum("ij,ij->i", nrm, a)
    dist = points @ nrm.T - d[None, :]  # (N, H)
    inl = (np.abs(dist) < g.plane_distance).sum(axis=0)
    behind = (dist < -g.behind_distance).sum(axis=0)
    ok = behind <= g.max_behind * n
    if not ok.any():
        return None
    k = int(np.argmax(np.where(ok, inl, -1)))
    sel = np.abs(every @ nrm[k] - d[k]) < g.plane_distance
    if sel.sum() < 3:
        return None
    q = every[sel]  # least squares on the inliers: the smallest principal axis
    centre = q.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((q - centre).T))
    normal = vecs[:, 0] if vecs[:, 0] @ (cam - centre) > 0 else -vecs[:, 0]
    return normal, float(normal @ centre), int(sel.sum())


def _footprint_in_view(frame: DepthFrame, cfg: Config, K: FloatArray, T: FloatArray) -> float:
    lx, ly, _ = cfg.bin.inner_size
    gx, gy = np.meshgrid(np.linspace(-lx / 2, lx / 2, 13), np.linspace(-ly / 2, ly / 2, 11))
    pw = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    pc = (pw - T[:3, 3]) @ T[:3, :3]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2]
        v = K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2]
    inside = (pc[:, 2] > 0) & (u >= 0) & (u <= frame.width - 1) & (v >= 0) & (v <= frame.height - 1)
    return float(inside.mean())


def measure_frame(frame: DepthFrame, cfg: Config, T: FloatArray | None = None,
                  K: FloatArray | None = None) -> FrameCheck:
    """The guard's measurements of ``frame`` against the bin (module doc), with the frame's camera
    model or the given ``T (4, 4)`` / ``K (3, 3)`` instead; raises nothing."""
    t0 = time.perf_counter()
    g = cfg.guard
    T = np.asarray(frame.T_world_cam if T is None else T, dtype=np.float64)
    K = np.asarray(frame.K if K is None else K, dtype=np.float64)
    label, expected, measured, rays = _bin_depth(frame, cfg, g.stride, T, K)
    valid = label > 0
    r = measured - expected
    behind = float(np.mean(r[valid] > g.behind_distance)) if valid.any() else 0.0
    wr = valid & (label == WALL)
    wall = float(np.mean(np.abs(r[wr]) < g.wall_tolerance)) if wr.any() else float("nan")
    rr = valid & (label == RIM)
    rim, rim_off = float("nan"), None
    if rr.sum() >= g.min_rim_pixels:
        rim = float(np.mean(np.abs(r[rr]) < g.wall_tolerance))
        rim_off = float(np.median(T[2, 3] + measured[rr] * rays[rr, 2])) - float(cfg.bin.inner_size[2])
    fl = valid & (label == FLOOR)
    offset = tilt = None
    share = 0.0
    if fl.sum() >= 3:
        pts = T[:3, 3] + measured[fl, None] * rays[fl]
        plane = _floor_plane(pts, T[:3, 3], g)
        if plane is not None:
            normal, d, n_in = plane
            share = n_in / int(fl.sum())
            if share >= g.min_floor_share and n_in >= g.min_floor_pixels and abs(normal[2]) > 1e-6:
                offset = d / normal[2]  # the plane's height at x = y = 0
                tilt = float(np.degrees(np.arccos(min(1.0, abs(normal[2])))))
    return FrameCheck(offset, tilt, share, wall, rim, rim_off, behind, _footprint_in_view(frame, cfg, K, T),
                      int(valid.sum()), time.perf_counter() - t0)


def _search(frame: DepthFrame, cfg: Config, what: str) -> float | None:
    """The smallest correction of the stated pose that makes ``frame`` fit the bin: a shift along
    the world z axis (``what="z"``, m, steps of HEIGHT_STEP up to 0.15 m), a turn about it
    (``"yaw"``) or about the camera's optical axis (``"roll"``) (deg, steps of YAW_STEP_DEG up to
    45); the middle of the interval of corrections that fit, or None when none fits."""
    T = frame.T_world_cam
    steps = (np.arange(-0.15, 0.1501, HEIGHT_STEP) if what == "z"
             else np.arange(-45.0, 45.01, YAW_STEP_DEG))

    def fits(a: float) -> bool:
        M = np.eye(4)
        if what == "z":
            M[2, 3] = a
        else:
            c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
            M[:2, :2] = [[c, -s], [s, c]]
        return not measure_frame(frame, cfg, T=T @ M if what == "roll" else M @ T).problems(cfg.guard)

    step = float(steps[1] - steps[0])
    for a in sorted(steps, key=abs):
        if abs(a) < 1e-9 or not fits(a):
            continue
        far = a  # the corrections that fit form an interval: report its middle
        while abs(far + np.sign(a) * step) <= abs(steps[-1]) + 1e-9 and fits(far + np.sign(a) * step):
            far += np.sign(a) * step
        return float((a + far) / 2)
    return None


def _causes(frame: DepthFrame, cfg: Config, chk: FrameCheck) -> list[str]:
    """Likely causes of a mismatch: corrected camera models that the frame does fit, then the
    measured floor offset and tilt."""
    g = cfg.guard
    T, K = frame.T_world_cam, frame.K
    out = []

    def fits(c: FrameCheck) -> bool:
        return not c.problems(g)

    if fits(measure_frame(frame, cfg, T=np.asarray(np.linalg.inv(T), dtype=np.float64))):
        out.append("T_world_cam is inverted (T_cam_world was given: the frame fits the bin with its inverse)")
    elif fits(measure_frame(frame, cfg, T=T @ BODY_TO_OPTICAL)):
        out.append("T_world_cam is a camera body frame (x forward, y left, z up), not the optical frame "
                   "(z forward, x right, y down): use T_world_body @ "
                   "[[0,0,1,0],[-1,0,0,0],[0,-1,0,0],[0,0,0,1]]")
    w, h = frame.width, frame.height
    for s in sorted({w / (2 * K[0, 2] + 1), h / (2 * K[1, 2] + 1), 2.0, 0.5}):
        if abs(s - 1) < 0.02:
            continue
        Ks = K.copy()
        Ks[:2] *= s
        if fits(measure_frame(frame, cfg, K=Ks)):
            kw, kh = round(2 * K[0, 2] + 1), round(2 * K[1, 2] + 1)
            out.append(f"K belongs to another resolution or scale: its principal point is that of a "
                       f"{kw}x{kh} image, and the frame fits the bin with K scaled {s:.3g}x to this "
                       f"{w}x{h} image")
            break
    if not out:
        dz = _search(frame, cfg, "z")
        if dz is not None:
            out.append(f"the camera pose is at the wrong height: the frame fits the bin with the camera "
                       f"{1000 * abs(dz):.0f} mm {'lower' if dz < 0 else 'higher'}, so the stated camera is "
                       f"about {1000 * abs(dz):.0f} mm too {'high' if dz < 0 else 'low'}")
    if not out:
        yaw = _search(frame, cfg, "yaw")
        if yaw is not None:
            out.append(f"the camera pose is rotated about the vertical: the frame fits the bin with the pose "
                       f"turned {yaw:+.0f} deg about the world z axis")
    if not out:
        roll = _search(frame, cfg, "roll")
        if roll is not None:
            out.append(f"the camera pose is rotated about the optical axis: the frame fits the bin with the "
                       f"camera rolled {roll:+.0f} deg about its z axis")
    if not out and chk.floor_tilt_deg is not None and chk.floor_tilt_deg > g.tilt_tolerance_deg:
        out.append(f"the camera pose is rotated: the floor is measured tilted {chk.floor_tilt_deg:.1f} deg "
                   "from the world's x-y plane")
    if not out:
        out.append("the camera pose is rotated or shifted, or K is another camera's, or bin.inner_size "
                   "is not this bin's")
    return out


LOCALISE_BANDS = (0.015, 0.006)  # (ours) the ICP's correspondence distances, coarse to fine, m
LOCALISE_SPACING = 0.004  # (ours) the bin model's sample spacing, m
LOCALISE_POINTS = 1000  # (ours) the frame's points the ICP uses at most (a seeded subset)


@dataclass(frozen=True)
class BinCorrection:
    """:func:`localise_bin`'s result. ``T (4, 4)``: the world correction, the camera's refined pose
    is ``T @ T_world_cam``; ``shift_mm``: how far it moves the bin's floor centre (the world origin),
    so every grasp, against the stated pose; ``turn_deg``: its rotation; ``rmse_mm``: the ICP's
    residual; ``points``: the frame's floor, wall and rim points it used; ``seconds``: its cost."""

    T: FloatArray
    shift_mm: float
    turn_deg: float
    rmse_mm: float
    points: int
    seconds: float = 0.0

    def json(self) -> dict[str, object]:
        return {"T_correction": np.asarray(self.T, dtype=float).tolist(), "shift_mm": round(self.shift_mm, 3),
                "turn_deg": round(self.turn_deg, 4), "rmse_mm": round(self.rmse_mm, 3), "points": self.points}


def _bin_model(cfg: Config) -> tuple[FloatArray, FloatArray]:
    """Points ``(M, 3)`` and unit normals ``(M, 3)`` sampled on the empty bin's visible surfaces:
    the inner floor, the inner and outer wall faces and the rim's top face (world, m)."""
    lx, ly, lz = (float(v) for v in cfg.bin.inner_size)
    w, h = float(cfg.bin.wall_thickness), LOCALISE_SPACING

    def grid(a0: float, a1: float, b0: float, b1: float) -> tuple[FloatArray, FloatArray]:
        a, b = np.meshgrid(np.arange(a0, a1 + 1e-9, h), np.arange(b0, b1 + 1e-9, h))
        return a.ravel(), b.ravel()

    pts: list[FloatArray] = []
    nrm: list[FloatArray] = []

    def add(p: FloatArray, n: list[float]) -> None:
        pts.append(p)
        nrm.append(np.tile(n, (len(p), 1)))

    x, y = grid(-lx / 2, lx / 2, -ly / 2, ly / 2)
    add(np.stack([x, y, np.zeros_like(x)], 1), [0.0, 0.0, 1.0])  # the floor
    x, y = grid(-lx / 2 - w, lx / 2 + w, -ly / 2 - w, ly / 2 + w)
    rim = (np.abs(x) > lx / 2) | (np.abs(y) > ly / 2)
    add(np.stack([x[rim], y[rim], np.full(int(rim.sum()), lz)], 1), [0.0, 0.0, 1.0])
    for half, outwards in ((0.0, False), (w, True)):  # the inner faces, then the outer ones
        for axis, (a_half, b_half) in enumerate(((lx / 2, ly / 2), (ly / 2, lx / 2))):
            t, z = grid(-(b_half + half), b_half + half, -half, lz)
            for s in (-1.0, 1.0):
                p = np.zeros((len(t), 3))
                p[:, axis], p[:, 1 - axis], p[:, 2] = s * (a_half + half), t, z
                n = [0.0, 0.0, 0.0]
                n[axis] = s if outwards else -s
                add(p, n)
    return np.concatenate(pts), np.concatenate(nrm)


def localise_bin(frame: DepthFrame, cfg: Config) -> BinCorrection:
    """Refine ``frame``'s camera pose from the bin it shows (``bin.localise``): the pixels whose
    depth lies within the first of :data:`LOCALISE_BANDS` of the bin model's floor, walls or rim
    seen from the stated pose (every ``guard.stride``-th pixel) are registered onto the model by
    Open3D's point-to-plane ICP, coarse to fine. Returns the world correction
    (:class:`BinCorrection`); the frame is not changed. Never reads ground truth."""
    import open3d as o3d

    t0 = time.perf_counter()
    T0 = np.asarray(frame.T_world_cam, dtype=np.float64)
    label, expected, measured, rays = _bin_depth(frame, cfg, cfg.guard.stride)
    near = (label > 0) & (np.abs(measured - expected) < LOCALISE_BANDS[0])
    P = T0[:3, 3] + measured[near, None] * rays[near]
    if len(P) > LOCALISE_POINTS:
        P = P[np.random.default_rng(0).choice(len(P), LOCALISE_POINTS, replace=False)]
    if len(P) < 50:
        return BinCorrection(np.eye(4), 0.0, 0.0, float("nan"), len(P), time.perf_counter() - t0)
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    mp, mn = _bin_model(cfg)
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(mp))
    dst.normals = o3d.utility.Vector3dVector(mn)
    reg = o3d.pipelines.registration
    T = np.eye(4)
    rmse = float("nan")
    for band in LOCALISE_BANDS:
        got = reg.registration_icp(src, dst, band, T, reg.TransformationEstimationPointToPlane(),
                                   reg.ICPConvergenceCriteria(max_iteration=20))
        T, rmse = np.asarray(got.transformation, dtype=np.float64), float(got.inlier_rmse)
    turn = float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))
    return BinCorrection(T, 1000 * float(np.linalg.norm(T[:3, 3])), turn, 1000 * rmse, len(P),
                         time.perf_counter() - t0)


def guard_frame(frame: DepthFrame, cfg: Config, source: str = "frame"
                ) -> tuple[DepthFrame, FrameCheck, BinCorrection | None]:
    """What runs before any planning (the Picker, ``perceive --recorded``, ``serve``'s frames): with
    ``bin.localise`` the camera pose refined by :func:`localise_bin` (a correction beyond
    ``bin.localise_max_shift`` or ``bin.localise_max_turn_deg`` is refused with
    :class:`FrameGuardError`, with the guard's own cause when the stated pose fails it), then
    :func:`check_frame` on the frame to plan on. Returns that frame, its check and the correction
    (None without ``bin.localise``)."""
    if not cfg.bin.localise:
        return frame, check_frame(frame, cfg, source), None
    fix = localise_bin(frame, cfg)
    b = cfg.bin
    if fix.shift_mm > 1000 * b.localise_max_shift or fix.turn_deg > b.localise_max_turn_deg:
        check_frame(frame, cfg, source)  # a wrong pose rather than a drift: the guard names its cause
        raise FrameGuardError(f"{source}: bin.localise: the frame fits the bin model only with the bin "
                              f"moved {fix.shift_mm:.1f} mm and turned {fix.turn_deg:.2f} deg from where the "
                              f"stated camera pose puts it, beyond bin.localise_max_shift "
                              f"({1000 * b.localise_max_shift:g} mm) or bin.localise_max_turn_deg "
                              f"({b.localise_max_turn_deg:g} deg): calibrate the camera pose again "
                              "(hand-eye) or check where the bin stands")
    fixed = DepthFrame(frame.depth, frame.K, fix.T @ np.asarray(frame.T_world_cam, dtype=np.float64))
    return fixed, check_frame(fixed, cfg, source), fix


def check_frame(frame: DepthFrame, cfg: Config, source: str = "frame") -> FrameCheck:
    """Measure ``frame`` against the bin (module doc) and return the :class:`FrameCheck`; raise
    :class:`FrameGuardError` naming the likely cause and the measured offsets on a mismatch.
    With ``guard.enabled`` false nothing is checked (the measurements are still returned)."""
    chk = measure_frame(frame, cfg)
    if not cfg.guard.enabled:
        return chk
    problems = chk.problems(cfg.guard)
    if problems:
        causes = _causes(frame, cfg, chk)
        raise FrameGuardError(f"{source}: the frame does not show the bin where its camera model says "
                              f"({'; '.join(problems)}). Likely cause: {'; or '.join(causes)}")
    return chk
