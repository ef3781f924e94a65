"""Symmetry from the mesh: known groups of hand-made meshes, and the built-ins' hand-written groups."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from binpick.geometry import rotation_from_euler
from binpick.parts import get_part
from binpick.shapes import example_mesh
from binpick.symmetry import Symmetry, find_symmetry, same_group


def _centred(m: trimesh.Trimesh) -> trimesh.Trimesh:
    m = m.copy()
    m.apply_translation(-m.center_mass)
    return m


def _rot(axis: str, angle: float) -> np.ndarray:
    return rotation_from_euler(axis, [angle])


def _l_bracket() -> trimesh.Trimesh:
    a = trimesh.creation.box(extents=(0.05, 0.03, 0.006))
    a.apply_translation((0.025, 0.0, 0.003))
    b = trimesh.creation.box(extents=(0.006, 0.03, 0.035))
    b.apply_translation((0.003, 0.0, 0.0175))
    return _centred(trimesh.boolean.union([a, b], engine="manifold"))


@pytest.mark.parametrize(("mesh", "order", "revolution"), [
    (trimesh.creation.box(extents=(0.04, 0.04, 0.04)), 24, False),   # cube: O
    (trimesh.creation.box(extents=(0.06, 0.03, 0.02)), 4, False),    # three different sides: D2
    (trimesh.creation.box(extents=(0.06, 0.03, 0.03)), 8, False),    # square prism: D4
    (trimesh.creation.cylinder(radius=0.015, height=0.06, sections=48), 2, True),  # revolution + flip
    (trimesh.creation.cone(radius=0.02, height=0.05, sections=48), 1, True),  # revolution, no flip
    (_l_bracket(), 1, False),                                         # no symmetry
])
def test_known_groups(mesh, order, revolution):
    s = find_symmetry(_centred(mesh))
    assert s.order == order
    assert (s.axis is not None) == revolution
    for S in s.discrete:  # proper rotations
        np.testing.assert_allclose(S @ S.T, np.eye(3), atol=1e-6)
        assert np.linalg.det(S) > 0


def test_axis_and_elements_of_a_square_prism():
    s = find_symmetry(_centred(trimesh.creation.box(extents=(0.06, 0.03, 0.03))))
    assert s.rotation_error(_rot("x", np.pi / 2), np.eye(3)) < 1e-6  # quarter turn about the long axis
    assert abs(s.rotation_error(_rot("z", np.pi / 2), np.eye(3)) - np.pi / 2) < 1e-6


def test_builtins_agree_with_their_hand_written_groups():
    rect, cyl = get_part("rect"), get_part("cyl")
    box = Symmetry(np.stack([np.eye(3), _rot("x", np.pi), _rot("y", np.pi), _rot("z", np.pi)]))
    assert same_group(rect.symmetry, box)
    hand_cyl = Symmetry(np.stack([np.eye(3), _rot("y", np.pi)]), axis=np.array([1.0, 0.0, 0.0]))
    assert same_group(cyl.symmetry, hand_cyl)
    np.testing.assert_allclose(np.abs(cyl.symmetry.axis), [1.0, 0.0, 0.0], atol=1e-6)
    assert not same_group(rect.symmetry, Symmetry(np.eye(3)[None]))  # the test can tell groups apart


def test_example_shapes():
    assert find_symmetry(example_mesh("bracket")).order == 1
    tri = find_symmetry(example_mesh("triprism"))
    assert tri.order == 6 and tri.axis is None and tri.describe().startswith("D3")
    assert find_symmetry(example_mesh("hexprism")).order == 12
    ring = find_symmetry(example_mesh("ring"))
    assert ring.axis is not None and ring.order == 2
    assert find_symmetry(example_mesh("tall")).order == 2


def test_tolerance_is_in_metres():
    m = _centred(trimesh.creation.box(extents=(0.0600, 0.0300, 0.0303)))  # 0.3 mm off square
    assert find_symmetry(m, tolerance=0.0001).order == 4
    assert find_symmetry(m, tolerance=0.001).order == 8


def test_rotation_errors_match_the_scalar_version():
    s = find_symmetry(example_mesh("triprism"))
    Rs = Rotation.random(20, random_state=np.random.default_rng(0)).as_matrix()
    R0 = Rotation.random(random_state=np.random.default_rng(1)).as_matrix()
    np.testing.assert_allclose(s.rotation_errors(Rs, R0), [s.rotation_error(R, R0) for R in Rs], atol=1e-9)


def test_pairwise_errors_match_the_scalar_version():
    Rs = Rotation.random(12, random_state=np.random.default_rng(2)).as_matrix()
    for s in (find_symmetry(example_mesh("triprism")), find_symmetry(example_mesh("ring"))):
        want = [[s.rotation_error(b, a) for b in Rs] for a in Rs]
        np.testing.assert_allclose(s.pairwise_errors(Rs), want, atol=1e-7)


def test_directions_modulo_the_group():
    box = find_symmetry(_centred(trimesh.creation.box(extents=(0.06, 0.03, 0.02))))  # D2
    z, x = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    assert box.same_direction(z, -z) and not box.same_direction(z, x)
    tilted = _rot("y", np.radians(10)) @ z
    assert not box.same_direction(z, tilted)
    ang, w = box.closest_direction(z, -tilted)
    assert abs(np.degrees(ang) - 10) < 1e-6 and w @ z > 0
    # a cylinder (axis z, with flips): every direction square to the axis is one direction, and a
    # tilted one is closest to u after a turn about the axis: only the tilt is left
    cyl = find_symmetry(_centred(trimesh.creation.cylinder(radius=0.015, height=0.06, sections=48)))
    side = np.array([np.cos(1.0), np.sin(1.0), 0.0])
    assert cyl.same_direction(x, side) and cyl.same_direction(z, -z) and not cyl.same_direction(x, z)
    ang, w = cyl.closest_direction(side, _rot("x", np.radians(7)) @ np.array([0.0, -1.0, 0.0]))
    assert abs(np.degrees(ang) - 7) < 1e-3 and abs(w @ cyl.axis) > 0.1
    # no symmetry: only the direction itself
    bracket = find_symmetry(_l_bracket())
    assert bracket.same_direction(z, z) and not bracket.same_direction(z, -z)
