import numpy as np
import pytest
import trimesh

from binpick.errors import PartError
from binpick.geometry import rotation_from_euler
from binpick.parts import get_part


def test_builtins():
    rect, cyl = get_part("rect"), get_part("cyl")
    np.testing.assert_allclose(rect.extents, [0.06, 0.03, 0.02], atol=1e-9)
    np.testing.assert_allclose(cyl.extents, [0.06, 0.03, 0.03], atol=1e-4)
    assert rect.mesh.is_watertight and cyl.mesh.is_watertight


def test_symmetry_errors():
    rect, cyl = get_part("rect"), get_part("cyl")
    R = rotation_from_euler("z", [np.pi])
    assert rect.symmetry.rotation_error(R, np.eye(3)) < 1e-9  # 180 deg about z is the same box
    R90 = rotation_from_euler("z", [np.pi / 2])
    assert abs(rect.symmetry.rotation_error(R90, np.eye(3)) - np.pi / 2) < 1e-9
    Rx = rotation_from_euler("x", [0.7])
    assert cyl.symmetry.rotation_error(Rx, np.eye(3)) < 1e-9  # free about its axis
    Rz = rotation_from_euler("z", [0.1])
    assert abs(cyl.symmetry.rotation_error(Rz, np.eye(3)) - 0.1) < 1e-9


def test_resting_poses_are_counted_modulo_symmetry(tmp_path):
    from binpick.shapes import write_example

    # a box: one resting pose per pair of opposite faces, largest face most probable
    Ts, p = get_part("rect").resting_poses
    assert len(get_part("rect").stable_poses[0]) == 6  # every face its own pose there
    assert len(Ts) == 3 and abs(p.sum() - 1.0) < 1e-6 and np.all(np.diff(p) <= 0)
    np.testing.assert_allclose(np.abs(Ts[0][2, :3]), [0, 0, 1], atol=1e-6)  # on a 60 x 30 face
    # a ring: lying on a face (either) or on its mantle (any of the 64 facets, 0.4 % each alone,
    # which would be dropped): two resting poses
    ring = get_part(write_example("ring", tmp_path))
    Ts, p = ring.resting_poses
    assert len(Ts) == 2 and abs(p.sum() - 1.0) < 1e-6
    assert abs(Ts[0][2, :3] @ ring.symmetry.axis) > 0.99 and abs(Ts[1][2, :3] @ ring.symmetry.axis) < 0.01
    assert 0.1 < p[1] < 0.4
    raw = ring.mesh.compute_stable_poses(n_samples=1, threshold=0.0)[1]
    assert len(raw) > 60 and np.max(np.sort(raw)[:-2]) < 0.01


def test_unknown_part():
    with pytest.raises(PartError, match="unknown part 'bolt'"):
        get_part("bolt")


def test_mesh_validation(tmp_path):
    good = tmp_path / "good.stl"
    trimesh.creation.box(extents=(0.05, 0.03, 0.02)).export(good)
    assert get_part(str(good)).name == "good"

    mm = tmp_path / "mm.stl"
    trimesh.creation.box(extents=(50, 30, 20)).export(mm)
    with pytest.raises(PartError, match="millimetres"):
        get_part(str(mm))

    holey = trimesh.creation.box(extents=(0.05, 0.03, 0.02))
    holey.update_faces(np.arange(len(holey.faces)) != 0)
    hp = tmp_path / "holey.stl"
    holey.export(hp)
    with pytest.raises(PartError, match="watertight"):
        get_part(str(hp))

    empty = tmp_path / "empty.stl"
    empty.write_bytes(b"")
    with pytest.raises(PartError):
        get_part(str(empty))

    junk = tmp_path / "junk.obj"
    junk.write_text("this is not a mesh\n")
    with pytest.raises(PartError):
        get_part(str(junk))


def test_a_mesh_over_the_face_budget_is_simplified_once(tmp_path, monkeypatch, caplog):
    import logging

    import trimesh

    import binpick.parts as parts_mod

    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(parts_mod, "MAX_FACES", 400)
    path = tmp_path / "block.stl"
    trimesh.creation.box(extents=(0.03, 0.02, 0.01)).subdivide().subdivide().subdivide().export(path)  # 768
    with caplog.at_level(logging.WARNING, logger="binpick.parts"):
        part = parts_mod.get_part(path)
    assert len(part.mesh.faces) <= 400 and part.mesh.is_watertight
    np.testing.assert_allclose(part.extents, [0.03, 0.02, 0.01], atol=1e-4)
    assert any("simplifying" in r.message for r in caplog.records)  # the progress line
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="binpick.parts"):
        again = parts_mod.get_part(path)
    assert np.array_equal(again.mesh.faces, part.mesh.faces) and not caplog.records  # from the cache
