"""Grasps executed as physics trials, judged by physics."""

from __future__ import annotations

import numpy as np
import pytest

from binpick.config import Config, replace
from binpick.errors import SimulationError
from binpick.parts import get_part
from binpick.sim.cell import build_cell
from binpick.sim.execute import execute
from binpick.sim.piles import build_scene
from binpick.types import GraspCommand

from .helpers import REST_HEIGHT, pose, top_down

SQUARE = {"hand.tip_chamfer_width": 0.0, "hand.tip_chamfer_height": 0.0}


@pytest.mark.parametrize("name", ["rect", "cyl"])
def test_isolated_part_gripped_at_its_centre_is_lifted(name):
    cfg = Config()
    part = get_part(name)
    wins = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        T = pose(*rng.uniform(-0.06, 0.06, 2), REST_HEIGHT[name], rng.uniform(0, 2 * np.pi))
        cell = build_cell(cfg, part, np.array([T]), settle=0.05)
        err = np.append(rng.normal(0.0, 0.002, 2), 0.0)  # 2 mm position error
        out = execute(cell, top_down(cell.truth_poses()[0], 0.05, err))
        assert out.valid and out.target == 0
        wins += out.success
        if out.success:
            assert out.lifted == (0,) and cell.present() == []
    assert wins >= 19


def test_finger_landing_on_a_neighbour_fails():
    cfg = Config()
    h = REST_HEIGHT["rect"]
    # neighbour 5 mm away: the +y finger (y in 25..33 mm) lands on its top face
    cell = build_cell(cfg, get_part("rect"), np.array([pose(0, 0, h), pose(0, 0.04, h)]), settle=0.05)
    out = execute(cell, top_down(cell.truth_poses()[0], 0.05))
    assert out.valid and out.target == 0
    assert not out.success
    assert 1 in out.touched
    assert "stalled" in out.reason and "part(s) 1" in out.reason
    assert cell.present() == [0, 1]


def test_edge_pinch_after_stall_is_not_a_success():
    """A finger stalls on a neighbour 14 mm away, but the closing fingers still pinch the target's
    top edge and lift it: only the depth criterion tells it apart from a grasp. Square fingertips:
    a chamfered tip rides past this edge (test_chamfered_fingertip_rides_past_a_neighbours_edge)."""
    cfg = replace(Config(), **SQUARE)
    h = REST_HEIGHT["rect"]
    poses = np.array([pose(0, 0, h), pose(0, 0.044, h)])
    honest = execute(build_cell(cfg, get_part("rect"), poses, settle=0.05), top_down(poses[0], 0.05))
    lax_cfg = replace(cfg, **{"hand.depth_tolerance": 0.05})
    lax = execute(build_cell(lax_cfg, get_part("rect"), poses, settle=0.05), top_down(poses[0], 0.05))
    assert lax.success and 0 in lax.lifted  # without the criterion: a false success
    assert not honest.success and 0 in honest.lifted
    assert honest.extras["depth_deficit"] > cfg.hand.depth_tolerance
    assert "stalled" in honest.reason


def test_chamfered_fingertip_rides_past_a_neighbours_edge():
    """The neighbour's edge at y = 29 mm lies under the +y finger (25..33 mm): a square tip lands
    on its top and stalls; the chamfered tip's flat (25..28 mm) misses it and its bevel slides
    down the edge, so the fingers reach the grasp depth and the pick succeeds."""
    h = REST_HEIGHT["rect"]
    poses = np.array([pose(0, 0, h), pose(0, 0.044, h)])
    outs = {}
    for name, cfg in (("square", replace(Config(), **SQUARE)), ("chamfer", Config())):
        cell = build_cell(cfg, get_part("rect"), poses, settle=0.05)
        outs[name] = execute(cell, top_down(cell.truth_poses()[0], 0.05), check_reach=False)
    tol = Config().hand.depth_tolerance
    assert not outs["square"].success and outs["square"].extras["depth_deficit"] > tol
    assert outs["chamfer"].success and outs["chamfer"].touched == (1,)
    assert outs["chamfer"].extras["depth_deficit"] < tol


def test_brushed_neighbour_is_traversed():
    cfg = replace(Config(), **SQUARE)
    h = REST_HEIGHT["rect"]
    # neighbour edge at y = 33 mm: exactly where the square finger's outer face passes
    cell = build_cell(cfg, get_part("rect"), np.array([pose(0, 0, h), pose(0, 0.048, h)]), settle=0.05)
    out = execute(cell, top_down(cell.truth_poses()[0], 0.05))
    assert out.success and out.touched == (1,)
    assert out.extras["depth_deficit"] < cfg.hand.depth_tolerance


