"""Collision classification, grasp feasibility, sensor pose, and the default cell's reachability."""

from __future__ import annotations

import json

import numpy as np

from binpick.config import load_config
from binpick.geometry import look_at, make_pose, rotation_angle, rotation_from_euler
from binpick.robot import RobotModel
from binpick.robot.reach import check_cell, default_sensor_poses, floor_grasp_grid, grasp_pose


def test_home_posture_is_collision_free(robot: RobotModel):
    assert not robot.in_collision(robot.q_home)
    assert robot.collisions(robot.q_home) == []


def test_hand_inside_a_bin_wall_collides(robot: RobotModel):
    ly = robot.cfg.bin.inner_size[1]
    T = grasp_pose((0.0, ly / 2 + 0.005, 0.05), yaw=0.0)  # palm across the +y wall
    q, ok = robot.ik_batch("left", T[None])
    assert ok[0]
    qf = robot.full_q(left=q[0])
    assert robot.in_collision(qf)
    assert any("bin_wall_yp" in pair for pair in robot.collisions(qf))
    assert not robot.grasp_feasible(T[None], symmetric=True)[0]


def test_hand_below_the_table_collides(robot: RobotModel):
    T_ok = grasp_pose((0.0, 0.30, 0.02), yaw=0.0)  # beside the bin, 2 cm above the table
    T_bad = grasp_pose((0.0, 0.30, -0.03), yaw=0.0)  # fingertips 2 cm into the table
    q, ok = robot.ik_batch("left", np.stack([T_ok, T_bad]))
    assert ok.all()
    assert not robot.in_collision(robot.full_q(left=q[0]))
    assert any("table" in p for p in robot.collisions(robot.full_q(left=q[1])))


def test_arm_through_the_torso_collides(robot: RobotModel):
    q = np.array([0.476, 0.746, -2.578, 2.102, -0.413, -0.993])
    pairs = robot.collisions(robot.full_q(left=q))
    assert pairs and all("torso" in p for p in pairs)


def test_arms_colliding_with_each_other(robot: RobotModel):
    q = np.array([-1.276, -0.412, -0.728, 1.916, 0.309, -2.102])
    assert ("hand_palm", "rarm_fore") in robot.collisions(robot.full_q(left=q))
    # the same left arm is free once the right arm is out of the way
    q_right_up = np.array([0.0, -2.2, -0.4, 0.0, 0.0, 0.0])
    assert not robot.in_collision(robot.full_q(left=q, right=q_right_up))
    assert not robot.arm_in_collision("left", q, q_other=q_right_up)[0]


def test_margin_is_applied():
    cfg0 = load_config(**{"robot.collision_margin": 0.0})
    cfg1 = load_config(**{"robot.collision_margin": 0.02})
    r0, r1 = RobotModel.from_config(cfg0), RobotModel.from_config(cfg1)
    T = grasp_pose((0.0, 0.0, 0.010), yaw=0.0)  # fingertips 1 cm above the bin floor
    q, ok = r0.ik_batch("left", T[None])
    assert ok[0]
    assert not r0.in_collision(r0.full_q(left=q[0]))
    assert r1.in_collision(r1.full_q(left=q[0]))


def test_topdown_grid_over_the_floor_is_feasible(robot: RobotModel):
    T = floor_grasp_grid(robot.cfg, height=0.005, nx=5, ny=4, n_yaw=4)
    ok, q = robot.grasp_solutions(T)
    assert ok.all(), f"{(~ok).sum()} of {len(ok)} top-down grasps infeasible"
    flip = make_pose(rotation_from_euler("z", [np.pi]))
    for t, qi in zip(T, q, strict=True):  # the solution reaches the pose or its 180-deg twin
        Tr = robot.fk("left", qi)
        assert np.linalg.norm(Tr[:3, 3] - t[:3, 3]) < 1e-3
        ang = min(rotation_angle(Tr[:3, :3].T @ t[:3, :3]), rotation_angle(Tr[:3, :3].T @ (t @ flip)[:3, :3]))
        assert ang < np.radians(0.5)
        assert not robot.in_collision(robot.full_q(left=qi))


def test_tilted_grasps_at_the_bin_centre_are_feasible(robot: RobotModel):
    T = floor_grasp_grid(robot.cfg, height=0.03, nx=3, ny=3, n_yaw=4, tilt_deg=30.0, margin=0.11)
    assert robot.grasp_feasible(T).mean() >= 0.9


