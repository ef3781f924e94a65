"""Grasp database of a part: ``G = {(r_i, R_i, theta_i, I_i)}`` in the object frame (paper Sec. 6).

How the entries are made (any watertight :class:`~binpick.parts.Part` mesh):

1. **Antipodal pairs.** ``contact_samples`` surface points ``p`` (normal ``n``) are drawn from
   ``rng``; a ray from ``p`` into the part along ``-n`` exits at ``q`` (normal ``n_q``). The
   pair is kept when the closing axis ``y = (p - q)/|p - q|`` lies within
   ``antipodal_angle_deg`` of both normals and the width ``|p - q|`` fits the stroke. A point
   whose normal ray finds no partner (a wedge: the faces lean towards each other) casts 36 rays
   inside that cone about ``-n`` and keeps the pair whose worse angle is least. A box's or a
   cylinder's normal rays always find their parallel partner, so their databases are unchanged;
   a tapered part (the example ``tall``, sides 28 deg apart) gets grasps across its width.
2. **Hand poses.** For each pair, ``approach_rotations`` approach directions ``z`` evenly spaced
   about the closing axis (rotation 0 is the one closest to the part's ``-z``: top-down for a
   part resting on its ``z`` face, so exact top-down and tilted approaches are both present),
   and each of ``grasp_depths`` (how far the fingertips pass the contact centre ``c``): TCP at
   ``r = c + depth * z``, ``R = [y x z, y, z]``. Poses whose fingertips would pass the part's
   far side along the approach (less than ``tip_clearance`` short of it) are dropped: they gain
   no contact and would dig into what the part rests on. Preshape opening
   ``theta = min(width + opening_clearance, stroke)``.
3. **Self-collision.** The two fingers at ``theta`` and the palm, each swept from the approach
   pose to the preshape pose (``HandConfig.approach_distance``), are tested against the part
   mesh with ``coal`` (exact box-vs-mesh). Colliding poses are dropped.
4. **Contact patches.** Rays from a ``patch_resolution`` grid on each inner finger face, along the
   closing direction, find where each finger first touches the part while closing; face points
   within ``contact_tolerance`` of that first touch form the finger's contact patch.
   A pose whose finger would close on nothing is dropped.
5. **Stability index** ``I`` (below), then a diverse selection: grasps under the
   ``database_pool_quantile`` of ``I`` are dropped and ``database_size`` entries are chosen by
   farthest-point sampling in pose space (position + 0.02 m per radian), starting at the best:
   a ``top_down_fraction`` of them among approaches within 45 deg of straight down as the part
   rests on the bin floor (boxes and cylinders lie z-up: about the part's ``-z``; another mesh in
   each of its stable resting poses of probability 5 % or more, shared by probability), the rest
   among all. Symmetric copies of a grasp are kept: the estimated pose is one arbitrary member of
   its symmetry class, and to the arm a grasp and its copy are different motions (measured: a
   selection modulo the symmetry changed the rect database and cost the learned rect picker
   5 attempts on seeds 0-4, 45 picks in 56 attempts against 45 in 51, gaining nothing on seeds
   5-19, 135 in 139 against 135 in 138).

**Stability index** (ours; the paper cites Harada 2014 without defining it). The part hangs from
two patch contacts with friction. A grip just strong enough to carry the weight (``2 mu F = m g``)
can resist, by torsional friction of uniform-pressure patches, a torque about the closing axis
of ``mu F (rho_L + rho_R) = m g rho`` with ``rho`` the mean distance of the patch points from the
grasp axis (the axis along y through the mean of the two patch centroids). Gravity applies, in the
worst orientation, a torque ``m g (l + e)`` about that axis, where ``l`` is the centre of mass's
distance from the grasp axis and ``e = stability_offset`` the grasp position error we expect. So

    I = a * rho / (rho + l + e),        in [0, 1)

``a`` = mean ``|n . y|`` over the patch points (1 for faces square to the closing axis). ``I``
grows with the finger/part overlap (larger patches) and falls with the lever to the centre of
mass and with misaligned contact normals; it does not depend on mass, friction or grip force.
Torques about the axes normal to the closing axis are resisted by the normal-pressure
distribution (much stiffer) and ignored.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from binpick.cache import cache_dir, replacing
from binpick.config import GraspingConfig, HandConfig
from binpick.errors import DataError, PartError
from binpick.geometry import FloatArray
from binpick.hand import box_corners, hand_boxes
from binpick.parts import Part

DB_FORMAT = 5  # 5: closing axes inside the antipodal cone where the normal finds no partner (wedges)
# 4: a mesh's top-down entries shared over its stable resting poses, hand above the floor
# (2, a selection modulo the symmetry, was withdrawn; 3 lacked the floor test)
#: the sampling parameters of GraspingConfig that shape the database (its cache key)
SAMPLING_FIELDS = (
    "database_size",
    "database_seed",
    "contact_samples",
    "approach_rotations",
    "grasp_depths",
    "antipodal_angle_deg",
    "opening_clearance",
    "contact_tolerance",
    "patch_resolution",
    "stability_offset",
    "database_pool_quantile",
    "top_down_fraction",
    "tip_clearance",
)
_ROT_WEIGHT = 0.02  # m per radian in the farthest-point selection metric
_MIN_GAP = 0.0005  # each finger must start at least this far from the part at preshape, m


@dataclass(frozen=True)
class GraspDatabase:
    """The grasps of one part, in its object frame, sorted by stability index (best first).

    T_obj_tcp: ``(d, 4, 4)`` TCP pose at preshape in the object frame (``r_i``, ``R_i``).
    opening: ``(d,)`` preshape opening ``theta_i`` between the inner finger faces, m.
    width: ``(d,)`` contact width (opening when both fingers touch), m.
    stability: ``(d,)`` stability index ``I_i`` in [0, 1).
    alignment, patch_radius, lever: ``(d,)`` the index's terms ``a``, ``rho`` (m), ``l`` (m).
    part: part name; fingerprint: the part geometry's hash; key: the cache key it was built for.
    """

    part: str
    fingerprint: str
    key: str
    T_obj_tcp: FloatArray
    opening: FloatArray
    width: FloatArray
    stability: FloatArray
    alignment: FloatArray
    patch_radius: FloatArray
    lever: FloatArray

    def __len__(self) -> int:
        return int(self.opening.shape[0])

    _ARRAYS = ("T_obj_tcp", "opening", "width", "stability", "alignment", "patch_radius", "lever")

    def save(self, path: str | Path) -> Path:
        """Write the database as an ``.npz`` (no pickled objects)."""
        p = Path(path)
        meta = json.dumps(
            {"format": DB_FORMAT, "part": self.part, "fingerprint": self.fingerprint, "key": self.key}
        )
        # workers may build the same file at once; an open file, so savez keeps any suffix of p's
        with replacing(p) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, meta=np.array(meta), **{k: getattr(self, k) for k in self._ARRAYS})
        return p

    @classmethod
    def load(cls, path: str | Path) -> GraspDatabase:
        """Read a database written by :meth:`save`; malformed files raise DataError."""
        p = Path(path)
        if not p.is_file():
            raise DataError(f"grasp database not found: {p}")
        try:
            with np.load(p, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                arrays = {k: np.asarray(z[k], dtype=np.float64) for k in cls._ARRAYS}
        except (OSError, KeyError, ValueError) as exc:
            raise DataError(f"{p} is not a binpick grasp database: {exc}") from None
        if meta.get("format") != DB_FORMAT:
            raise DataError(f"{p}: grasp database format {meta.get('format')!r}, expected {DB_FORMAT}")
        return cls(meta["part"], meta["fingerprint"], meta["key"], **arrays)


def database_key(part: Part, hand: HandConfig, gcfg: GraspingConfig) -> str:
    """Cache key: part geometry + hand + sampling parameters (+ format version)."""
    params = {k: getattr(gcfg, k) for k in SAMPLING_FIELDS}
    blob = json.dumps(
        {
            "fp": part.fingerprint,
            "hand": hand.model_dump(mode="json"),
            "sampling": params,
            "format": DB_FORMAT,
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def default_cache_dir() -> Path:
    """``$BINPICK_CACHE/grasps`` if set, else ``~/.cache/binpick/grasps``."""
    return cache_dir("grasps")


def load_or_build(
    part: Part, hand: HandConfig, gcfg: GraspingConfig, cache_dir: str | Path | None = None
) -> GraspDatabase:
    """The part's database from the disk cache, built (seeded by ``database_seed``) when missing.

    The file name carries :func:`database_key`, so a changed mesh, hand or sampling parameter
    builds a new database.
    """
    d = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    key = database_key(part, hand, gcfg)
    path = d / f"{part.name}-{key}.npz"
    if path.is_file():
        try:
            db = GraspDatabase.load(path)
            if db.key == key and db.fingerprint == part.fingerprint:
                return db
        except DataError:
            pass  # corrupt cache entry: rebuild it
    db = build_database(part, hand, gcfg, np.random.default_rng(gcfg.database_seed))
    db.save(path)
    return db


# --- building ------------------------------------------------------------------------------------


def _ray_scene(mesh: trimesh.Trimesh):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    # the ignores here and in _cast: open3d's stub of Tensor(np_array, dtype=None, device=None)
    # lacks the defaults
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),  # type: ignore[call-overload]
        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)),  # type: ignore[call-overload]
    )
    return scene


def _cast(scene, origins: FloatArray, dirs: FloatArray) -> tuple[FloatArray, FloatArray]:
    import open3d as o3d

    rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
    out = scene.cast_rays(o3d.core.Tensor(rays))  # type: ignore[call-overload]
    return out["t_hit"].numpy().astype(np.float64), out["primitive_normals"].numpy().astype(np.float64)


def antipodal_pairs(
    part: Part, hand: HandConfig, gcfg: GraspingConfig, rng: np.random.Generator, scene=None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Antipodal contact pairs: centres ``(P, 3)``, closing axes ``(P, 3)``, widths ``(P,)`` (m)."""
    mesh = part.mesh
    pts, face = trimesh.sample.sample_surface(mesh, gcfg.contact_samples, seed=int(rng.integers(2**31)))
    pts = np.asarray(pts, dtype=np.float64)
    n = np.asarray(mesh.face_normals)[face]
    scene = scene if scene is not None else _ray_scene(mesh)
    eps = 1e-5
    t, nq = _cast(scene, pts - eps * n, -n)
    ok = np.isfinite(t)
    q = pts - (t[:, None] + eps) * n
    width = np.linalg.norm(pts - q, axis=1)
    ok &= width > 1e-4
    y = (pts - q) / np.maximum(width, 1e-12)[:, None]
    cos_max = np.cos(np.radians(gcfg.antipodal_angle_deg))
    ok &= (np.abs(np.einsum("ij,ij->i", n, y)) >= cos_max) & (np.abs(np.einsum("ij,ij->i", nq, y)) >= cos_max)
    ok &= width <= hand.stroke - 2 * _MIN_GAP
    # a point whose normal ray finds no antipodal partner (a wedge: the opposite face is not
    # parallel) tries closing axes inside its cone, and keeps the one whose worse angle is least
    extra_p, extra_q, extra_w = _cone_pairs(scene, pts[~ok], n[~ok], hand, cos_max)
    pts, q, width = np.vstack([pts[ok], extra_p]), np.vstack([q[ok], extra_q]), np.r_[width[ok], extra_w]
    y = (pts - q) / width[:, None]
    c = (pts + q) / 2
    # canonical closing sign (the hand is symmetric under a half turn about z)
    first = np.argmax(np.abs(y) > 1e-9, axis=1)
    sign = np.sign(y[np.arange(len(y)), first])
    return c, y * sign[:, None], width


