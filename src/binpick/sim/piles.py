"""Seeded scene generation: parts in the bin, settled by physics.

Layouts (``cfg.scene.layout``):

* ``flat`` (the paper's): parts lie on the bin floor in a stable resting pose, each drawn by its
  probability (``cfg.scene.rest_pose = "drawn"``: :attr:`~binpick.parts.Part.resting_poses`,
  trimesh's quasi-static estimate modulo the part's symmetry) or every part in its most probable
  one (``"most_probable"``: a box on its largest face, a cylinder on its side), at random yaw,
  packed close together: each new part is slid in from a random direction towards the pile's
  centre until its footprint is ``gap`` away from the nearest placed footprint, with
  ``gap ~ U(cfg.scene.gap_range)``; of a few such tries the one nearest the centre is kept. So
  the gap to the nearest neighbour follows ``gap_range`` and fingers often touch neighbours.
* ``tight``: as ``flat`` with gaps of 0-2 mm.
* ``pile``: parts in uniformly random orientations dropped from just above each other
  (bounding spheres never overlap at the start) at random positions over the bin floor, in
  layers: a part whose bounding sphere would start more than ``LAYER_HEIGHT`` above the layer's
  floor opens the next layer, which is dropped onto the settled pile (a 74-part pile dropped at
  once fell from up to 1.3 m and threw a part out of the deep bin). Nine-part piles are one layer.
  A pile holds at most :func:`pile_capacity` parts (25 % of the bin's inner volume).

Then physics runs for ``cfg.scene.settle_time`` (``pile``: plus each layer's fall time) and, with
``cfg.scene.settle_until_rest`` (always for a pile layer that another is dropped on), on in steps
of ``REST_STEP`` until every part is at rest (``REST_SPEED``, ``REST_SPIN``) or
``MAX_EXTRA_SETTLE`` more seconds passed (cylinders dropped in a pile still rolled at 9 rad/s after
the nominal time); ``SimCell.settle_time_used`` says how long it took. A part that left the bin
raises :class:`~binpick.errors.SceneError`. The same ``rng`` state gives identical poses; a
different seed gives a different scene.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from binpick.config import Config
from binpick.errors import SceneError, SceneSeedError
from binpick.geometry import FloatArray
from binpick.mix import BinMix
from binpick.parts import Part
from binpick.sim.cell import SimCell

LAYOUTS = ("flat", "tight", "pile")
TIGHT_GAPS = (0.0, 0.002)
WALL_MARGIN = 0.003  # keep footprints this far from the walls (m)
PILE_VOLUME_SHARE = 0.25  # a pile's parts' bounding boxes fill at most this share of the bin (ours)
LAYER_HEIGHT = 0.45  # a pile layer's bounding spheres start at most this above its floor, m (ours)
REST_SPEED = 0.005  # m/s: a part slower than this ...
REST_SPIN = 0.5  # rad/s: ... and turning slower than this is at rest (ours)
REST_STEP = 0.1  # s of physics between rest checks
MAX_EXTRA_SETTLE = 3.0  # s of physics at most after the nominal settle time, per layer


def rest_orientation(part: Part) -> FloatArray:
    """``(3, 3)`` rotation of the part frame that makes the part lie stably on the floor in its most
    probable resting pose (a box on its largest face, a cylinder on its side)."""
    if part.kind in ("box", "cylinder"):
        if part.kind == "box":
            # largest face down: the smallest extent along world z
            order = np.argsort(part.dims)[::-1]  # largest first -> x, y, z
            R = np.zeros((3, 3))
            for new_axis, old_axis in enumerate(order):
                R[old_axis, new_axis] = 1.0
            R = R.T  # maps part axes to world axes
            if np.linalg.det(R) < 0:
                R[:, 1] *= -1
            return R
        return np.eye(3)  # cylinder axis = part x, horizontal
    return np.asarray(part.resting_poses[0][0, :3, :3])  # a mesh's most probable resting pose


def rest_orientations(part: Part) -> tuple[FloatArray, FloatArray]:
    """``(K, 3, 3)`` rotations of the part frame that make the part rest on the floor and their
    ``(K,)`` probabilities (summing to 1): :attr:`Part.resting_poses`, most probable first."""
    Ts, p = part.resting_poses
    return np.asarray(Ts[:, :3, :3]), np.asarray(p) / float(np.sum(p))


def _draw_rest(cfg: Config, part: Part, rng: np.random.Generator) -> FloatArray:
    """One part's resting orientation ``(3, 3)`` for a flat layout (``cfg.scene.rest_pose``): drawn
    by probability from ``rng``, or the most probable one (:func:`rest_orientation`, no draw)."""
    if cfg.scene.rest_pose == "most_probable":
        return rest_orientation(part)
    Rs, p = rest_orientations(part)
    return np.asarray(Rs[int(rng.choice(len(p), p=p))])


def footprint(part: Part, R: NDArray[np.floating]) -> tuple[FloatArray, float]:
    """Convex 2-D footprint ``(V, 2)`` (CCW, part centre at the origin) of the part rotated by
    ``R (3, 3)``, and the height of the part centre above the floor (m)."""
    if part.kind == "box":
        h = np.array(part.dims) / 2
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
        pts = corners @ np.asarray(R).T
    elif part.kind == "cylinder":
        r, length = part.dims
        ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        ring = np.stack([np.zeros_like(ang), r * np.cos(ang), r * np.sin(ang)], axis=1)
        half = np.array([length / 2, 0.0, 0.0])
        pts = np.concatenate([ring + half, ring - half]) @ np.asarray(R).T
    else:
        pts = np.asarray(part.mesh.convex_hull.vertices) @ np.asarray(R).T
    hull = ConvexHull(pts[:, :2])
    poly = pts[hull.vertices, :2]  # scipy gives CCW order in 2-D
    return poly, float(-pts[:, 2].min())


def _minkowski_diff(B: FloatArray, A: FloatArray) -> FloatArray:
    """CCW convex polygon ``{b - a}``: polygon ``A`` translated by ``t`` meets ``B`` iff ``t`` lies in it,
    and the distance between ``A + t`` and ``B`` is the distance from ``t`` to it."""
    pts = (B[:, None, :] - A[None, :, :]).reshape(-1, 2)
    return pts[ConvexHull(pts).vertices]


_OCT_ANGLES = (np.arange(8) + 0.5) * np.pi / 4
_OCTAGON = np.stack([np.cos(_OCT_ANGLES), np.sin(_OCT_ANGLES)], axis=1)


def _dilated_diff(B: FloatArray, A: FloatArray, gap: float) -> ConvexHull:
    """Hull of ``B - A`` dilated by ``gap`` (an octagon circumscribing the disc: the true gap is
    between ``gap`` and ``1.083 gap``). ``A + t`` is closer than ``gap`` to ``B`` only if ``t`` is inside."""
    oct_ = _OCTAGON * (gap / np.cos(np.pi / 8))
    pts = (B[:, None, None, :] - A[None, :, None, :] + oct_[None, None]).reshape(-1, 2)
    return ConvexHull(pts)


def _ray_exit(a: FloatArray, u: FloatArray, hull: ConvexHull) -> float:
    """Largest ``r`` with ``a + r u`` inside the convex ``hull`` (``-inf`` if the line misses it)."""
    n, c = hull.equations[:, :2], hull.equations[:, 2]  # inside: n.x + c <= 0
    nu = n @ u
    na = n @ a + c
    par = np.abs(nu) < 1e-15
    if np.any(par & (na > 0)):
        return -np.inf
    with np.errstate(divide="ignore"):
        r = -na / nu
    hi = float(np.min(r[nu > 0], initial=np.inf))
    lo = float(np.max(r[nu < 0], initial=-np.inf))
    return hi if lo <= hi else -np.inf


def _point_poly_distance(T: FloatArray, M: FloatArray) -> FloatArray:
    """Distances ``(S,)`` from points ``T (S, 2)`` to convex CCW polygon ``M (m, 2)`` (0 inside)."""
    return _min_distance(T, [M])


def _min_distance(T: FloatArray, Ms: list[FloatArray]) -> FloatArray:
    """Distances ``(S,)`` from points ``T (S, 2)`` to the nearest of convex CCW polygons ``Ms``."""
    vmax = max(len(M) for M in Ms)
    # pad by repeating the last vertex: a zero-length edge changes neither test below
    P = np.stack([np.concatenate([M, np.repeat(M[-1:], vmax - len(M), axis=0)]) for M in Ms])  # (K, V, 2)
    ab = np.roll(P, -1, axis=1) - P
    ap = T[:, None, None, :] - P[None]  # (S, K, V, 2)
    cross = ab[None, ..., 0] * ap[..., 1] - ab[None, ..., 1] * ap[..., 0]
    inside = np.all(cross >= -1e-15, axis=2)  # (S, K)
    den = np.maximum(np.sum(ab * ab, axis=-1), 1e-18)
    t = np.clip(np.sum(ap * ab[None], axis=-1) / den[None], 0.0, 1.0)
    d = ap - t[..., None] * ab[None]
    dist = np.sqrt(np.min(np.sum(d * d, axis=-1), axis=2))  # (S, K)
    return np.min(np.where(inside, 0.0, dist), axis=1)


def flat_capacity(cfg: Config, part: Part, min_gap: float) -> int:
    """How many parts fit on the floor in a grid of their resting footprints (an upper guide): of
    the most probable resting pose, or (``rest_pose = "drawn"``) of the largest footprint any drawn
    pose may have."""
    drawn = cfg.scene.rest_pose == "drawn"
    rots = list(rest_orientations(part)[0]) if drawn else [rest_orientation(part)]
    lx, ly = cfg.bin.inner_size[0] - 2 * WALL_MARGIN, cfg.bin.inner_size[1] - 2 * WALL_MARGIN
    out = None
    for R in rots:
        poly, _ = footprint(part, R)
        fx, fy = np.ptp(poly, axis=0)
        best = 0
        for a, b in ((fx, fy), (fy, fx)):
            best = max(best, int((lx + min_gap) // (a + min_gap)) * int((ly + min_gap) // (b + min_gap)))
        out = best if out is None else min(out, best)
    assert out is not None
    return out


def pile_capacity(cfg: Config, part: Part) -> int:
    """How many parts a dropped pile may hold: ``PILE_VOLUME_SHARE`` of the bin's inner volume over
    the part's bounding-box volume (rect 60 x 30 x 20 mm: 29 in the tray, 74 in the deep bin; cyl:
    19 and 49)."""
    lx, ly, lz = cfg.bin.inner_size
    return max(1, int(PILE_VOLUME_SHARE * lx * ly * lz / float(np.prod(part.extents))))


def _flat_layout(cfg: Config, parts: tuple[Part, ...], rng: np.random.Generator, count: int,
                 gaps: tuple[float, float], tries: int = 8) -> list[FloatArray] | None:
    """Flat poses ``[(4, 4)] * count`` of the instances ``parts`` (one per part, in order), or None
    when one could not be placed (see the module doc)."""
    lx, ly = cfg.bin.inner_size[0] / 2 - WALL_MARGIN, cfg.bin.inner_size[1] / 2 - WALL_MARGIN
    placed: list[FloatArray] = []  # world footprints
    centres: list[FloatArray] = []
    poses: list[FloatArray] = []
    radii: list[float] = []
    radii_arr = np.zeros(0)
    for k in range(count):
        part = parts[k]
        best: tuple[float, FloatArray, FloatArray, FloatArray] | None = None
        R0 = _draw_rest(cfg, part, rng)
        for _ in range(tries if k else 1):
            yaw = rng.uniform(0, 2 * np.pi)
            # extra random spin about the part's own (symmetric) axes keeps textures/meshes varied
            R = Rotation.from_euler("z", yaw).as_matrix() @ R0
            if part.kind == "cylinder":
                R = R @ Rotation.from_euler("x", rng.uniform(0, 2 * np.pi)).as_matrix()
            poly, hz = footprint(part, R)
            if k == 0:
                c = rng.uniform(-0.01, 0.01, size=2)
            else:
                gap = rng.uniform(*gaps)
                phi = rng.uniform(0, 2 * np.pi)
                u = np.array([np.cos(phi), np.sin(phi)])
                anchor = np.mean(centres, axis=0)
                radius = float(np.max(np.linalg.norm(poly, axis=1)))
                # slide in along -u from far away until the footprint is ``gap`` from a placed one:
                # the first contact is where the ray leaves the last of the gap-dilated
                # Minkowski differences (exact clipping against their half-planes)
                rel = np.asarray(centres) - anchor
                along = rel @ u
                off = np.abs(rel @ np.array([-u[1], u[0]]))
                reach = radii_arr + radius + gap + 1e-3
                near_ray = np.flatnonzero((off < reach) & (along > -reach))
                exits = [_ray_exit(anchor, u, _dilated_diff(placed[j], poly, gap)) for j in near_ray]
                r = max(exits, default=-np.inf)
                if not np.isfinite(r) or r <= 0:
                    continue
                c = anchor + r * u
            world = poly + c
            if np.any(np.abs(world[:, 0]) > lx) or np.any(np.abs(world[:, 1]) > ly):
                continue
            score = float(np.linalg.norm(c))
            if best is None or score < best[0]:
                T = np.eye(4)
                T[:3, :3] = R
                T[:3, 3] = [c[0], c[1], hz + 0.0005]
                best = (score, world, c, T)
        if best is None:
            return None
        placed.append(best[1])
        centres.append(best[2])
        radii.append(float(np.max(np.linalg.norm(best[1] - best[2], axis=1))))
        radii_arr = np.array(radii)
        poses.append(best[3])
    return poses


def _bounding_radius(part: Part) -> float:
    """Radius (m) of the part's bounding sphere about its frame's origin."""
    return float(np.max(np.linalg.norm(part.mesh.vertices, axis=1)))


def _pile_layers(cfg: Config, parts: tuple[Part, ...], rng: np.random.Generator,
                 count: int) -> tuple[FloatArray, NDArray[np.int64]]:
    """Drop poses ``(N, 4, 4)`` of the instances ``parts``, each relative to its layer's floor
    (z = 0 there), and the layer of each part ``(N,)`` (0, 1, ...; see the module doc)."""
    lx, ly = cfg.bin.inner_size[0] / 2, cfg.bin.inner_size[1] / 2
    spheres: list[tuple[FloatArray, float]] = []  # of the current layer: centre, radius
    poses, layers = [], []
    layer = 0
    for k in range(count):
        radius = _bounding_radius(parts[k])
        mx, my = max(lx - radius, 0.0), max(ly - radius, 0.0)
        xy = rng.uniform([-mx, -my], [mx, my])
        for _again in range(2):
            z = radius + 0.001
            for c, rc in sorted(spheres, key=lambda s: s[0][2]):
                dxy = float(np.linalg.norm(c[:2] - xy))
                if dxy < radius + rc + 0.001:
                    z = max(z, c[2] + np.sqrt((radius + rc + 0.001) ** 2 - dxy ** 2))
            if z <= LAYER_HEIGHT or not spheres:
                break
            spheres, layer = [], layer + 1  # too high: this part opens the next layer
        centre = np.array([xy[0], xy[1], z])
        spheres.append((centre, radius))
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        T[:3, 3] = centre
        poses.append(T)
        layers.append(layer)
    return np.stack(poses), np.asarray(layers, dtype=np.int64)


def _check_mix_fits(cfg: Config, mix: BinMix, layout: str, min_gap: float) -> None:
    """SceneError naming each kind's share when a mixed bin's parts do not fit: their bounding boxes
    over a pile's share of the bin's volume, or their shares of each kind's flat capacity over 1."""
    if layout == "pile":
        lx, ly, lz = cfg.bin.inner_size
        shares = [n * float(np.prod(p.extents)) / (PILE_VOLUME_SHARE * lx * ly * lz)
                  for p, n in zip(mix.parts, mix.counts, strict=True)]
        what = f"a pile fills at most {PILE_VOLUME_SHARE:.0%} of the bin's volume"
    else:
        shares = [n / max(flat_capacity(cfg, p, min_gap), 1)
                  for p, n in zip(mix.parts, mix.counts, strict=True)]
        what = "each kind's share of the floor is its count over the most of it that fit alone"
    if sum(shares) > 1.0 + 1e-9:
        each = ", ".join(f"{n} x {p.name} {s:.0%}"
                         for p, n, s in zip(mix.parts, mix.counts, shares, strict=True))
        raise SceneError(f"scene.parts ({mix.describe()}) do not fit the bin as layout {layout!r}: they "
                         f"need {sum(shares):.0%} of it ({each}; bin.preset {cfg.bin.preset!r}, inner "
                         f"{cfg.bin.inner_size} m; {what}): use fewer parts")


