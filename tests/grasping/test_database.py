from __future__ import annotations

import numpy as np
import pytest
import trimesh

from binpick.config import replace
from binpick.errors import DataError
from binpick.geometry import make_pose
from binpick.grasping.database import (
    GraspDatabase,
    build_database,
    contact_patches,
    database_key,
    load_or_build,
    self_collision_free,
)
from binpick.hand import hand_boxes
from binpick.parts import get_part, load_mesh_part


def test_entries_are_consistent(rect_db, small_cfg):
    db, hand = rect_db, small_cfg.hand
    assert len(db) == small_cfg.grasping.database_size
    assert np.all(db.opening <= hand.stroke + 1e-12)
    assert np.all(db.width < db.opening) and np.all(db.width > 0)
    assert np.all((db.stability > 0) & (db.stability < 1))
    assert np.all(np.diff(db.stability) <= 0), "sorted best first"
    R = db.T_obj_tcp[:, :3, :3]
    assert np.allclose(np.einsum("nji,njk->nik", R, R), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)
    # both built-in closing widths of the block (30 mm across y, 60 mm along x) and top-down grasps
    assert np.any(np.isclose(db.width, 0.030, atol=1e-3))
    assert np.any(db.T_obj_tcp[:, 2, 2] < -0.99)


def test_fingertips_stop_short_of_the_far_side(rect_db, rect, small_cfg):
    z, r = rect_db.T_obj_tcp[:, :3, 2], rect_db.T_obj_tcp[:, :3, 3]
    far = (z @ np.asarray(rect.mesh.vertices).T).max(axis=1)
    assert np.all(np.einsum("ni,ni->n", r, z) <= far - small_cfg.grasping.tip_clearance + 1e-12)
    # e.g. top-down grasps keep their fingertips above the block's bottom face (z = -0.01)
    down = z[:, 2] < -0.99
    assert np.all(r[down, 2] >= -0.01 + small_cfg.grasping.tip_clearance - 1e-12)


def _box_grid(center, half, step=0.0015):
    axes = [
        np.linspace(c - h, c + h, max(2, int(np.ceil(2 * h / step)) + 1))
        for c, h in zip(center, half, strict=True)
    ]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def test_hand_does_not_penetrate_the_part(rect_db, rect, small_cfg):
    """Independent check (trimesh point containment on a 1.5 mm grid of every hand box)."""
    hand = small_cfg.hand
    c, h = hand_boxes(hand, rect_db.opening, approach=hand.approach_distance)
    for i in range(len(rect_db)):
        T = rect_db.T_obj_tcp[i]
        pts = np.concatenate([_box_grid(c[i, b], h[i, b]) for b in range(3)]) @ T[:3, :3].T + T[:3, 3]
        near = pts[np.all(np.abs(pts) < np.asarray(rect.dims) / 2 + 0.002, axis=1)]
        if len(near):
            assert not rect.mesh.contains(near).any(), f"grasp {i} penetrates the part"


def test_self_collision_detects_a_penetrating_hand(rect, small_cfg):
    hand = small_cfg.hand
    # top-down across y, opening 40 mm: free; opening 20 mm (narrower than the 30 mm block): collides
    R = np.column_stack([[-1, 0, 0], [0, 1, 0], [0, 0, -1]]).astype(float)
    T = make_pose(R, [0, 0, -0.006])[None].repeat(2, axis=0)
    free = self_collision_free(rect, hand, T, np.array([0.040, 0.020]))
    assert free.tolist() == [True, False]


def test_stability_index_prefers_centred_deep_grasps(rect, small_cfg):
    hand, g = small_cfg.hand, small_cfg.grasping
    # closing along the block's y (x axis of the tool along the block's x), approach straight down
    R = np.column_stack([[-1, 0, 0], [0, 1, 0], [0, 0, -1]]).astype(float)
    poses = np.stack(
        [
            make_pose(R, [0.0, 0.0, -0.008]),  # centred, fingertips 2 mm above the bottom
            make_pose(R, [0.02, 0.0, -0.008]),  # 20 mm off the centre of mass along x
            make_pose(R, [0.0, 0.0, 0.004]),
        ]
    )  # centred but shallow
    info = contact_patches(rect, hand, g, poses, np.full(3, 0.040))
    assert info["valid"].all()
    assert np.allclose(info["width"], 0.030, atol=1e-6)
    assert np.allclose(info["alignment"], 1.0)
    assert info["lever"][0] == pytest.approx(0.0, abs=1e-3)
    assert info["lever"][1] == pytest.approx(0.02, abs=1e-3)
    I = info["stability"]
    assert I[0] > I[1] and I[0] > I[2]
    # the index is rho / (rho + lever + e): check it against its own terms
    rho = info["patch_radius"]
    assert np.allclose(I, rho / (rho + info["lever"] + g.stability_offset), atol=1e-9)
    # patch of the centred grasp: 20 mm (finger width) x 18 mm (fingertip to top face); the mean
    # distance of a uniform 20 x 18 mm rectangle from its centre is about 7.2 mm
    assert rho[0] == pytest.approx(0.0072, rel=0.12)


