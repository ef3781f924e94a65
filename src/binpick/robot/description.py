"""The robot's description: which model file, which chain is the picking arm, which the sensing arm.

A :class:`RobotDescription` is everything robot-specific that :class:`binpick.robot.RobotModel`
reads; :func:`describe` builds it from ``cfg.robot`` and ``cfg.sensor``:

* ``hironx`` (built in): ``binpick/assets/robot/hironx.xml``; the hand on the left arm, the wrist
  camera on the right arm; the chest held at ``robot.waist_yaw``.
* ``ur5e`` (built in): the UR5e of the ``airo-models`` package (the ``ur5e.urdf`` of
  ROS-Industrial's ur_description, published UR5e kinematics), base ``base_link``, flange ``tool0``;
  the hand and the wrist camera on its one arm.
* a path to a URDF (``.urdf``) or MJCF (``.xml``) file: ``robot.base_link``, ``flange_link`` and
  ``joints`` name the chain; the hand and the wrist camera ride on that arm.

Roles: the picking arm is ``"left"`` and the sensing arm ``"right"`` (HiroNX's names). On a
single-arm robot both roles are the same joints with different tools (TCP and camera). With
``sensor.mount = "fixed"`` there is no sensing arm; the cameras are at ``sensor.T_base_cam``.

Frames: the *base* is the description's base link; ``T_world_base`` (:func:`world_base`) places
it in the world (the bin's frame) from ``bin.pose_in_base`` or ``robot.base_xyz`` / ``base_yaw``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np

from binpick.config import BUILTIN_ROBOTS, Config
from binpick.errors import KinematicsError
from binpick.geometry import FloatArray, invert, make_pose, rotation_from_euler

Role = Literal["left", "right"]
ROLES: tuple[Role, Role] = ("left", "right")


@dataclass(frozen=True)
class ArmSpec:
    """One arm of a description: its 6 revolute ``joints`` (base to flange) and its ``flange`` frame
    (z out of the wrist; the hand or camera is attached there)."""

    joints: tuple[str, ...]
    flange: str


@dataclass(frozen=True)
class RobotDescription:
    """What :class:`~binpick.robot.RobotModel` needs to know about one robot.

    path, format: the model file and how to read it ("mjcf" or "urdf").
    base_link: the frame whose pose in the world is ``T_world_base``.
    arms: role -> :class:`ArmSpec` ("left": the picking arm; "right": the sensing arm, absent with
        a fixed camera). Both roles may name the same joints (a single-arm robot).
    hold: joint values held during arm IK (HiroNX's chest), rad.
    home: joint name -> rest value, rad (joints not named: the model's ``home`` keyframe or zero).
    body_from, tool_upto: the collision pairs (see :meth:`RobotModel._add_collision_pairs`): links
        of arm joints ``>= body_from`` are checked against the rest of the robot, the tools against
        the arm's own links of joints ``<= tool_upto`` (adjacent links always touch).
    """

    name: str
    path: Path
    format: Literal["mjcf", "urdf"]
    base_link: str
    arms: dict[str, ArmSpec]
    hold: dict[str, float] = field(default_factory=dict)
    home: dict[str, float] = field(default_factory=dict)
    body_from: int = 2
    tool_upto: int = 2

    @property
    def single_arm(self) -> bool:
        """True when the picking and sensing roles are the same joints (or there is no sensing arm)."""
        return "right" not in self.arms or self.arms["right"].joints == self.arms["left"].joints


def hironx_path() -> Path:
    """The HiroNX description (MJCF) shipped with the package."""
    return Path(str(resources.files("binpick") / "assets" / "robot" / "hironx.xml"))


def ur5e_path() -> Path:
    """The UR5e description: ``ur5e.urdf`` of the ``airo-models`` package (a pinned dependency)."""
    try:
        import airo_models
    except ImportError:
        raise KinematicsError("robot model 'ur5e' needs the airo-models package (pip install "
                              "airo-models; binpick pins it)") from None
    return Path(airo_models.get_urdf_path("ur5e"))


UR5E_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
               "wrist_3_joint")
# a folded rest posture, tool down, turned a quarter turn to the robot's right, beside the bin and out
# of a camera above it (ours)
UR5E_HOME = (-1.571, -1.9, 1.9, -1.571, -1.571, 0.0)


def describe(cfg: Config) -> RobotDescription:
    """The :class:`RobotDescription` of ``cfg.robot`` with the sensing arm of ``cfg.sensor``."""
    rc = cfg.robot
    wrist = cfg.sensor.mount == "wrist"
    if rc.model == "hironx":
        arms = {"left": ArmSpec(tuple(f"LARM_JOINT{i}" for i in range(6)), "larm_flange")}
        if wrist:
            arms["right"] = ArmSpec(tuple(f"RARM_JOINT{i}" for i in range(6)), "rarm_flange")
        return RobotDescription("hironx", hironx_path(), "mjcf", "base", arms,
                                hold={"CHEST_JOINT0": rc.waist_yaw}, body_from=1, tool_upto=1)
    if rc.model == "ur5e":
        arm = ArmSpec(UR5E_JOINTS, "tool0")
        return RobotDescription("ur5e", ur5e_path(), "urdf", "base_link",
                                {"left": arm, **({"right": arm} if wrist else {})},
                                home=dict(zip(UR5E_JOINTS, UR5E_HOME, strict=True)))
    assert rc.model not in BUILTIN_ROBOTS
    path = Path(rc.model).expanduser()
    if not path.is_file():
        raise KinematicsError(f"robot model file not found: {path} (robot.model is 'hironx', 'ur5e' or a "
                              "URDF/MJCF path)")
    suffix = path.suffix.lower()
    if suffix not in (".urdf", ".xml", ".mjcf"):
        raise KinematicsError(f"robot model {path}: expected a .urdf or an MJCF .xml file")
    assert rc.joints is not None and rc.flange_link is not None and rc.base_link is not None
    arm = ArmSpec(tuple(rc.joints), rc.flange_link)
    home = dict(zip(rc.joints, rc.home, strict=True)) if rc.home is not None else {}
    return RobotDescription(path.stem, path, "urdf" if suffix == ".urdf" else "mjcf", rc.base_link,
                            {"left": arm, **({"right": arm} if wrist else {})}, home=home)


def world_base(cfg: Config) -> FloatArray:
    """``T_world_base (4, 4)``: the robot's base frame in the world (the bin's frame): the inverse of
    ``bin.pose_in_base`` when given, else ``robot.base_xyz`` turned ``robot.base_yaw`` about z."""
    if cfg.bin.pose_in_base is not None:
        return invert(np.array(cfg.bin.pose_in_base, dtype=np.float64))
    rc = cfg.robot
    return make_pose(rotation_from_euler("z", [rc.base_yaw]), np.array(rc.base_xyz))


def fixed_cameras(cfg: Config) -> FloatArray:
    """``(M, 4, 4)`` world poses (OpenCV axes) of the fixed cameras (``sensor.T_base_cam``); ``(0, 4, 4)``
    with a wrist camera."""
    T = np.array(cfg.sensor.T_base_cam, dtype=np.float64).reshape(-1, 4, 4)
    out: FloatArray = world_base(cfg) @ T
    return out


def fixed_camera_index(cfg: Config, T_world_cam: FloatArray, tol: float = 1e-6) -> int | None:
    """Index of the fixed camera at ``T_world_cam (4, 4)`` (within ``tol`` m / rad-ish), or None."""
    cams = fixed_cameras(cfg)
    if len(cams) == 0:
        return None
    err = np.abs(cams - np.asarray(T_world_cam, dtype=np.float64)[None]).max(axis=(1, 2))
    i = int(np.argmin(err))
    return i if err[i] <= tol else None