def lay_out(cfg: Config, part: Part | BinMix, rng: np.random.Generator, layout: str | None,
            count: int | None) -> tuple[str, tuple[Part, ...], FloatArray, NDArray[np.int64]]:
    """The layout's name, the part of each instance ``(N,)`` (a mix's kinds in an order drawn from
    ``rng``; one kind: no draw), initial poses ``(N, 4, 4)`` and layer of each part ``(N,)`` (flat
    layouts: all 0; ``pile``: poses relative to their layer's floor). ``part``: one part
    (``count`` of it, default ``cfg.scene.count``) or a :class:`~binpick.mix.BinMix`. Raises
    SceneError."""
    layout = cfg.scene.layout if layout is None else layout
    count = (cfg.scene.count if count is None else int(count)) if isinstance(part, Part) else part.total
    if layout not in LAYOUTS:
        raise SceneError(f"unknown layout {layout!r}: use one of {', '.join(LAYOUTS)}")
    if count < 1:
        raise SceneError(f"part count must be at least 1 (got {count})")
    mix = BinMix.of(part, count)
    kinds = [p for p, n in zip(mix.parts, mix.counts, strict=True) for _ in range(n)]
    parts = tuple(kinds[i] for i in rng.permutation(count)) if mix.mixed else tuple(kinds)
    gaps: tuple[float, float] = TIGHT_GAPS if layout == "tight" else cfg.scene.gap_range
    if mix.mixed:
        _check_mix_fits(cfg, mix, layout, gaps[0])
    if layout == "pile":
        if not mix.mixed:
            check_pile_count(cfg, parts[0], count)
        poses, layers = _pile_layers(cfg, parts, rng, count)
        return layout, parts, poses, layers
    name = mix.describe() if mix.mixed else repr(parts[0].name)
    cap = count if mix.mixed else flat_capacity(cfg, parts[0], gaps[0])
    if count > cap:
        raise SceneError(f"{count} parts do not fit the bin floor: at most {cap} fit "
                         f"(bin {cfg.bin.inner_size} m, part {name}, layout {layout!r})")
    for _attempt in range(4):
        flat = _flat_layout(cfg, parts, rng, count, gaps)
        if flat is not None:
            return layout, parts, np.stack(flat), np.zeros(count, dtype=np.int64)
    raise SceneError(f"could not lay {count} parts {name} on the bin floor with gaps {gaps} m "
                     f"(layout {layout!r}); use fewer parts" + ("" if mix.mixed else f" (a grid would hold "
                                                                 f"at most {cap})"))


