"""Example user parts, generated in code (no binaries in the repository).

Four shapes a user might bring, each a watertight mesh in metres, sized for the hand and the bin:

* ``bracket``: a non-convex L-bracket with unequal legs (45 and 30 mm, 30 mm wide, 6 mm thick);
  no symmetry.
* ``triprism``: an equilateral triangular prism (50 mm sides, 16 mm high) with its corners cut
  4 mm back (each cut face parallel to the opposite side, so a parallel gripper can hold it); 3-fold
  symmetric about its axis, with three 2-fold flips (D3).
* ``ring``: a ring (outer radius 26 mm, inner 17 mm, 12 mm high: the hole takes a finger); a body
  of revolution with flips.
* ``tall``: a tall trapezoidal prism (bottom 26 mm, top 16 mm wide, 20 mm deep, 56 mm long) that
  can rest on its long faces or stand on its end; one 2-fold flip.

Also available (:data:`MORE_SHAPES`): ``hexprism``, a hexagonal prism (corner radius 20 mm, 16 mm
high, D6): standing on its end face it shows the sensor little but its top face, whose outline
alone holds its yaw (``perception.outline_yaw``). ``pin``: a stepped pin, a body of revolution (collar radius
10 mm, 5 mm high, on a shaft of radius 5 mm, 40 mm long in all) that stands on its collar in 8 % of
trimesh's resting estimate and lies on its side otherwise: standing, the sensor sees little more
than its shaft's end. ``tee``: a T-bracket (a 50 x 12 x 6 mm flange on a 40 mm high, 6 mm thick
web, 12 mm wide; C2). ``gear``: a gear blank with 8 teeth (root radius 18 mm, tip 24 mm, 10 mm
thick; D8).

Prisms of several-fold symmetry whose yaw the top face's outline must fix (:data:`PRISM_SHAPES`,
issue 20): ``pentprism``, a pentagonal prism (corner radius 20 mm, 16 mm high, D5) standing on its
end; ``hexbar``, a hexagonal bar (corner radius 12 mm, 50 mm long, D6) lying on a rectangular side
face; ``tribar``, a triangular bar (24 mm sides, 50 mm long, D3) lying on a rectangular side face,
its ridge up.

:func:`example_mesh` builds one; :func:`write_example` writes it as STL for the CLI.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from binpick.errors import PartError

EXAMPLE_SHAPES = ("bracket", "triprism", "ring", "tall")
MORE_SHAPES = ("hexprism", "pin", "tee", "gear")
PRISM_SHAPES = ("pentprism", "hexbar", "tribar")


def _regular_prism(n: int, radius: float, height: float) -> trimesh.Trimesh:
    """A right prism over the regular ``n``-gon of corner ``radius`` (m), ``height`` along z."""
    ang = np.arange(n) * 2 * np.pi / n
    return _prism(radius * np.c_[np.cos(ang), np.sin(ang)], height)


def _prism(polygon: np.ndarray, height: float) -> trimesh.Trimesh:
    """A right prism over the convex ``polygon (n, 2)`` (metres), ``height`` along z, centred."""
    poly = np.asarray(polygon, dtype=np.float64)
    v = np.vstack([np.c_[poly, np.full(len(poly), -height / 2)], np.c_[poly, np.full(len(poly), height / 2)]])
    return trimesh.convex.convex_hull(v)


def _star_prism(outline: np.ndarray, height: float) -> trimesh.Trimesh:
    """A right prism over the polygon ``outline (n, 2)`` (metres, counter-clockwise, star-shaped about
    the origin: a fan from it triangulates each end), ``height`` along z, centred."""
    n = len(outline)
    h = height / 2
    v = np.vstack([np.c_[outline, np.full(n, -h)], np.c_[outline, np.full(n, h)], [[0, 0, -h], [0, 0, h]]])
    i = np.arange(n)
    j = (i + 1) % n
    bottom, top = 2 * n, 2 * n + 1
    faces = np.vstack([np.c_[np.full(n, bottom), j, i], np.c_[np.full(n, top), n + i, n + j],
                       np.c_[i, j, n + j], np.c_[i, n + j, n + i]])
    return trimesh.Trimesh(v, faces, process=True)


def example_mesh(name: str) -> trimesh.Trimesh:
    """The example shape ``name`` (one of :data:`EXAMPLE_SHAPES`), centred on its centre of mass."""
    if name == "bracket":
        a = trimesh.creation.box(extents=(0.045, 0.030, 0.006))
        a.apply_translation((0.045 / 2, 0.0, 0.003))
        b = trimesh.creation.box(extents=(0.006, 0.030, 0.030))
        b.apply_translation((0.003, 0.0, 0.015))
        m = trimesh.boolean.union([a, b], engine="manifold")
    elif name == "hexprism":
        m = _regular_prism(6, 0.020, 0.016)
    elif name == "pentprism":
        m = _regular_prism(5, 0.020, 0.016)
    elif name in ("hexbar", "tribar"):  # long bars: the axis along x, lying on a side face
        sides, radius = (6, 0.012) if name == "hexbar" else (3, 0.024 / np.sqrt(3))
        m = _regular_prism(sides, radius, 0.050)
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    elif name == "triprism":
        ang = np.pi / 2 + np.arange(3) * 2 * np.pi / 3
        tri = 0.050 / np.sqrt(3) * np.c_[np.cos(ang), np.sin(ang)]
        # corners cut 4 mm along both edges: each cut face parallel to the opposite side (a grip)
        cut = []
        for i in range(3):
            v, a, b = tri[i], tri[i - 1], tri[(i + 1) % 3]
            cut += [v + 0.004 * (a - v) / np.linalg.norm(a - v), v + 0.004 * (b - v) / np.linalg.norm(b - v)]
        m = _prism(np.array(cut), 0.016)
    elif name == "pin":
        profile = np.array([[0.0, 0.0], [0.010, 0.0], [0.010, 0.005], [0.005, 0.005], [0.005, 0.040],
                            [0.0, 0.040]])
        m = trimesh.creation.revolve(profile, sections=48)
    elif name == "tee":
        flange = trimesh.creation.box(extents=(0.050, 0.012, 0.006))
        flange.apply_translation((0.0, 0.0, 0.003))
        web = trimesh.creation.box(extents=(0.006, 0.012, 0.040))
        web.apply_translation((0.0, 0.0, 0.020))
        m = trimesh.boolean.union([flange, web], engine="manifold")
    elif name == "gear":
        ang = np.arange(32) * 2 * np.pi / 32  # 8 teeth: tip, tip, root, root per tooth
        rad = np.where(np.arange(32) % 4 < 2, 0.024, 0.018)
        outline = np.c_[rad * np.cos(ang), rad * np.sin(ang)]
        m = _star_prism(outline, 0.010)
    elif name == "ring":
        m = trimesh.creation.annulus(r_min=0.017, r_max=0.026, height=0.012, sections=64)
    elif name == "tall":
        # trapezoid in the x-y plane (x across, y depth), extruded along z, then the long axis to x
        m = _prism(np.array([[-0.013, -0.010], [0.013, -0.010], [0.008, 0.010], [-0.008, 0.010]]), 0.056)
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    else:
        raise PartError(f"unknown example shape {name!r}: use one of "
                        f"{', '.join(EXAMPLE_SHAPES + MORE_SHAPES + PRISM_SHAPES)}")
    m = trimesh.Trimesh(m.vertices, m.faces, process=True)
    trimesh.repair.fix_normals(m)
    m.apply_translation(-m.center_mass)
    return m


def write_example(name: str, directory: str | Path) -> Path:
    """Write the example shape ``name`` as ``<directory>/<name>.stl``; returns the path."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    p = d / f"{name}.stl"
    example_mesh(name).export(p)
    return p
