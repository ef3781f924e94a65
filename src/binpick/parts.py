"""Parts: the two built-ins of the paper's experiment and any user mesh.

Built-ins (dimensions ours, sized so 9 lie close on the bin floor and the hand can grip them):

* ``rect``: a rectangular block 60 x 30 x 20 mm (x, y, z), frame at its centre.
* ``cyl``: a cylinder of radius 15 mm and length 60 mm along its x axis, frame at its centre.

A user mesh (``.stl``, ``.obj``, ``.ply``) is given in metres; its frame is re-centred on its
centre of mass (axes kept), and its symmetry group is found from the geometry
(:mod:`binpick.symmetry`; the built-ins' groups come from the same computation). It is validated:
empty (no triangles) and unreadable files, meshes of several separate bodies, non-watertight
meshes and meshes obviously in millimetres are refused with a :class:`~binpick.errors.PartError`.
A mesh of more than ``MAX_FACES`` triangles is simplified to that many (Open3D's quadric
decimation, cached on disk by the file's content, with a progress line on the log): a 200k-face
mesh made the scene layout's footprint hulls and the symmetry search run for over 20 minutes.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh

from binpick.errors import PartError
from binpick.geometry import FloatArray
from binpick.symmetry import DEFAULT_TOLERANCE_M, Symmetry, find_symmetry

BUILTIN_PARTS = ("rect", "cyl")
MESH_SUFFIXES = (".stl", ".obj", ".ply")
MAX_EXTENT_M = 0.5  # larger than this is surely millimetres (or not a bin-picking part)
MIN_EXTENT_M = 0.003
MAX_FACES = 20000  # a mesh is simplified to this many triangles for planning and physics (ours)

_log = logging.getLogger("binpick.parts")


@dataclass(frozen=True)
class Part:
    """A rigid part.

    name: built-in name or the mesh file's stem.
    mesh: watertight triangle mesh in the part frame, metres.
    symmetry: its symmetry group.
    kind: "box", "cylinder" or "mesh" (lets the simulator use exact primitives).
    dims: for a box its full extents (x, y, z); for a cylinder (radius, length); else extents.
    source: the mesh path for user meshes, else None.
    """

    name: str
    mesh: trimesh.Trimesh
    symmetry: Symmetry
    kind: str
    dims: tuple[float, ...]
    source: Path | None = None

    @property
    def extents(self) -> FloatArray:
        """Axis-aligned extents ``(3,)`` of the mesh in the part frame, metres."""
        return np.asarray(self.mesh.extents, dtype=np.float64)

    @property
    def fingerprint(self) -> str:
        """Hash of the geometry: caches keyed on it are regenerated when the mesh changes."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.mesh.vertices, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(self.mesh.faces, dtype=np.int64).tobytes())
        return h.hexdigest()[:16]

    @cached_property
    def _hull_rests(self) -> tuple[FloatArray, FloatArray]:
        """Every resting pose trimesh's quasi-static estimate gives (one per convex-hull facet the
        centre of mass projects into) and its probability, most probable first."""
        T, p = self.mesh.compute_stable_poses(n_samples=1, threshold=0.0)
        T, p = np.asarray(T, np.float64), np.asarray(p, np.float64)
        order = np.argsort(-p, kind="stable")
        return T[order], p[order]

    @cached_property
    def stable_poses(self) -> tuple[FloatArray, FloatArray]:
        """The part's stable resting poses on a horizontal plane (trimesh's quasi-static estimate):
        ``(K, 4, 4)`` transforms placing the part frame with the part resting on z = 0, and their
        ``(K,)`` probabilities, most probable first (poses of probability below 1 % dropped). Each
        facet of the convex hull is its own pose here, symmetric ones too (the grasp database
        shares its top-down grasps over them); see :attr:`resting_poses` for them modulo symmetry."""
        return _drop_rare(*self._hull_rests)

    @cached_property
    def resting_poses(self) -> tuple[FloatArray, FloatArray]:
        """:attr:`stable_poses` modulo the part's symmetry, as :attr:`stable_poses` gives them: poses
        that are one pose turned about the vertical (a ring's 64 mantle facets, 0.4 % each and
        dropped alone; a triangular prism's three sides; a box's opposite faces) are one pose whose
        probability is their sum; poses below 1 % are then dropped."""
        T, p = self._hull_rests
        reps: list[int] = []
        sums: list[float] = []
        for i in range(len(p)):
            for k, j in enumerate(reps):  # T[:, 2, :3]: the world's up in the part frame
                if self.symmetry.same_direction(T[i, 2, :3], T[j, 2, :3]):
                    sums[k] += float(p[i])
                    break
            else:
                reps.append(i)
                sums.append(float(p[i]))
        order = np.argsort(-np.asarray(sums), kind="stable")
        return _drop_rare(T[np.asarray(reps)[order]], np.asarray(sums)[order])

    @cached_property
    def view_areas(self) -> FloatArray:
        """``(K,)`` top-view areas (m^2) the part covers in each of its :attr:`stable_poses` (holes left
        out), as a depth sensor sees them (1 mm lost along every outline)."""
        from scipy import ndimage

        pts, _ = trimesh.sample.sample_surface_even(self.mesh, 20000, seed=0)
        cell = 0.001
        out = []
        for T in self.stable_poses[0]:
            q = np.asarray(pts) @ T[:3, :3].T
            keys = np.floor(q[:, :2] / cell).astype(np.int64)
            keys -= keys.min(axis=0) - 2
            img = np.zeros(keys.max(axis=0) + 3, bool)
            img[keys[:, 0], keys[:, 1]] = True
            img = ndimage.binary_closing(img)
            out.append(ndimage.binary_erosion(img).sum() * cell * cell)
        return np.asarray(out, dtype=np.float64)

    @property
    def view_area(self) -> float:
        """Top-view area (m^2) in the most probable resting pose (see :attr:`view_areas`)."""
        return float(self.view_areas[0])

    @property
    def smallest_view_area(self) -> float:
        """Smallest top-view area (m^2) over the resting poses of probability 5 % or more: a part
        standing on its end shows no more than this."""
        p = self.stable_poses[1]
        keep = p >= 0.05
        keep[0] = True
        return float(self.view_areas[keep].min())

    def sample_surface(self, n: int, rng: np.random.Generator) -> FloatArray:
        """``(n, 3)`` points sampled uniformly on the surface (part frame), drawn from ``rng``."""
        pts, _ = trimesh.sample.sample_surface(self.mesh, n, seed=int(rng.integers(2**31)))
        return np.asarray(pts, dtype=np.float64)