def _initial(cfg: Config, part: Part | BinMix, rng: np.random.Generator, layout: str | None,
             count: int | None) -> tuple[str, FloatArray, NDArray[np.int64]]:
    """:func:`lay_out` without the instances' parts."""
    layout, _, poses, layers = lay_out(cfg, part, rng, layout, count)
    return layout, poses, layers


def scene_poses(cfg: Config, part: Part | BinMix, rng: np.random.Generator, layout: str | None = None,
                count: int | None = None) -> FloatArray:
    """Initial (unsettled) part poses ``(N, 4, 4)`` of a seeded layout (a pile's layer k nominally
    ``k * LAYER_HEIGHT`` up; :func:`build_scene` drops it onto the settled pile). Raises SceneError."""
    _, poses, layers = _initial(cfg, part, rng, layout, count)
    poses[:, 2, 3] += layers * LAYER_HEIGHT
    return poses


def check_pile_count(cfg: Config, part: Part, count: int) -> None:
    """Raise :class:`SceneError` naming the capacity when ``count`` parts exceed the bin's pile
    capacity (:func:`pile_capacity`)."""
    cap = pile_capacity(cfg, part)
    if count > cap:
        raise SceneError(f"{count} parts do not fit the bin as a pile: at most {cap} fit "
                         f"(bin.preset {cfg.bin.preset!r}, inner {cfg.bin.inner_size} m, part {part.name!r}; "
                         f"a pile fills at most {PILE_VOLUME_SHARE:.0%} of the bin's volume)")