def test_default_sensor_poses_are_reachable(robot: RobotModel):
    for T in default_sensor_poses(robot.cfg):
        q = robot.solve_sensor_pose(T)
        assert q is not None
        Tc = robot.sensor_pose(q)
        np.testing.assert_allclose(Tc[:3, 3], T[:3, 3], atol=1e-3)
        assert np.degrees(np.arccos(np.clip(Tc[:3, 2] @ T[:3, 2], -1, 1))) < 0.5  # same optical axis
        assert not robot.in_collision(robot.full_q(right=q))
        d = np.linalg.norm(Tc[:3, 3] - np.array(robot.cfg.sensor.default_target))
        assert 0.45 <= d <= 0.65


def test_sensor_pose_uses_opencv_axes_of_the_mount(robot: RobotModel):
    q = robot.q_home[robot.arm_index["right"]]
    fl = robot.frame_pose("rarm_flange", robot.q_home)
    Tc = robot.sensor_pose(q)
    # default mount: same axes as the flange (looking along the wrist roll axis), offset in flange y
    np.testing.assert_allclose(Tc[:3, :3], fl[:3, :3], atol=1e-12)
    mount = make_pose(t=np.array(robot.cfg.robot.sensor_mount_xyz))
    np.testing.assert_allclose(np.linalg.inv(fl) @ Tc, mount, atol=1e-12)


def test_unreachable_sensor_pose_returns_none(robot: RobotModel):
    assert robot.solve_sensor_pose(look_at(np.array([1.5, 0.0, 0.6]), np.zeros(3))) is None
    # looking up from under the bin floor: inside the table
    assert robot.solve_sensor_pose(look_at(np.array([0.0, 0.0, -0.3]), np.array([0.0, 0.0, 0.5]))) is None


def test_check_cell_summary(robot: RobotModel):
    out = check_cell(robot)
    assert out["grasps_topdown_feasible"] == 1.0
    assert out["sensor_default_reachable"]


def test_deep_bin_needs_the_presets_robot_placement():
    from binpick.config import load_config
    from binpick.robot.reach import floor_reach_map

    deep = load_config(**{"bin.preset": "deep"})
    _, _, ok = floor_reach_map(RobotModel.from_config(deep), step=0.02)
    assert ok.mean() > 0.45  # 55 % at 1 cm: every cell where the hand fits between the walls
    assert not ok[0].any() and not ok[-1].any()  # the palm never reaches the floor beside a short wall
    tray_placed = load_config(**{"bin.preset": "deep", "robot.base_xyz": (-0.35, 0.0, -0.92),
                                 "robot.hand_mount_length": 0.05})
    _, _, low = floor_reach_map(RobotModel.from_config(tray_placed), step=0.02)
    assert low.mean() < 0.1  # the tray's placement: the left forearm hits the robot-side wall