def _drop_rare(T: FloatArray, p: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Resting poses ``T (K, 4, 4)`` and probabilities ``p (K,)`` (most probable first) without
    those below 1 % (the most probable one always kept)."""
    keep = p >= 0.01
    keep[0] = True
    return T[keep], p[keep]


def make_rect() -> Part:
    """The built-in rectangular part (60 x 30 x 20 mm)."""
    dims = (0.060, 0.030, 0.020)
    mesh = trimesh.creation.box(extents=dims)
    return Part("rect", mesh, symmetry_of(mesh), "box", dims)


def make_cyl() -> Part:
    """The built-in cylindrical part (r 15 mm, length 60 mm along x)."""
    r, length = 0.015, 0.060
    mesh = trimesh.creation.cylinder(radius=r, height=length, sections=48)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    return Part("cyl", mesh, symmetry_of(mesh), "cylinder", (r, length))


_SYMMETRY_CACHE: dict[tuple[str, float], Symmetry] = {}


def symmetry_of(mesh: trimesh.Trimesh, tolerance: float = DEFAULT_TOLERANCE_M) -> Symmetry:
    """The symmetry group of ``mesh`` (:func:`binpick.symmetry.find_symmetry`), cached per geometry."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    key = (h.hexdigest(), float(tolerance))
    if key not in _SYMMETRY_CACHE:
        _SYMMETRY_CACHE[key] = find_symmetry(mesh, tolerance)
    return _SYMMETRY_CACHE[key]


def load_mesh_part(path: str | Path, symmetry_tolerance: float = DEFAULT_TOLERANCE_M) -> Part:
    """Load and validate a user mesh (metres) as a part; its symmetry is found from the geometry
    within ``symmetry_tolerance`` metres."""
    p = Path(path)
    if not p.is_file():
        raise PartError(f"mesh file not found: {p}")
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise PartError(f"unsupported mesh format {p.suffix!r}: use one of {', '.join(MESH_SUFFIXES)}")
    raw = p.read_bytes()
    if not raw.strip():
        raise PartError(f"mesh {p} is empty (0 bytes of data): export the part again")
    try:
        mesh = trimesh.load(p, force="mesh", process=True)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise PartError(f"cannot read mesh {p}: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or len(mesh.vertices) < 4:
        if _declares_no_triangles(raw, p.suffix.lower()):
            raise PartError(f"mesh {p} is empty (no triangles): export the part's surface, not only "
                            "its points")
        raise PartError(f"cannot read mesh {p}: not a valid {p.suffix.lower()[1:].upper()} file "
                        f"({len(raw)} bytes, no triangles could be parsed): export it again as STL, "
                        "OBJ or PLY")
    if not np.all(np.isfinite(mesh.vertices)):
        raise PartError(f"mesh {p} has non-finite vertex coordinates")
    ext = float(np.max(mesh.extents))
    if ext > MAX_EXTENT_M:
        raise PartError(
            f"mesh {p} is {ext:.1f} units across: that looks like millimetres (or centimetres, "
            f"inches). binpick expects metres; scale it (by 0.001 for millimetres; a part larger "
            f"than {MAX_EXTENT_M} m is not supported)")
    if ext < MIN_EXTENT_M:
        raise PartError(f"mesh {p} is only {ext * 1000:.2f} mm across: too small to pick")
    bodies = mesh.body_count
    if bodies > 1:
        raise PartError(f"mesh {p} holds {bodies} separate bodies: a part is one rigid body; export "
                        "the one you mean alone (or join them into one solid)")
    if len(mesh.faces) > MAX_FACES:
        mesh = _simplified(mesh, raw, p)
    if not mesh.is_watertight:
        raise PartError(f"mesh {p} is not watertight (it has holes or open edges): "
                        "close it before using it as a part")
    if mesh.volume <= 0:
        mesh.invert()
    mesh.apply_translation(-mesh.center_mass)
    return Part(p.stem, mesh, symmetry_of(mesh, symmetry_tolerance), "mesh",
                tuple(float(e) for e in mesh.extents), source=p.resolve())


def _declares_no_triangles(raw: bytes, suffix: str) -> bool:
    """True when the file's own structure says it holds no triangles (an empty but valid file),
    False when it does not parse as its format at all."""
    if suffix == ".stl":
        if raw.lstrip().lower().startswith(b"solid") and b"facet" not in raw:
            return True
        return len(raw) == 84 and int.from_bytes(raw[80:84], "little") == 0
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        return False
    if suffix == ".obj":
        lines = [ln.split()[0] for ln in text.splitlines() if ln.split()]
        return "v" in lines and "f" not in lines
    return text.startswith("ply") and "element face 0" in text  # .ply


def _simplified(mesh: trimesh.Trimesh, raw: bytes, p: Path) -> trimesh.Trimesh:
    """``mesh`` decimated to ``MAX_FACES`` triangles (Open3D's quadric decimation), cached under
    ``cache_dir("meshes")`` by the file's content; a progress line goes to the log."""
    from binpick.cache import cache_dir, replacing

    path = cache_dir("meshes") / f"{hashlib.sha256(raw).hexdigest()[:16]}-{MAX_FACES}.npz"
    if path.is_file():
        data = np.load(path)
        return trimesh.Trimesh(data["vertices"], data["faces"], process=True)
    _log.warning("simplifying %s for planning: %d -> %d triangles (once; cached)", p, len(mesh.faces),
                 MAX_FACES)
    import open3d as o3d

    om = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(mesh.vertices, np.float64)),
                                   o3d.utility.Vector3iVector(np.asarray(mesh.faces, np.int32)))
    om = om.simplify_quadric_decimation(target_number_of_triangles=MAX_FACES)
    out = trimesh.Trimesh(np.asarray(om.vertices), np.asarray(om.triangles), process=True)
    trimesh.repair.fix_normals(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(path) as tmp:
        np.savez(tmp, vertices=np.asarray(out.vertices), faces=np.asarray(out.faces))
    _log.warning("simplified %s: %d triangles, watertight %s", p, len(out.faces), out.is_watertight)
    return out


def get_part(name_or_path: str | Path, symmetry_tolerance: float = DEFAULT_TOLERANCE_M) -> Part:
    """A built-in part by name, or a user mesh by path. Unknown names raise PartError."""
    s = str(name_or_path)
    if s == "rect":
        return make_rect()
    if s == "cyl":
        return make_cyl()
    if Path(s).suffix.lower() in MESH_SUFFIXES or Path(s).exists():
        return load_mesh_part(s, symmetry_tolerance)
    raise PartError(f"unknown part {s!r}: use a built-in ({', '.join(BUILTIN_PARTS)}) "
                    "or a mesh path (.stl, .obj, .ply)")