def part_speeds(cell: SimCell) -> tuple[FloatArray, FloatArray]:
    """Linear speeds ``(P,)`` m/s and angular speeds ``(P,)`` rad/s of the present parts."""
    d = np.array([cell.ids.part_dof[i] for i in cell.present()], dtype=np.int64)
    if d.size == 0:
        return np.zeros(0), np.zeros(0)
    qv = cell.data.qvel
    lin = np.linalg.norm(qv[d[:, None] + np.arange(3)], axis=1)
    ang = np.linalg.norm(qv[d[:, None] + np.arange(3, 6)], axis=1)
    return lin, ang


def settle_until_rest(cell: SimCell, duration: float, until_rest: bool = True) -> float:
    """Settle ``duration`` s, then (``until_rest``) on in ``REST_STEP`` steps until every present
    part is at rest or ``MAX_EXTRA_SETTLE`` more seconds passed. Returns the simulated seconds spent."""
    cell.settle(duration)
    spent = duration
    while until_rest and spent < duration + MAX_EXTRA_SETTLE - 1e-9:
        lin, ang = part_speeds(cell)
        if np.all(lin < REST_SPEED) and np.all(ang < REST_SPIN):
            break
        cell.settle(REST_STEP)
        spent += REST_STEP
    return spent


def _drop_layers(cell: SimCell, rel: FloatArray, layers: NDArray[np.int64]) -> float:
    """Drop each layer of poses ``rel (N, 4, 4)`` (relative to the layer's floor) onto the settled
    pile, lowest layer first; returns the simulated seconds spent."""
    radius = max(_bounding_radius(p) for p in cell.parts)
    for i in range(cell.count):
        cell.remove_part(i)
    spent = 0.0
    last = int(layers.max())
    for layer in range(last + 1):
        members = np.flatnonzero(layers == layer)
        present = cell.present()
        top = float(cell.truth_poses()[present, 2, 3].max()) + radius if present else 0.0
        poses = cell.truth_poses()
        poses[members] = rel[members]
        poses[members, 2, 3] += top
        for m in members.tolist():
            cell.restore_part(m)
        cell.set_part_poses(poses)
        fall = float(np.sqrt(2 * max(float(rel[members, 2, 3].max()), 0.0) / 9.81))
        rest = layer < last or cell.cfg.scene.settle_until_rest
        spent += settle_until_rest(cell, cell.cfg.scene.settle_time + fall, rest)
    return spent


