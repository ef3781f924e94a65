"""Grasps in the robot's base frame: what a controller is sent.

The planner works in the bin's frame (the world: centre of the inner floor, z up). A controller
wants the TCP pose in the robot's base frame and a joint solution. :func:`grasp_in_base` gives,
for one grasp (``T_world_tcp``, opening, approach distance), the grasp and pre-grasp (approach)
poses in the base frame as a 4x4 and as position + quaternion (xyzw), and the picking arm's
collision-free joints at both (the pre-grasp solved from the grasp's joints, so both lie on one
IK branch). A parallel two-finger hand turned 180 deg about its approach axis makes the same
grasp; when only the turned pose is feasible, that is the pose given (``turned_180``) so that the
joints reach exactly the stated pose (forward kinematics). :func:`grasp_from_base` goes back.
:func:`push_in_base` gives a push (``views.on_failure = "push"``) the same way: its start as a
grasp with the fingers closed, plus the stroke's direction and end pose in the base frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from binpick.errors import KinematicsError
from binpick.geometry import FloatArray, backed_off, make_pose, pose_xyz_quat, rigid_pose, rotation_from_euler
from binpick.robot.model import RobotModel

_FLIP = make_pose(rotation_from_euler("z", [np.pi]))


def _pose_json(T: FloatArray) -> dict[str, Any]:
    xyz, quat = pose_xyz_quat(T)
    return {"position": [round(v, 6) for v in xyz], "quat_xyzw": [round(v, 8) for v in quat],
            "matrix": np.round(T, 8).tolist()}


def grasp_in_base(robot: RobotModel, T_world_tcp: NDArray[np.floating], opening: float,
                  approach_distance: float) -> dict[str, Any]:
    """The grasp at ``T_world_tcp (4, 4)`` (bin frame) for a controller, in the base frame.

    Returns ``{"frame": base link name, "tcp": {position, quat_xyzw, matrix}, "pre_grasp": {...},
    "joint_names": [6], "joints": [6] rad or None, "joints_pre_grasp": [6] or None, "reachable",
    "turned_180"}``; poses are ``T_base_tcp``; ``joints`` None when the arm cannot reach it
    without collision (then the poses are those asked)."""
    T = rigid_pose(np.asarray(T_world_tcp, dtype=np.float64), "T_world_tcp")
    ok, q = robot.grasp_solutions(T[None], approach_distance=approach_distance, opening=opening)
    used, joints, joints_pre, turned = T, None, None, False
    if ok[0]:
        reached = robot.fk("left", q[0])
        turned = not np.allclose(reached[:3, :3], T[:3, :3], atol=1e-2)
        used = T @ _FLIP if turned else T
        qa, oka = robot.feasible_ik("left", backed_off(used, approach_distance)[None], opening=opening,
                                    q_seed=q[0])
        joints = [round(float(v), 8) for v in q[0]]
        joints_pre = [round(float(v), 8) for v in qa[0]] if oka[0] else None
    Tb = robot.T_base_world @ used
    return {"frame": robot.description.base_link, "tcp": _pose_json(Tb),
            "pre_grasp": _pose_json(backed_off(Tb, approach_distance)),
            "joint_names": list(robot.description.arms["left"].joints), "joints": joints,
            "joints_pre_grasp": joints_pre, "reachable": bool(ok[0]), "turned_180": bool(turned)}


def push_in_base(robot: RobotModel, T_world_tcp: NDArray[np.floating], direction: NDArray[np.floating],
                 distance: float, approach_distance: float) -> dict[str, Any]:
    """A push (:class:`binpick.types.PushCommand`: start ``T_world_tcp (4, 4)``, unit ``direction
    (3,)``, stroke ``distance`` m) for a controller, in the base frame: :func:`grasp_in_base` of the
    start with the fingers closed (``tcp``: the stroke's start, ``pre_grasp``: the pose the descent
    starts from, the joints at both), plus ``direction`` (base frame, unit) and ``end``, the TCP
    pose at the end of the stroke."""
    from binpick.hand import CLOSED_OPENING

    out = grasp_in_base(robot, T_world_tcp, CLOSED_OPENING, approach_distance)
    d = robot.T_base_world[:3, :3] @ np.asarray(direction, dtype=np.float64)
    end = np.asarray(out["tcp"]["matrix"], dtype=np.float64)
    end[:3, 3] += float(distance) * d
    return {**out, "direction": [round(float(v), 8) for v in d], "end": _pose_json(end)}


def grasp_from_base(robot: RobotModel, pose: Any) -> FloatArray:
    """``T_world_tcp (4, 4)`` (bin frame) of a TCP pose in the base frame: a 4x4, 7 numbers
    (xyz + quaternion xyzw) or a :func:`grasp_in_base` pose entry (its ``matrix``)."""
    if isinstance(pose, dict):
        if "matrix" not in pose:
            raise KinematicsError("a base-frame pose entry needs its 'matrix'")
        pose = pose["matrix"]
    try:
        T = rigid_pose(pose, "T_base_tcp")
    except ValueError as exc:
        raise KinematicsError(str(exc)) from None
    out: FloatArray = robot.T_world_base @ T
    return out
