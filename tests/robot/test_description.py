"""Robot descriptions: the UR5e against its published DH table, URDFs of your own, refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from binpick.config import load_config
from binpick.errors import ConfigError, KinematicsError
from binpick.geometry import invert
from binpick.robot import RobotModel
from binpick.robot.description import describe, ur5e_path

# Universal Robots' published DH parameters of the UR5e (standard DH: Rz(theta) Tz(d) Tx(a) Rx(alpha))
UR5E_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
UR5E_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
UR5E_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)


def _dh(q: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    for th, d, a, al in zip(q, UR5E_D, UR5E_A, UR5E_ALPHA, strict=True):
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                          [0, sa, ca, d], [0, 0, 0, 1]])
    return T


@pytest.fixture(scope="module")
def ur5e() -> RobotModel:
    return RobotModel.from_config(load_config(**{"robot.model": "ur5e", "robot.ik_table_size": 5000}))


def test_ur5e_fk_matches_published_dh(ur5e: RobotModel) -> None:
    """tool0 in the UR controller's base frame ("base") = the DH chain, within 1e-6 m; the
    vectorised chain (TCP) agrees with Pinocchio's frames."""
    rng = np.random.default_rng(0)
    qs = np.vstack([np.zeros(6), [0.3, -1.2, 1.4, -0.5, 0.8, 2.0], rng.uniform(-np.pi, np.pi, (4, 6))])
    for q in qs:
        T = invert(ur5e.frame_pose("base", q)) @ ur5e.frame_pose("tool0", q)
        D = _dh(q)
        assert np.abs(T[:3, 3] - D[:3, 3]).max() < 1e-6
        assert np.abs(T[:3, :3] - D[:3, :3]).max() < 1e-6
        tcp = ur5e.frame_pose("tool0", q) @ ur5e.tool_in_flange("left")
        assert np.allclose(ur5e.fk("left", q), tcp, atol=1e-9)


def test_ur5e_single_arm_carries_hand_and_camera(ur5e: RobotModel) -> None:
    assert ur5e.arms == ("left", "right") and ur5e.description.single_arm and ur5e.nq == 6
    q = np.array([0.1, -1.5, 1.6, -1.6, -1.57, 0.3])
    cam = ur5e.frame_pose("tool0", q) @ ur5e.tool_in_flange("right")
    assert np.allclose(ur5e.sensor_pose(q), cam, atol=1e-9)
    # the other role's joints are these joints: q_other must not overwrite them
    assert ur5e.arm_in_collision("left", q[None], q_other=np.zeros(6))[0] == ur5e.in_collision(ur5e.full_q(q))


def test_ur5e_ik_reaches_the_bin_floor(ur5e: RobotModel) -> None:
    from binpick.robot.reach import floor_grasp_grid

    T = floor_grasp_grid(ur5e.cfg, nx=3, ny=3, n_yaw=2)
    ok, q = ur5e.grasp_solutions(T)
    assert ok.mean() > 0.8
    F = ur5e.fk("left", q[ok])  # the pose or its 180-deg turned twin: same position and approach
    assert np.abs(F[:, :3, 3] - T[ok, :3, 3]).max() < 1e-3
    assert np.abs(F[:, :3, 2] - T[ok, :3, 2]).max() < 1e-2


def test_urdf_path_model_and_missing_link(tmp_path: Path) -> None:
    """A URDF of your own works with its chain named; a name it lacks is refused clearly."""
    src = ur5e_path()
    base = {"robot.model": str(src), "robot.base_link": "base_link", "robot.flange_link": "tool0",
            "robot.joints": ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                             "wrist_2_joint", "wrist_3_joint"],
            "robot.home": [0.0, -1.9, 1.9, -1.571, -1.571, 0.0], "robot.base_xyz": (-0.55, 0.0, 0.0),
            "robot.ik_table_size": 500}
    r = RobotModel.from_config(load_config(**base))
    assert r.description.format == "urdf" and r.nq == 6
    for key, bad, what in (("robot.flange_link", "tool9", "tool9"), ("robot.base_link", "nosuch", "nosuch")):
        with pytest.raises(KinematicsError, match=f"no link or frame '{what}'"):
            RobotModel.from_config(load_config(**{**base, key: bad}))
    joints = list(base["robot.joints"])  # type: ignore[call-overload]
    joints[2] = "elbow"
    with pytest.raises(KinematicsError, match="no joint 'elbow'"):
        RobotModel.from_config(load_config(**{**base, "robot.joints": joints}))
    with pytest.raises(KinematicsError, match="not found"):
        describe(load_config(**{**base, "robot.model": str(tmp_path / "none.urdf")}))
    with pytest.raises(ConfigError, match="give base_link"):
        load_config(**{"robot.model": str(src)})
    with pytest.raises(ConfigError, match="built-in 'ur5e' names its own chain"):
        load_config(**{"robot.model": "ur5e", "robot.flange_link": "tool0"})