def _check_inside(cell: SimCell) -> None:
    """Raise :class:`~binpick.errors.SceneSeedError` (a SceneError) when a present part's centre left
    the bin's inner volume while settling."""
    lx, ly, _ = cell.cfg.bin.inner_size
    P = cell.truth_poses()[cell.present()]
    out = (np.abs(P[:, 0, 3]) > lx / 2) | (np.abs(P[:, 1, 3]) > ly / 2) | (P[:, 2, 3] < 0.0)
    if np.any(out):
        raise SceneSeedError(f"{int(out.sum())} of {len(P)} parts left the bin while the scene settled "
                             f"(part {', '.join(dict.fromkeys(p.name for p in cell.parts))}); try another "
                             "seed or fewer parts")


def build_scene(cfg: Config, part: Part | BinMix, rng: np.random.Generator, layout: str | None = None,
                count: int | None = None) -> SimCell:
    """A seeded scene: ``count`` parts (default ``cfg.scene.count``) or a mix of kinds
    (:class:`~binpick.mix.BinMix`) in ``layout`` (default ``cfg.scene.layout``), settled by physics
    (a pile layer by layer; see the module doc); the hand parked out of view.
    ``cell.settle_time_used`` holds the simulated settling seconds; ``cell.parts`` each instance's
    part (evaluation only)."""
    layout, parts, poses, layers = lay_out(cfg, part, rng, layout, count)
    cell = SimCell(cfg, parts, poses.shape[0])
    if layout == "pile":
        cell.settle_time_used = _drop_layers(cell, poses, layers)
    else:
        cell.set_part_poses(poses)
        cell.settle_time_used = settle_until_rest(cell, cfg.scene.settle_time, cfg.scene.settle_until_rest)
    _check_inside(cell)
    return cell
