"""The cell uses the robot: the sensor pose comes from the right arm, reach from the left arm's IK."""

from pathlib import Path

import numpy as np
import pytest

from binpick.config import Config
from binpick.geometry import look_at, make_pose
from binpick.parts import get_part
from binpick.sim.cell import build_cell
from binpick.sim.execute import execute
from binpick.sim.sensor import default_sensor_pose
from binpick.types import GraspCommand


def _cell():
    cfg = Config()
    part = get_part("rect")
    return build_cell(cfg, part, make_pose(t=[0.0, 0.0, 0.01])[None])


def test_sensor_pose_comes_from_the_right_arm():
    cell = _cell()
    T_want = default_sensor_pose(cell.cfg)
    T = cell.move_sensor(T_want)
    assert T is not None and cell.q_right is not None
    np.testing.assert_allclose(T, cell.robot.sensor_pose(cell.q_right), atol=1e-12)
    # the same viewpoint and optical axis (the image may be rolled about it)
    assert np.linalg.norm(T[:3, 3] - T_want[:3, 3]) < 1e-3
    assert np.dot(T[:3, 2], T_want[:3, 2]) > np.cos(np.radians(0.5))


def test_unreachable_sensor_pose_is_none():
    cell = _cell()
    assert cell.move_sensor(look_at([2.5, 0.0, 1.0], [0.0, 0.0, 0.0])) is None


def test_unreachable_grasp_is_not_attempted():
    cell = _cell()
    R_down = np.diag([1.0, -1.0, -1.0])  # tool z pointing down
    far = GraspCommand(make_pose(R_down, [1.5, 0.0, 0.01]), opening=0.04)
    out = execute(cell, far)
    assert not out.valid and not out.success and "reachable" in out.reason
    # the same grasp over the part is reachable and executed by physics
    near = GraspCommand(make_pose(R_down @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]).T,
                                  [0.0, 0.0, 0.005]), opening=0.045)
    res = execute(cell, near)
    assert res.valid and res.reason != "" and "reachable" not in res.reason


def _ur5e(**overrides):
    from binpick.config import load_config

    return load_config(Path(__file__).resolve().parents[2] / "configs" / overrides.pop("config"), **overrides)


def test_fixed_camera_moves_nothing_and_only_its_pose_is_reached():
    from binpick.robot.description import fixed_cameras

    cfg = _ur5e(config="ur5e-fixed.toml")
    cell = build_cell(cfg, get_part("rect"), make_pose(t=[0.0, 0.0, 0.01])[None])
    T = fixed_cameras(cfg)[0]
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, 0.6], atol=1e-9)  # 0.6 m above the floor centre
    np.testing.assert_allclose(cell.move_sensor(T), T)
    np.testing.assert_allclose(default_sensor_pose(cfg), T)  # the default view is the first camera
    assert cell.move_sensor(look_at([-0.1, 0.0, 0.6], [0.0, 0.0, 0.0])) is None and cell.q_right is None


def test_the_ur5e_wrist_camera_carries_the_hand():
    cfg = _ur5e(config="ur5e-wrist.toml")
    cell = build_cell(cfg, get_part("rect"), make_pose(t=[0.0, 0.0, 0.01])[None])
    T = cell.move_sensor(look_at([0.0, 0.0, 0.45], [0.0, 0.0, 0.0]))
    assert T is not None and cell.q_right is not None
    np.testing.assert_allclose(cell.tcp_pose(), cell.robot.fk("left", cell.q_right), atol=1e-6)
    # the camera sees the bin from above: the hand rides beside it, out of its way
    assert T[2, 3] > cell.tcp_pose()[2, 3] - 0.2


@pytest.mark.parametrize("config", ["ur5e-wrist.toml", "ur5e-fixed.toml"])
def test_a_ur5e_cell_clears_a_small_bin(config):
    """End to end, the same Picker: the UR5e's kinematics judge reach, physics every pick."""
    from binpick.experiments.demo import clear_bin

    cfg = _ur5e(config=config, **{"scene.count": 3, "seed": 1})
    run = clear_bin(cfg, "rect", None, keep_rounds=False)
    assert run.left == 0, run.stop
    assert all(r.outcome.valid for r in run.records if r.outcome is not None)


def test_the_ur5e_is_drawn_in_the_cell_where_its_kinematics_put_it():
    """The UR5e's links are bodies of the cell (no contacts) posed by the description's FK: at rest
    after parking, at the sensing pose after move_sensor (its last link carries the flange)."""
    import mujoco

    cfg = _ur5e(config="ur5e-wrist.toml")
    cell = build_cell(cfg, get_part("rect"), make_pose(t=[0.0, 0.0, 0.01])[None])
    m, d = cell.model, cell.data
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(m.nbody)]
    arm = [b for b, n in enumerate(names) if n.startswith("arm_")]
    assert len(arm) >= 7 and not np.any(m.geom_contype[np.isin(m.geom_bodyid, arm)])
    robot = cell.robot
    i = next(k for k, o in enumerate(robot.geom_model.geometryObjects) if o.name == "wrist_3_link_0")
    body = cell._arm_bodies[f"arm_{i}"]
    placement = robot.geom_model.geometryObjects[i].placement.homogeneous

    def wrist3(q):
        return (robot.frame_pose("wrist_3_joint", q) @ placement)[:3, 3]

    T = cell.move_sensor(look_at([0.0, 0.0, 0.45], [0.0, 0.0, 0.0]))
    assert T is not None
    np.testing.assert_allclose(d.xpos[body], wrist3(robot.full_q(right=cell.q_right)), atol=1e-6)
    cell.park_hand()
    np.testing.assert_allclose(d.xpos[body], wrist3(robot.q_home), atol=1e-6)
    assert np.linalg.norm(wrist3(robot.q_home)[:2]) > 0.3  # at rest beside the bin, out of the cameras' way


def test_the_drawn_ur5e_carries_the_hand_through_a_pick(monkeypatch):
    """During a pick the drawn arm is posed where its kinematics hold the hand: at the approach,
    the grasp and the lift (then at rest)."""
    from binpick.sim.cell import SimCell

    cfg = _ur5e(config="ur5e-fixed.toml")
    cell = build_cell(cfg, get_part("rect"), make_pose(t=[0.0, 0.0, 0.01])[None])
    drawn: list[np.ndarray] = []
    pose_arm = SimCell.pose_arm
    monkeypatch.setattr(cell, "pose_arm", lambda q=None: (drawn.append(q), pose_arm(cell, q)))
    R_down = np.diag([1.0, -1.0, -1.0])
    grasp = GraspCommand(make_pose(R_down @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]).T,
                                   [0.0, 0.0, 0.005]), opening=0.045)
    out = execute(cell, grasp)
    assert out.valid
    robot = cell.robot
    carried = [robot.fk("left", q[robot.arm_index["left"]]) for q in drawn if q is not None]
    T_lift = grasp.T_world_tcp.copy()
    T_lift[2, 3] += cfg.hand.lift_height
    assert len(carried) == 3 and drawn[-1] is None  # approach, grasp, lift; then parked at rest
    for T, want in zip(carried, (grasp.T_world_approach, grasp.T_world_tcp, T_lift), strict=True):
        np.testing.assert_allclose(T[:3, 3], want[:3, 3], atol=1e-3)