#: the cone tried around a normal without an antipodal partner: polar angles as fractions of
#: ``antipodal_angle_deg`` and azimuths (ours; 36 rays per point)
_CONE_FRACTIONS = (1 / 3, 2 / 3, 0.95)
_CONE_AZIMUTHS = 12


def _cone_pairs(scene, p: FloatArray, n: FloatArray, hand: HandConfig,
                cos_max: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """For surface points ``p (m, 3)`` with outward normals ``n (m, 3)``: rays into the part inside
    the antipodal cone about ``-n``; a ray whose exit normal also lies within the cone of it, and
    whose width fits the stroke, is a pair. Each point keeps its best pair (least worse angle).
    Returns the first contacts ``(k, 3)``, the exits ``(k, 3)`` and the widths ``(k,)`` (m)."""
    empty = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    if len(p) == 0:
        return empty
    half = np.arccos(cos_max)
    a = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(n, u)
    th = half * np.repeat(_CONE_FRACTIONS, _CONE_AZIMUTHS)
    ph = np.tile(2 * np.pi * np.arange(_CONE_AZIMUTHS) / _CONE_AZIMUTHS, len(_CONE_FRACTIONS))
    d = (-np.cos(th)[None, :, None] * n[:, None]
         + np.sin(th)[None, :, None] * (np.cos(ph)[None, :, None] * u[:, None]
                                        + np.sin(ph)[None, :, None] * v[:, None]))  # (m, K, 3)
    m, K = d.shape[:2]
    eps = 1e-5
    origin = np.repeat(p - eps * n, K, axis=0)
    t, nq = _cast(scene, origin, d.reshape(-1, 3))
    t, nq = t.reshape(m, K), nq.reshape(m, K, 3)
    width = np.where(np.isfinite(t), t + eps, np.inf)
    worse = np.minimum(np.cos(th)[None], np.abs(np.einsum("mkj,mkj->mk", nq, d)))
    good = (worse >= cos_max) & (width > 1e-4) & (width <= hand.stroke - 2 * _MIN_GAP)
    if not good.any():
        return empty
    best = np.argmax(np.where(good, worse, -np.inf), axis=1)
    keep = good[np.arange(m), best]
    rows, cols = np.flatnonzero(keep), best[keep]
    q = p[rows] + (t[rows, cols] + eps)[:, None] * d[rows, cols]
    return p[rows], q, width[rows, cols]


def hand_poses(centers: FloatArray, axes: FloatArray, gcfg: GraspingConfig) -> tuple[FloatArray, np.ndarray]:
    """TCP poses ``(M, 4, 4)`` for every pair x rotation x depth, and the pair index ``(M,)``."""
    P = len(centers)
    ez, ex = np.array([0.0, 0.0, -1.0]), np.array([-1.0, 0.0, 0.0])
    ref = np.where((np.abs(axes[:, 2]) < 0.9)[:, None], ez, ex)
    ref = ref - np.einsum("ij,ij->i", ref, axes)[:, None] * axes
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    ortho = np.cross(axes, ref)
    phis = 2 * np.pi * np.arange(gcfg.approach_rotations) / gcfg.approach_rotations
    depths = np.asarray(gcfg.grasp_depths, dtype=np.float64)
    z = np.cos(phis)[None, :, None] * ref[:, None] + np.sin(phis)[None, :, None] * ortho[:, None]  # (P,K,3)
    z = np.broadcast_to(z[:, :, None], (P, len(phis), len(depths), 3))
    y = np.broadcast_to(axes[:, None, None], z.shape)
    x = np.cross(y, z)
    r = centers[:, None, None] + depths[None, None, :, None] * z
    T = np.zeros((*z.shape[:3], 4, 4))
    T[..., :3, 0], T[..., :3, 1], T[..., :3, 2], T[..., :3, 3] = x, y, z, r
    T[..., 3, 3] = 1.0
    pair = np.broadcast_to(np.arange(P)[:, None, None], z.shape[:3])
    return T.reshape(-1, 4, 4), pair.reshape(-1).copy()


def self_collision_free(
    part: Part, hand: HandConfig, T_obj_tcp: FloatArray, opening: FloatArray
) -> np.ndarray:
    """``(M,)`` True where the fingers and palm, swept from the approach pose, miss the part (coal)."""
    import coal

    mesh = part.mesh
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(len(mesh.faces), len(mesh.vertices))
    bvh.addVertices(np.asarray(mesh.vertices, dtype=np.float64))
    bvh.addTriangles(np.asarray(mesh.faces, dtype=np.int64))
    bvh.endModel()
    centers, half = hand_boxes(hand, opening, approach=hand.approach_distance)
    R = T_obj_tcp[:, :3, :3]
    world_c = np.einsum("nij,nbj->nbi", R, centers) + T_obj_tcp[:, None, :3, 3]
    req, res, ident = coal.CollisionRequest(), coal.CollisionResult(), coal.Transform3s()
    shapes: dict[tuple[float, float, float], object] = {}
    free = np.ones(len(opening), dtype=bool)
    for i in range(len(opening)):
        for b in range(half.shape[1]):
            key = tuple(np.round(2 * half[i, b], 9))
            if min(key) <= 0:  # the flat tip slice of a square finger: inside its body box
                continue
            box = shapes.get(key)
            if box is None:
                box = shapes[key] = coal.Box(*key)
            res.clear()
            if coal.collide(box, coal.Transform3s(R[i], world_c[i, b]), bvh, ident, req, res):
                free[i] = False
                break
    return free


def contact_patches(
    part: Part,
    hand: HandConfig,
    gcfg: GraspingConfig,
    T_obj_tcp: FloatArray,
    opening: FloatArray,
    scene=None,
    chunk: int = 2000,
) -> dict[str, NDArray[Any]]:
    """Contact patches of both fingers and the stability index of each pose ``(M,)``.

    Returns ``valid, width, alignment, patch_radius, lever, stability`` (each ``(M,)``; ``valid`` is
    bool, the others float64).
    """
    scene = scene if scene is not None else _ray_scene(part.mesh)
    if len(opening) > chunk:
        parts = [
            contact_patches(part, hand, gcfg, T_obj_tcp[i : i + chunk], opening[i : i + chunk], scene, chunk)
            for i in range(0, len(opening), chunk)
        ]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    w, L, res = hand.finger_width, hand.finger_length, gcfg.patch_resolution
    gx = np.linspace(-w / 2, w / 2, max(2, round(w / res) + 1))
    gz = np.linspace(-L, 0.0, max(2, round(L / res) + 1))
    X, Z = (a.ravel() for a in np.meshgrid(gx, gz, indexing="ij"))
    G = X.size
    M = len(opening)
    R, r = T_obj_tcp[:, :3, :3], T_obj_tcp[:, :3, 3]
    out_t, out_a, cents, pts_xz = [], [], [], []
    for side in (1.0, -1.0):  # +y (left) finger closes along -y, -y finger along +y
        local = np.stack(
            [
                np.broadcast_to(X, (M, G)),
                side * opening[:, None] / 2 * np.ones(G),
                np.broadcast_to(Z, (M, G)),
            ],
            axis=-1,
        )  # (M, G, 3)
        origins = np.einsum("mij,mgj->mgi", R, local) + r[:, None]
        dirs = np.broadcast_to(-side * R[:, :, 1][:, None], (M, G, 3))
        t, nrm = _cast(scene, origins.reshape(-1, 3), dirs.reshape(-1, 3))
        t, nrm = t.reshape(M, G), nrm.reshape(M, G, 3)
        tmin = t.min(axis=1)
        patch = np.isfinite(t) & (t <= tmin[:, None] + gcfg.contact_tolerance)
        cnt = patch.sum(axis=1)
        align = np.abs(np.einsum("mgi,mi->mg", nrm, R[:, :, 1]))
        out_t.append(tmin)
        out_a.append(np.where(cnt > 0, (align * patch).sum(axis=1) / np.maximum(cnt, 1), 0.0))
        cx = (X * patch).sum(axis=1) / np.maximum(cnt, 1)
        cz = (Z * patch).sum(axis=1) / np.maximum(cnt, 1)
        cents.append(np.stack([cx, cz], axis=1))
        pts_xz.append(patch)
    tL, tR = out_t
    valid = np.isfinite(tL) & np.isfinite(tR) & (tL >= _MIN_GAP) & (tR >= _MIN_GAP)
    axis_pt = (cents[0] + cents[1]) / 2  # (M, 2)
    rho = np.zeros(M)
    for patch in pts_xz:
        d = np.hypot(X[None] - axis_pt[:, :1], Z[None] - axis_pt[:, 1:])
        rho += (d * patch).sum(axis=1) / np.maximum(patch.sum(axis=1), 1) / 2
    com = np.asarray(part.mesh.center_mass, dtype=np.float64)
    com_tcp = np.einsum("mji,mj->mi", R, com[None] - r)
    lever = np.hypot(com_tcp[:, 0] - axis_pt[:, 0], com_tcp[:, 2] - axis_pt[:, 1])
    alignment = (out_a[0] + out_a[1]) / 2
    stability = alignment * rho / (rho + lever + gcfg.stability_offset + 1e-12)
    stability = np.where(valid, stability, 0.0)
    width = np.where(valid, opening - np.nan_to_num(tL, posinf=0) - np.nan_to_num(tR, posinf=0), 0.0)
    return {
        "valid": valid,
        "width": width,
        "alignment": alignment,
        "patch_radius": rho,
        "lever": lever,
        "stability": stability,
    }


def _farthest_point_selection(T: FloatArray, score: FloatArray, k: int) -> np.ndarray:
    """``k`` indices chosen greedily far apart in pose space, starting with the best score."""
    n = len(score)
    if k <= 0 or n == 0:
        return np.zeros(0, dtype=np.int64)
    if k >= n:
        return np.arange(n)
    pos, rot = T[:, :3, 3], T[:, :3, :3]
    chosen = [int(np.argmax(score))]
    dist = np.full(n, np.inf)
    for _ in range(k - 1):
        c = chosen[-1]
        tr = np.einsum("nij,ij->n", rot, rot[c])
        ang = np.arccos(np.clip((tr - 1) / 2, -1.0, 1.0))
        dist = np.minimum(dist, np.linalg.norm(pos - pos[c], axis=1) + _ROT_WEIGHT * ang)
        chosen.append(int(np.argmax(dist)))
    return np.asarray(chosen)


def _top_down_quotas(part: Part, n: int) -> list[tuple[FloatArray, int]]:
    """How the ``n`` top-down entries are shared: ``(up, count)`` pairs, ``up (3,)`` the world's up
    in the part frame. Boxes and cylinders lie z-up (all ``n`` about the part's ``-z``); another mesh
    rests in each of its stable poses of probability 5 % or more (a bracket lies on its back as
    often as on its leg), and each gets a share in proportion to its probability (the largest
    remainders rounded up)."""
    if part.kind != "mesh":
        return [(np.array([0.0, 0.0, 1.0]), n)]
    Ts, probs = part.stable_poses
    keep = probs >= 0.05
    keep[0] = True
    ups, w = Ts[keep, 2, :3], probs[keep] / probs[keep].sum()
    counts = np.floor(w * n).astype(int)
    for i in np.argsort(-(w * n - counts), kind="stable")[: n - int(counts.sum())]:
        counts[i] += 1
    return [(np.asarray(u, np.float64), int(c)) for u, c in zip(ups, counts, strict=True)]


def _above_floor(part: Part, up: FloatArray, T: FloatArray, opening: FloatArray, hand: HandConfig,
                 clearance: float) -> NDArray[np.bool_]:
    """``(N,)`` True for grasps ``T (N, 4, 4)`` (part frame) whose fingers and palm, swept from the
    approach pose, stay ``clearance`` above the floor of the part resting with ``up (3,)`` (part
    frame) up: the plane through its lowest vertex."""
    floor = float((np.asarray(part.mesh.vertices) @ up).min())
    centers, half = hand_boxes(hand, opening, approach=hand.approach_distance)
    corners = box_corners(centers, half).reshape(len(T), -1, 3)  # TCP frame
    pts = np.einsum("nij,nkj->nki", T[:, :3, :3], corners) + T[:, None, :3, 3]  # part frame
    return np.asarray((pts @ up).min(axis=1) >= floor + clearance, dtype=bool)


def build_database(
    part: Part, hand: HandConfig, gcfg: GraspingConfig, rng: np.random.Generator, size: int | None = None
) -> GraspDatabase:
    """Sample, check and select the part's grasps (see the module docstring). Draws from ``rng``."""
    size = gcfg.database_size if size is None else int(size)
    scene = _ray_scene(part.mesh)
    centers, axes, width = antipodal_pairs(part, hand, gcfg, rng, scene)
    if len(centers) == 0:
        raise PartError(
            f"part {part.name!r}: no antipodal contact pair fits the hand "
            f"(stroke {hand.stroke} m); is the part too large for the gripper?"
        )
    T, pair = hand_poses(centers, axes, gcfg)
    # fingertips that pass the part's far side along the approach gain no contact and would dig
    # into whatever the part rests on: drop them
    hull = np.asarray(part.mesh.convex_hull.vertices, dtype=np.float64)
    far = (T[:, :3, 2] @ hull.T).max(axis=1)
    deep_ok = np.einsum("ni,ni->n", T[:, :3, 3], T[:, :3, 2]) <= far - gcfg.tip_clearance
    T, pair = T[deep_ok], pair[deep_ok]
    opening = np.minimum(width[pair] + gcfg.opening_clearance, hand.stroke)
    free = self_collision_free(part, hand, T, opening)
    T, opening = T[free], opening[free]
    info = contact_patches(part, hand, gcfg, T, opening, scene)
    ok = info["valid"] & (info["stability"] > 0)
    if not np.any(ok):
        raise PartError(f"part {part.name!r}: no collision-free grasp with contact on both fingers")
    T, opening = T[ok], opening[ok]
    info = {k: v[ok] for k, v in info.items()}
    I = info["stability"]
    in_pool = I >= np.quantile(I, gcfg.database_pool_quantile)
    n_down = round(size * gcfg.top_down_fraction)
    sel1 = np.zeros(0, dtype=np.int64)
    for up, quota in _top_down_quotas(part, n_down):
        # approaches within 45 deg of straight down while the part rests with ``up`` (part frame)
        # up; a mesh's also keep the hand above the floor it then rests on (a bracket on its back
        # has its legs' tips on the floor: most grasps from above reach below it)
        down = T[:, :3, 2] @ up <= -np.cos(np.radians(45.0))
        if part.kind == "mesh":
            down &= _above_floor(part, up, T, opening, hand, gcfg.floor_clearance)
        first = np.setdiff1d(np.flatnonzero(in_pool & down), sel1)
        if len(first) and quota > 0:
            sel1 = np.concatenate([sel1, first[_farthest_point_selection(T[first], I[first], quota)]])
    rest = np.setdiff1d(np.flatnonzero(in_pool), sel1)
    sel2 = rest[_farthest_point_selection(T[rest], I[rest], size - len(sel1))] if len(rest) else rest
    sel = np.concatenate([sel1, sel2]).astype(np.int64)
    sel = sel[np.argsort(-I[sel], kind="stable")]
    return GraspDatabase(
        part.name,
        part.fingerprint,
        database_key(part, hand, gcfg),
        T[sel].copy(),
        opening[sel].copy(),
        info["width"][sel].copy(),
        I[sel].copy(),
        info["alignment"][sel].copy(),
        info["patch_radius"][sel].copy(),
        info["lever"][sel].copy(),
    )