def test_cache_reuses_and_invalidates(tmp_path, small_cfg, rect):
    g = replace(small_cfg, **{"grasping.database_size": 10}).grasping
    db1 = load_or_build(rect, small_cfg.hand, g, tmp_path)
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1
    mtime = files[0].stat().st_mtime_ns
    db2 = load_or_build(rect, small_cfg.hand, g, tmp_path)
    assert files[0].stat().st_mtime_ns == mtime
    assert np.array_equal(db1.T_obj_tcp, db2.T_obj_tcp)
    other_hand = replace(small_cfg, **{"hand.finger_width": 0.015}).hand
    assert database_key(rect, other_hand, g) != db1.key
    bigger = trimesh.creation.box(extents=(0.06, 0.03, 0.021))
    part2 = type(rect)("rect", bigger, rect.symmetry, "box", (0.06, 0.03, 0.021))
    assert database_key(part2, small_cfg.hand, g) != db1.key
    load_or_build(rect, other_hand, g, tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 2


def test_save_load_round_trip_and_refuses_garbage(tmp_path, rect_db):
    p = rect_db.save(tmp_path / "db.npz")
    back = GraspDatabase.load(p)
    assert np.array_equal(back.T_obj_tcp, rect_db.T_obj_tcp) and back.key == rect_db.key
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a database")
    with pytest.raises(DataError):
        GraspDatabase.load(bad)


def test_a_database_is_written_exactly_at_any_suffix(tmp_path, rect_db):
    out = tmp_path / "rect.grasps"  # not .npz: savez must not add one, the temporary must not stay
    assert rect_db.save(out) == out
    assert [p.name for p in tmp_path.iterdir()] == ["rect.grasps"]
    assert len(GraspDatabase.load(out)) == len(rect_db)


def test_sampling_is_seeded(small_cfg, rect):
    g = replace(small_cfg, **{"grasping.database_size": 8}).grasping
    a = build_database(rect, small_cfg.hand, g, np.random.default_rng(3))
    b = build_database(rect, small_cfg.hand, g, np.random.default_rng(3))
    assert np.array_equal(a.T_obj_tcp, b.T_obj_tcp)


def test_user_mesh_and_cylinder(tmp_path, small_cfg):
    mesh = trimesh.creation.capsule(height=0.03, radius=0.012)
    path = tmp_path / "capsule.stl"
    mesh.export(path)
    g = replace(small_cfg, **{"grasping.database_size": 12}).grasping
    for part in (load_mesh_part(path), get_part("cyl")):
        db = build_database(part, small_cfg.hand, g, np.random.default_rng(0))
        assert len(db) == 12 and np.all(db.stability > 0)


def test_a_mesh_gets_top_down_grasps_in_each_resting_pose(tmp_path, small_cfg):
    # The bracket lies on its long leg (30 %) or on its back, both legs' edges down (25 %): a
    # database chosen top-down about the part's -z only leaves the second pose almost no grasp from
    # above (the demo then stopped on "no feasible grasp").
    from binpick.shapes import write_example

    part = load_mesh_part(write_example("bracket", tmp_path))
    db = build_database(part, small_cfg.hand, small_cfg.grasping, np.random.default_rng(0))
    Ts, probs = part.stable_poses
    approach = db.T_obj_tcp[:, :3, 2]
    from binpick.config import BinConfig
    from binpick.grasping.candidates import bin_prune_mask

    total = probs[probs >= 0.05].sum()
    for T, p in zip(Ts, probs, strict=True):
        if p >= 0.05:
            share = np.floor(p / total * 20)
            down = approach @ T[2, :3] <= -np.cos(np.radians(45.0))
            assert down.sum() >= share, (p, down.sum())
            # and, the part resting so at the bin's centre, they keep the hand above the floor
            W = np.einsum("ij,njk->nik", T, db.T_obj_tcp)
            g = small_cfg.grasping
            kept = bin_prune_mask(W, db.opening, small_cfg.hand, BinConfig(), g.floor_clearance)
            assert (kept & down).sum() >= share, (p, (kept & down).sum())


def test_a_wedge_is_gripped_across_its_slanted_faces(tmp_path, small_cfg):
    # The tall example part's long sides lean 14 deg inwards, 28 deg to each other: a ray along one
    # side's normal leaves through the other at 28 deg, outside the 15 deg cone, so without the cone
    # search the part had no grasp across its width, only end to end (the demo left one lying with
    # an end at the wall: "no feasible grasp").
    from binpick.grasping.database import antipodal_pairs
    from binpick.shapes import write_example

    part = load_mesh_part(write_example("tall", tmp_path))
    _c, y, w = antipodal_pairs(part, small_cfg.hand, small_cfg.grasping, np.random.default_rng(0))
    across = np.abs(y[:, 2]) > np.cos(np.radians(2.0))  # part z: across the trapezoid's width
    assert across.sum() >= 30
    assert np.all((w[across] > 0.015) & (w[across] < 0.027))  # between the top's 16 and the bottom's 26 mm
    db = build_database(part, small_cfg.hand, small_cfg.grasping, np.random.default_rng(0))
    assert np.sum(np.abs(db.T_obj_tcp[:, 2, 1]) > np.cos(np.radians(2.0))) >= 10  # closing across


def test_the_cone_search_leaves_parallel_faced_parts_alone(small_cfg, rect):
    # every normal ray of a box finds its parallel partner: the cone adds nothing
    from binpick.grasping.database import _ray_scene, antipodal_pairs

    _c, y, _w = antipodal_pairs(rect, small_cfg.hand, small_cfg.grasping, np.random.default_rng(0),
                              _ray_scene(rect.mesh))
    assert np.allclose(np.abs(y).max(axis=1), 1.0, atol=1e-6)  # every axis along a box axis
