"""The robot for MuJoCo: the same model file, placed in the world and given its tool frames.

``robot_mjcf(cfg)`` reads ``binpick/assets/robot/hironx.xml`` (the file Pinocchio reads), puts the
base at ``cfg.robot.base_xyz/base_yaw``, and adds, from the config:

* site ``left_tcp``: the left hand's TCP (as :meth:`RobotModel.fk` ``("left", q)``);
* site ``right_camera``: the depth camera's optical frame, OpenCV axes (as :meth:`RobotModel.sensor_pose`);
* camera ``wrist_depth``: a MuJoCo camera at that frame (MuJoCo cameras look along their -z with
  y up, so its axes are the optical frame turned 180 deg about x), vertical FOV from the sensor config.

By default the robot's geoms do not collide in MuJoCo (contype/conaffinity 0): the planner's
collision checks are Pinocchio's; the simulated pick may keep driving the hand directly.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
from scipy.spatial.transform import Rotation

from binpick.config import Config
from binpick.errors import KinematicsError
from binpick.robot.model import FloatArray, RobotModel, model_path

_CV_TO_MJ_CAMERA = np.diag([1.0, -1.0, -1.0])


def _quat(R: FloatArray) -> str:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return f"{w:.12g} {x:.12g} {y:.12g} {z:.12g}"


def _vec(v: FloatArray) -> str:
    return " ".join(f"{float(x):.12g}" for x in v)


def robot_mjcf(cfg: Config, *, collide: bool = False) -> str:
    """The robot as a standalone MJCF string (see the module docstring). The built-in HiroNX only:
    the MuJoCo cell draws other robots from their description (:mod:`binpick.sim.arm`)."""
    if cfg.robot.model != "hironx":
        raise KinematicsError(f"robot_mjcf writes the HiroNX's model file; robot.model "
                              f"{cfg.robot.model!r} is drawn in the cell by binpick.sim.arm")
    try:
        tree = ET.parse(model_path())
    except (OSError, ET.ParseError) as exc:
        raise KinematicsError(f"cannot read robot model {model_path()}: {exc}") from None
    root = tree.getroot()
    base = root.find(".//body[@name='base']")
    if base is None:
        raise KinematicsError(f"robot model {model_path()} has no body 'base'")
    base.set("pos", _vec(np.array(cfg.robot.base_xyz)))
    base.set("euler", f"0 0 {cfg.robot.base_yaw:.12g}")
    if not collide:
        for geom in root.iter("geom"):
            geom.set("contype", "0")
            geom.set("conaffinity", "0")
    robot = RobotModel(cfg)
    for arm, body_name, name in (("left", "larm_link5", "left_tcp"), ("right", "rarm_link5", "right_camera")):
        body = root.find(f".//body[@name='{body_name}']")
        if body is None:
            raise KinematicsError(f"robot model {model_path()} has no body {body_name!r}")
        T = robot.chain(arm).T_tool  # tool frame in the last joint's (= this body's) frame
        ET.SubElement(body, "site", name=name, pos=_vec(T[:3, 3]), quat=_quat(T[:3, :3]), size="0.005")
        if arm == "right":
            ET.SubElement(body, "camera", name="wrist_depth", pos=_vec(T[:3, 3]),
                          quat=_quat(T[:3, :3] @ _CV_TO_MJ_CAMERA), fovy=f"{cfg.sensor.fov_y_deg:.12g}")
    key = root.find(".//key[@name='home']")
    if key is not None:
        q = robot.q_home
        key.set("qpos", _vec(q))
    return ET.tostring(root, encoding="unicode")