@pytest.mark.parametrize("key", ["robot.T_flange_hand", "sensor.T_flange_cam", "bin.pose_in_base"])
def test_non_rigid_transforms_are_refused(key: str) -> None:
    shear = [[1, 0.2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    with pytest.raises(ConfigError, match="not a rigid transform"):
        load_config(**{key: shear})
    with pytest.raises(ConfigError, match="last row"):
        load_config(**{key: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]})


def test_pose_in_base_places_the_robot() -> None:
    """bin.pose_in_base is the inverse of the base's pose in the world; it and base_xyz conflict."""
    a = RobotModel.from_config(load_config(**{"robot.base_xyz": (-0.4, 0.05, -0.9), "robot.base_yaw": 0.3,
                                              "robot.ik_table_size": 500}))
    b = RobotModel.from_config(load_config(**{"bin.pose_in_base": invert(a.T_world_base).tolist(),
                                              "robot.ik_table_size": 500}))
    q = np.array([0.1, -0.6, -1.2, 0.2, -0.4, 0.3])
    assert np.allclose(a.fk("left", q), b.fk("left", q), atol=1e-12)
    with pytest.raises(ConfigError, match="give only one"):
        load_config(**{"bin.pose_in_base": np.eye(4).tolist(), "robot.base_xyz": (0, 0, 0)})


def test_flange_hand_transform_moves_the_tcp() -> None:
    cfg = load_config(**{"robot.ik_table_size": 500})
    turned = load_config(**{"robot.ik_table_size": 500, "robot.T_flange_hand": [0, 0, 0.01, 0, 0, 1, 0]})
    a, b = RobotModel.from_config(cfg), RobotModel.from_config(turned)
    z = cfg.robot.hand_mount_length + cfg.hand.palm_size[2] + cfg.hand.finger_length
    T = b.tool_in_flange("left")
    assert np.allclose(T[:3, 3], [0, 0, 0.01 + z]) and np.allclose(T[:3, :3], np.diag([-1, -1, 1]))
    assert not np.allclose(a.tool_in_flange("left"), T)


def test_fixed_mount_has_no_sensing_arm() -> None:
    cfg = load_config(**{"sensor.mount": "fixed", "sensor.T_base_cam": [[0.35, 0, 1.5, 1, 0, 0, 0]],
                         "robot.ik_table_size": 500})
    r = RobotModel.from_config(cfg)
    assert r.arms == ("left",)
    with pytest.raises(KinematicsError, match="no sensing arm"):
        r.fk("right", np.zeros(6))


def test_an_mjcf_path_with_its_chain_named_is_the_same_robot() -> None:
    """robot.model as an MJCF path (here the HiroNX's own file, its left arm named): the same FK as
    the built-in description, the hand and wrist camera on that one arm."""
    from binpick.robot.description import hironx_path

    builtin = RobotModel.from_config(load_config(**{"robot.ik_table_size": 500}))
    own = RobotModel.from_config(load_config(**{
        "robot.model": str(hironx_path()), "robot.base_link": "base", "robot.flange_link": "larm_flange",
        "robot.joints": [f"LARM_JOINT{i}" for i in range(6)], "robot.ik_table_size": 500}))
    assert own.description.format == "mjcf" and own.description.single_arm
    q = np.array([0.1, -0.6, -1.2, 0.2, -0.4, 0.3])
    np.testing.assert_allclose(own.fk("left", q), builtin.fk("left", q), atol=1e-12)
    flange = own.fk("left", q) @ invert(own.tool_in_flange("left"))
    np.testing.assert_allclose(own.fk("right", q), flange @ own.tool_in_flange("right"), atol=1e-12)


def test_view_clearance_keeps_the_arm_out_of_the_wrist_cameras_view() -> None:
    """robot.view_clearance (the ur5e's 0.3 m): a sensor pose whose arm puts a link in the camera's
    field of view is refused and another roll or branch chosen; grasp checks ignore the view."""
    from pathlib import Path

    from binpick.config import replace
    from binpick.geometry import look_at

    cfg = load_config(Path(__file__).resolve().parents[2] / "configs" / "ur5e-wrist.toml")
    assert cfg.robot.view_clearance == 0.3
    seeing = RobotModel.from_config(cfg)
    blind = RobotModel.from_config(replace(cfg, **{"robot.view_clearance": 0.0}))
    T = look_at(np.array([-0.1, 0.0, 0.6]), np.zeros(3))
    q0 = blind.solve_sensor_pose(T)
    assert q0 is not None and seeing.arm_in_collision("right", q0[None])[0]  # a link in view
    assert not seeing.arm_in_collision("left", q0[None])[0] and not seeing.in_collision(seeing.full_q(q0))
    q = seeing.solve_sensor_pose(T)
    assert q is not None and not seeing.arm_in_collision("right", q[None])[0]
    assert np.linalg.norm(seeing.sensor_pose(q)[:3, 3] - T[:3, 3]) < 1e-3