def test_cylinder_neighbour_is_pushed_aside():
    cfg = Config()
    h = REST_HEIGHT["cyl"]
    # the finger's outer face overlaps the neighbour cylinder by 4 mm: it rolls away
    cell = build_cell(cfg, get_part("cyl"), np.array([pose(0, 0, h), pose(0, 0.044, h)]), settle=0.05)
    out = execute(cell, top_down(cell.truth_poses()[0], 0.05))
    assert out.success and 1 in out.touched
    assert out.neighbour_displacement > 0.004
    assert out.lifted == (0,)


def test_success_removes_the_part_and_a_second_pick_works():
    cfg = Config()
    cell = build_scene(cfg, get_part("cyl"), np.random.default_rng(2), layout="flat", count=2)
    first = cell.truth_poses()[0]
    out1 = execute(cell, top_down(first, 0.05))
    assert out1.success and out1.target == 0
    assert cell.present() == [1]
    out2 = execute(cell, top_down(cell.truth_poses()[1], 0.05))
    assert out2.success and out2.target == 1
    assert cell.present() == []
    out3 = execute(cell, top_down(first, 0.05))
    assert not out3.success and "empty" in out3.reason


def test_same_scene_same_grasp_same_outcome():
    cfg = Config()
    outs, poses = [], []
    for _ in range(2):
        cell = build_scene(cfg, get_part("rect"), np.random.default_rng(4), count=4)
        T = cell.truth_poses()[1]
        o = execute(cell, top_down(T, 0.05, np.array([0.0, 0.012, 0.0])))
        outs.append((o.success, o.target, o.touched, o.lifted, o.neighbour_displacement, o.reason))
        poses.append(cell.truth_poses())
    assert outs[0] == outs[1]
    assert np.array_equal(poses[0], poses[1])


def test_absurd_velocity_is_an_invalid_trial():
    cfg = Config()
    cell = build_cell(cfg, get_part("rect"), np.array([pose(0, 0, 0.01), pose(0.08, 0, 0.01)]))
    before = cell.truth_poses()
    cell.data.qvel[cell.ids.part_dof[1]:cell.ids.part_dof[1] + 3] = [0.0, 0.0, 300.0]
    out = execute(cell, top_down(before[0], 0.05))
    assert not out.valid and not out.success
    assert "blow-up" in out.reason
    assert cell.present() == [0, 1]  # nothing removed
    assert np.allclose(cell.truth_poses(), before)  # state restored