def test_cli_robot_check(run_cli):
    res = run_cli("robot", "check", "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["sensor_default_reachable"] and out["grasps_topdown_feasible"] == 1.0
    assert out["floor_topdown_reachable"] > 0.9 and out["view_candidates"] == 6
    bad = run_cli("robot", "check", "--config", "does-not-exist.toml")
    assert bad.returncode == 2 and "not found" in bad.stderr


def test_approach_pose_is_checked_when_asked(robot: RobotModel):
    # a tilted grasp whose approach pose 0.4 m back along -z is infeasible, 0.10 m back is fine
    far = np.array([0.07, 0.0, 0.005])
    T = grasp_pose(far, yaw=0.0, tilt=np.radians(30), tilt_dir=0.0)
    T[2, 3] = 0.03
    assert robot.grasp_feasible(T[None])[0]
    assert not robot.grasp_feasible(T[None], approach_distance=0.4)[0]
    assert robot.grasp_feasible(T[None], approach_distance=robot.cfg.hand.approach_distance)[0]


def test_steep_views_over_the_bin_are_reachable(robot: RobotModel):
    """Views within 15 deg of vertical: all at 0.55 m; at 0.65 m all but the far side's (beyond reach)."""
    from binpick.robot.reach import hemisphere_sensor_poses

    cfg = load_config(**{"views.distances": (0.55, 0.65)})
    H = hemisphere_sensor_poses(cfg, elevations_deg=(75.0, 90.0)).reshape(2, 9, 4, 4)
    near = [robot.solve_sensor_pose(T) is not None for T in H[0]]
    far = [robot.solve_sensor_pose(T) is not None for T in H[1]]
    assert all(near)
    assert far[-1] and sum(far) >= 7  # the vertical view, and all but those from beyond the bin


def test_hand_prefilter_only_flags_true_collisions(robot: RobotModel):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(5)
    n = 300
    R = Rotation.random(n, random_state=5).as_matrix()
    p = rng.uniform([-0.16, -0.13, -0.01], [0.16, 0.13, 0.08], size=(n, 3))
    T = np.stack([make_pose(R[i], p[i]) for i in range(n)])
    hit = robot.hand_hits_bin(T)
    assert 0.2 < hit.mean() < 0.95
    q, ok = robot.ik_batch("left", T)
    sure = np.flatnonzero(hit & ok)
    assert sure.size >= 10
    assert all(robot.in_collision(robot.full_q(left=q[i])) for i in sure)
    down = grasp_pose((0.0, 0.0, -0.002), yaw=0.3)  # fingertips 2 mm into the floor
    assert robot.hand_hits_bin(down[None])[0]
    assert not robot.hand_hits_bin(grasp_pose((0.0, 0.0, 0.005), yaw=0.3)[None])[0]


def test_collision_model_carries_the_chamfered_fingertips(robot: RobotModel):
    from binpick.config import replace
    from binpick.hand import LEFT_TIP, hand_boxes

    h = robot.cfg.hand
    _, half = hand_boxes(h, h.stroke)
    assert {"hand_finger_a_tip", "hand_finger_b_tip"} <= set(robot._boxes)
    assert np.allclose(robot._boxes["hand_finger_a_tip"][1], 2 * half[0, LEFT_TIP])  # 20 x 5.5 x 5 mm
    assert np.isclose(robot._boxes["hand_finger_a"][1][2], h.finger_length - h.tip_chamfer_height / 2)
    square = RobotModel.from_config(replace(robot.cfg, **{"hand.tip_chamfer_width": 0.0,
                                                          "hand.tip_chamfer_height": 0.0}))
    assert "hand_finger_a_tip" not in square._boxes
    assert np.isclose(square._boxes["hand_finger_a"][1][2], h.finger_length)


def test_feasibility_checks_the_fingers_at_the_preshape_opening(robot: RobotModel):
    # Closing across the +y wall, 76 mm from it: fully open (80 mm) the outer finger reaches into
    # the wall; at a 40 mm preshape, the hand's opening as it approaches, it is 16 mm clear.
    ly = robot.cfg.bin.inner_size[1]
    T = grasp_pose((0.0, ly / 2 - 0.044, 0.012), yaw=np.pi / 2)[None]
    assert abs(T[0, 1, 1]) > 0.99  # closing along y, towards the wall
    assert robot.hand_hits_bin(T)[0] and not robot.hand_hits_bin(T, 0.04)[0]
    assert not robot.grasp_feasible(T)[0]
    assert robot.grasp_feasible(T, opening=np.array([0.04]))[0]
    # the full check (arm IK + every collision pair) moves the finger boxes too, and back after
    q, ok = robot.ik_batch("left", T)
    assert ok[0]
    assert robot.arm_in_collision("left", q)[0] and not robot.arm_in_collision("left", q, opening=0.04)[0]
    assert robot.in_collision(robot.full_q(left=q[0]))
    # an opening wider than the stroke is the stroke (the hand opens as far as it can)
    assert not robot.grasp_feasible(T, opening=0.2)[0]


def test_a_bad_opening_is_refused(robot: RobotModel):
    import pytest

    from binpick.errors import KinematicsError

    T = grasp_pose((0.0, 0.0, 0.02), yaw=0.0)[None]
    for bad in (np.nan, -0.01, np.array([0.04, 0.04])):
        with pytest.raises(KinematicsError, match="opening"):
            robot.grasp_feasible(T, opening=bad)


def test_robot_check_of_the_ur5e_cells(run_cli):
    """binpick robot check for the configured robot and mounting: the UR5e's floor reach and its
    wrist camera's view candidates by side of the bin, or the fixed camera's floor coverage."""
    from pathlib import Path

    configs = Path(__file__).resolve().parents[2] / "configs"
    res = run_cli("robot", "check", "--config", str(configs / "ur5e-fixed.toml"), "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["robot"] == "ur5e" and out["mount"] == "fixed" and out["fixed_cameras"] == 1
    assert out["fixed_floor_coverage_any"] == 1.0 and out["floor_topdown_reachable"] > 0.9
    assert out["bin_pose_in_base"]["xyz"] == [0.55, 0.0, 0.0]
    assert "sensor_poses" not in out and out["view_candidates_sides"]["top"] == 1
    res = run_cli("robot", "check", "--config", str(configs / "ur5e-wrist.toml"), "--json")
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["mount"] == "wrist" and out["view_candidates"] >= 6
    assert out["view_candidates_sides"]["top"] >= 1 and out["view_candidates_sides"]["-x"] >= 1
