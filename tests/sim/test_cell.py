"""The MuJoCo model of the cell: settings, frames, removal, parking, evaluation API."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from binpick.config import Config, replace
from binpick.errors import SceneError
from binpick.parts import get_part
from binpick.sim.cell import R_REST, SimCell, build_cell, build_mjcf, hand_joint_targets

from .helpers import REST_HEIGHT, pose


def test_mjcf_uses_measured_settings():
    cfg = Config()
    xml = build_mjcf(cfg, get_part("rect"), 2)
    assert '<compiler angle="radian"' in xml
    cell = SimCell(cfg, get_part("rect"), 2)
    m = cell.model
    assert m.opt.timestep == pytest.approx(0.002)
    assert m.opt.impratio == pytest.approx(10.0)
    assert m.opt.iterations == 100
    assert np.all(m.geom_condim == 4)
    assert np.allclose(m.geom_solref, [0.005, 1.0])
    assert np.allclose(m.geom_solimp[:, :3], [0.95, 0.99, 0.001])
    fingers = cell.ids.finger_geoms
    assert np.allclose(m.geom_friction[fingers, 0], 1.0)
    assert np.allclose(m.geom_friction[cell.ids.part_geoms[0], 0], 0.4)
    assert m.vis.global_.offwidth >= 640 and m.vis.global_.offheight >= 480


def test_hand_reaches_tilted_pose():
    from scipy.spatial.transform import Rotation

    cfg = Config()
    cell = build_cell(cfg, get_part("rect"), np.array([pose(0, 0, 0.01)]))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [0.4, -0.3, 1.2]).as_matrix() @ R_REST
    T[:3, 3] = [0.02, -0.03, 0.15]
    cell.set_hand(T, 0.04)
    assert np.allclose(cell.tcp_pose(), T, atol=1e-9)
    q = hand_joint_targets(T)
    assert np.allclose(cell.data.qpos[cell.ids.hand_qpos], q)
    opening = float(np.sum(cell.data.qpos[cell.ids.finger_qpos]))
    assert opening == pytest.approx(0.04)


def test_remove_part_parks_it_and_keeps_the_others():
    cfg = Config()
    cell = build_cell(cfg, get_part("rect"), np.array([pose(0, 0, 0.01), pose(0, 0.05, 0.01)]), settle=0.1)
    before = cell.truth_poses()
    cell.remove_part(0)
    assert cell.present() == [1]
    assert np.all(cell.model.geom_contype[cell.ids.part_geoms[0]] == 0)
    cell.settle(0.3)
    after = cell.truth_poses()
    assert np.linalg.norm(after[0, :3, 3]) > 5.0  # far outside the cell
    assert np.allclose(after[1], before[1], atol=1e-4)
    with pytest.raises(SceneError, match="out of range"):
        cell.remove_part(7)


def test_park_hand_is_above_and_behind_the_bin():
    cfg = Config()
    cell = build_cell(cfg, get_part("cyl"), np.array([pose(0, 0, 0.015)]))
    cell.park_hand()
    p = cell.tcp_pose()[:3, 3]
    assert p[0] < -cfg.bin.inner_size[0] / 2 - 0.3 and p[2] > 1.0


def test_truth_api_shapes():
    cfg = Config()
    poses = np.array([pose(0, 0, 0.01, 0.3), pose(0.08, 0, 0.01)])
    cell = build_cell(cfg, get_part("rect"), poses)
    assert cell.truth_poses().shape == (2, 4, 4)
    assert np.allclose(cell.truth_poses(), poses, atol=1e-9)
    b = cell.truth_bin()
    assert np.allclose(b["inner_size"], cfg.bin.inner_size)
    assert np.allclose(b["T_world_bin"], np.eye(4))


def test_build_cell_rejects_bad_poses():
    with pytest.raises(SceneError):
        build_cell(Config(), get_part("rect"), np.zeros((0, 4, 4)))
    with pytest.raises(SceneError):
        build_cell(Config(), get_part("rect"), np.full((1, 4, 4), np.nan))


def _mesh_world_vertices(cell: SimCell) -> np.ndarray:
    """World vertices of all mesh geoms of part 0, as MuJoCo places them."""
    m, d = cell.model, cell.data
    out = []
    for g in cell.ids.part_geoms[0]:
        mid = m.geom_dataid[g]
        a, n = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
        v = m.mesh_vert[a:a + n]
        out.append(v @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g])
    return np.concatenate(out)


@pytest.mark.parametrize("nonconvex", [False, True])
def test_mesh_part_pose_is_the_body_frame(tmp_path, monkeypatch, nonconvex):
    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path / "cache"))
    # an asymmetric convex wedge, or an L-shaped (non-convex) bracket
    if nonconvex:
        a = trimesh.creation.box(extents=(0.05, 0.015, 0.012))
        b = trimesh.creation.box(extents=(0.015, 0.04, 0.012))
        b.apply_translation((0.0175, 0.0125, 0.0))
        mesh = a.union(b)
    else:
        mesh = trimesh.convex.convex_hull(np.array(
            [[0, 0, 0], [0.05, 0, 0], [0, 0.03, 0], [0, 0, 0.02], [0.05, 0.01, 0.004], [0.01, 0.03, 0.015]]))
    path = tmp_path / "p.stl"
    mesh.export(path)
    part = get_part(path)
    T = pose(0.01, -0.02, 0.05, 0.7)
    cell = build_cell(Config(), part, np.array([T]))
    got = _mesh_world_vertices(cell)
    expected = part.mesh.vertices @ T[:3, :3].T + T[:3, 3]
    # every simulated vertex lies on the part placed at the body pose (hull pieces of its surface)
    dist = np.abs(trimesh.proximity.signed_distance(part.mesh, (got - T[:3, 3]) @ T[:3, :3]))
    assert np.max(dist) < 2e-3
    assert np.allclose(got.min(0), expected.min(0), atol=2e-3)
    assert np.allclose(got.max(0), expected.max(0), atol=2e-3)
    assert np.allclose(cell.truth_poses()[0], T, atol=1e-9)
    # the geom frame is NOT the part frame (MuJoCo re-centres and re-orients each mesh)
    g0 = cell.ids.part_geoms[0][0]
    same_pos = np.allclose(cell.data.geom_xpos[g0], T[:3, 3], atol=1e-4)
    same_rot = np.allclose(cell.data.geom_xmat[g0].reshape(3, 3), T[:3, :3], atol=1e-4)
    assert not (same_pos and same_rot)
    if nonconvex:
        assert len(cell.ids.part_geoms[0]) >= 2
        assert list((tmp_path / "cache" / "coacd").glob(f"{part.fingerprint}.npz"))


def test_part_lies_still_after_settling():
    cfg = Config()
    for name in ("rect", "cyl"):
        cell = build_cell(cfg, get_part(name), np.array([pose(0, 0, REST_HEIGHT[name] + 0.0005)]), settle=0.5)
        assert cell.truth_poses()[0, 2, 3] == pytest.approx(REST_HEIGHT[name], abs=3e-4)


def _finger_vertices(cell: SimCell, g: int) -> np.ndarray:
    """A mesh finger's vertices (K, 3) in its finger body's frame (MuJoCo re-centres the mesh)."""
    import mujoco

    m = cell.model
    mid = m.geom_dataid[g]
    v = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, m.geom_quat[g])
    return v @ R.reshape(3, 3).T + m.geom_pos[g]


def test_chamfered_fingertips_are_in_the_compiled_hand():
    import mujoco

    cfg = Config()  # chamfer 5 mm across x 10 mm up on 8 mm fingers
    xml = build_mjcf(cfg, get_part("rect"), 1)
    assert 'mesh name="finger_l_mesh"' in xml and 'mesh name="finger_r_mesh"' in xml
    cell = SimCell(cfg, get_part("rect"), 1)
    for g, sign in zip(cell.ids.finger_geoms, (1.0, -1.0), strict=True):
        assert cell.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
        v = _finger_vertices(cell, g)
        y = sign * v[:, 1]  # outwards from the inner face
        tip = np.isclose(v[:, 2], 0.0, atol=1e-6)  # (mesh vertices are float32)
        assert tip.sum() == 4 and np.isclose(y[tip].max(), 0.003, atol=1e-6)  # flat tip 3 mm wide
        assert np.isclose(y.max(), 0.008, atol=1e-6) and np.isclose(y.min(), 0.0, atol=1e-6)
        full = np.isclose(y, 0.008, atol=1e-6)
        assert np.isclose(v[full, 2].max(), -0.010, atol=1e-6)  # full thickness from 10 mm up
    square = SimCell(replace(cfg, **{"hand.tip_chamfer_width": 0.0, "hand.tip_chamfer_height": 0.0}),
                     get_part("rect"), 1)
    assert np.all(square.model.geom_type[square.ids.finger_geoms] == mujoco.mjtGeom.mjGEOM_BOX)


def test_bin_friction_and_part_density_reach_the_compiled_model():
    cfg = replace(Config(), **{"physics.bin_friction": 0.9, "physics.part_density": 5000.0})
    cell = SimCell(cfg, get_part("rect"), 2)
    m = cell.model
    lining = [g for g in cell.bin_geoms if m.geom(g).name.startswith("bin_")]  # floor slab + 4 walls
    assert len(lining) == 5 and np.allclose(m.geom_friction[lining, 0], 0.9)
    assert np.allclose(m.geom_friction[np.concatenate(cell.ids.part_geoms), 0], 0.4)
    assert np.allclose(m.body_mass[cell.ids.part_body], 5000.0 * 0.06 * 0.03 * 0.02)
    default = SimCell(Config(), get_part("rect"), 1)
    bin_floor = [g for g in default.bin_geoms if default.model.geom(g).name == "bin_floor_slab"]
    assert np.isclose(default.model.geom_friction[bin_floor[0], 0], 0.7)  # a lined bin (docs/regime.md)