def test_nan_state_is_an_invalid_trial(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = Config()
    cell = build_cell(cfg, get_part("cyl"), np.array([pose(0, 0, 0.015)]))
    cell.data.qvel[cell.ids.part_dof[0]] = np.nan
    out = execute(cell, top_down(cell.truth_poses()[0], 0.05))
    assert not out.valid and not out.success and "blow-up" in out.reason
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()  # MuJoCo's warning was captured, not logged


def test_opening_is_clamped_to_the_stroke_and_bad_grasps_refused():
    cfg = Config()
    cell = build_cell(cfg, get_part("rect"), np.array([pose(0, 0, 0.01)]))
    out = execute(cell, top_down(cell.truth_poses()[0], 0.5))
    assert out.extras["opening_clamped"] == 1.0 and out.success
    cell = build_cell(cfg, get_part("rect"), np.array([pose(0, 0, 0.01)]))
    with pytest.raises(SimulationError, match="opening"):
        execute(cell, top_down(cell.truth_poses()[0], -0.01))
    bad = np.eye(4)
    bad[:3, :3] *= 2.0
    with pytest.raises(SimulationError, match="rotation"):
        execute(cell, GraspCommand(bad, 0.05))
    with pytest.raises(SimulationError, match="finite"):
        execute(cell, GraspCommand(np.full((4, 4), np.nan), 0.05))


def test_grasp_beside_the_part_closes_on_nothing():
    cfg = Config()
    cell = build_cell(cfg, get_part("rect"), np.array([pose(0, 0, 0.01)]))
    out = execute(cell, top_down(cell.truth_poses()[0], 0.02, np.array([0.09, 0.0, 0.0])))
    assert not out.success and out.valid and out.lifted == ()


def test_tilted_grasp_lifts_a_cylinder():
    from scipy.spatial.transform import Rotation

    cfg = Config()
    cell = build_cell(cfg, get_part("cyl"), np.array([pose(0, 0, 0.015)]))
    g = top_down(cell.truth_poses()[0], 0.05)
    T = g.T_world_tcp.copy()
    # tilt the approach by 30 degrees about the cylinder's axis (world x): fingers still straddle it
    T[:3, :3] = Rotation.from_euler("x", 0.5).as_matrix() @ T[:3, :3]
    out = execute(cell, GraspCommand(T, 0.05), check_reach=False)  # hand physics only
    assert out.success, out.reason


def test_approach_pose_inside_a_part_fails_without_physics():
    cfg = Config()
    cell = build_cell(cfg, get_part("rect"), np.array([pose(0, 0, 0.01), pose(0.1, 0, 0.01)]))
    g = top_down(cell.truth_poses()[0], 0.05)
    T = g.T_world_tcp.copy()
    T[:3, 3] = cell.truth_poses()[1][:3, 3]  # fingertips start inside part 1
    out = execute(cell, GraspCommand(T, 0.01, approach_distance=0.0))
    assert out.valid and not out.success and "collides with part 1" in out.reason


def _push_cmd(T_part, u, distance, height, back):
    """A push along ``u`` starting ``back`` m behind the part's centre, fingertips at ``height``."""
    from binpick.grasping.push import push_pose
    from binpick.types import PushCommand

    u = np.asarray(u, dtype=np.float64)
    start = T_part[:3, 3] - back * u
    start[2] = height
    return PushCommand(push_pose(start, u), u, distance)


@pytest.mark.parametrize(("angle", "half"), [(np.pi / 2, 0.030), (np.pi, 0.015)])
def test_a_push_moves_a_lone_block_along_its_direction(angle, half):
    """A rect alone in the bin (its 60 mm along y), pushed 40 mm from 6 mm beside it, along its length
    and across it: physics slides it about 33 mm along the push (the first 6 mm close the gap),
    hardly sideways, and it stays flat."""
    from binpick.sim.execute import push

    cfg = Config()
    h = REST_HEIGHT["rect"]
    cell = build_cell(cfg, get_part("rect"), np.array([pose(0, 0, h, yaw=np.pi / 2)]), settle=0.05)
    before = cell.truth_poses()[0]
    u = np.array([np.cos(angle), np.sin(angle), 0.0])
    back = half + cfg.hand.finger_thickness + 0.006  # half: the block's half-extent along u
    out = push(cell, _push_cmd(before, u, 0.04, 0.008, back))
    assert out.valid and out.target == 0, out.reason
    d = cell.truth_poses()[0][:3, 3] - before[:3, 3]
    assert 0.025 < float(d @ u) < 0.04
    assert np.linalg.norm(d - (d @ u) * u) < 0.005
    assert out.extras["truth_target_along"] == pytest.approx(float(d @ u))
    assert out.extras["stroke"] == pytest.approx(0.04, abs=0.002) and out.extras["depth_deficit"] < 0.001
    assert cell.truth_poses()[0][2, 2] > 0.99 and cell.present() == [0]  # flat, still in the bin
    assert cell.tcp_pose()[2, 3] > 1.0  # the hand is parked out of view


def test_a_push_descending_onto_a_part_stops_on_it():
    """The force-limited descent lands on a part under the start (a compliant arm): the outcome
    says how far above the start it stopped, and nothing blows up."""
    from binpick.sim.execute import push

    cfg = Config()
    h = REST_HEIGHT["rect"]
    cell = build_cell(cfg, get_part("rect"), np.array([pose(0, 0, h)]), settle=0.05)
    T = cell.truth_poses()[0]
    out = push(cell, _push_cmd(T, [0.0, 1.0, 0.0], 0.02, 0.008, 0.0), check_reach=False)
    assert out.valid and out.extras["depth_deficit"] > 0.008  # stopped on the part's top (20 mm)
    assert "stopped on something" in out.reason


def test_bad_pushes_are_refused():
    from binpick.sim.execute import check_push
    from binpick.types import PushCommand

    T = top_down(pose(0, 0, 0.01)).T_world_tcp
    with pytest.raises(SimulationError, match="direction"):
        check_push(PushCommand(T, np.array([0.0, 0.0, 1.0]), 0.04))
    with pytest.raises(SimulationError, match="direction"):
        check_push(PushCommand(T, np.array([2.0, 0.0, 0.0]), 0.04))
    with pytest.raises(SimulationError, match="distance"):
        check_push(PushCommand(T, np.array([1.0, 0.0, 0.0]), -0.01))


def test_a_drag_takes_a_block_off_a_wall():
    """A rect 2 mm from the +y wall: the closed fingertips pressed 5 mm into its top (the force-limited
    descent stops on it) and moved 40 mm away from the wall carry it by friction."""
    from binpick.sim.execute import push

    cfg = Config()
    h = REST_HEIGHT["rect"]
    y = cfg.bin.inner_size[1] / 2 - 0.015 - 0.002
    cell = build_cell(cfg, get_part("rect"), np.array([pose(0, y, h)]), settle=0.05)
    out = push(cell, _push_cmd(cell.truth_poses()[0], [0.0, -1.0, 0.0], 0.04, 2 * h - 0.005, 0.0))
    assert out.valid and out.extras["depth_deficit"] > 0.003  # it stopped on the part's top
    moved = y - cell.truth_poses()[0][1, 3]
    assert 0.025 < moved < 0.045 and cell.truth_poses()[0][2, 2] > 0.99
