"""Reachability of the cell: grids of grasps over the bin floor and the default sensor poses.

Used by the tests, by ``binpick robot check`` and to choose the default robot placement.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from binpick.config import Config
from binpick.geometry import look_at, make_pose, pose_xyz_quat, rotation_from_euler
from binpick.robot.model import FloatArray, RobotModel
from binpick.views import sensor_candidates


def grasp_pose(xyz: tuple[float, float, float] | FloatArray, yaw: float, tilt: float = 0.0,
               tilt_dir: float = 0.0) -> FloatArray:
    """TCP pose ``(4, 4)``: approach straight down (z = -z_world), closing axis at ``yaw`` (rad)
    about the world z, then the approach axis tilted by ``tilt`` (rad) towards azimuth ``tilt_dir``."""
    R_down = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # x=y_w, y=x_w, z=-z_w
    R = rotation_from_euler("z", [yaw]) @ R_down
    if tilt:
        axis = np.array([-np.sin(tilt_dir), np.cos(tilt_dir), 0.0])  # tilt the approach towards tilt_dir
        from scipy.spatial.transform import Rotation

        R = Rotation.from_rotvec(-tilt * axis).as_matrix() @ R
    return make_pose(R, np.asarray(xyz, dtype=np.float64))


def floor_grasp_grid(cfg: Config, *, height: float = 0.005, nx: int = 5, ny: int = 4, n_yaw: int = 4,
                     tilt_deg: float = 0.0, margin: float | None = None) -> FloatArray:
    """``(N, 4, 4)`` TCP poses over the bin floor, fingertips ``height`` (m) above it.

    Positions form an ``nx x ny`` grid over the floor inset by ``margin`` (default: the half
    diagonal of the palm or the open fingers, whichever is larger, plus 1 cm, so that the hand
    fits between the walls at every yaw); yaws are ``n_yaw`` angles in [0, pi); with
    ``tilt_deg`` each pose is also tilted towards the 4 horizontal directions.
    """
    lx, ly, _ = cfg.bin.inner_size
    h = cfg.hand
    if margin is None:
        palm = float(np.hypot(h.palm_size[0], h.palm_size[1])) / 2
        fingers = float(np.hypot(h.finger_width, h.stroke + 2 * h.finger_thickness)) / 2
        margin = max(palm, fingers) + 0.01
    xs = np.linspace(-lx / 2 + margin, lx / 2 - margin, nx) if nx > 1 else np.zeros(1)
    ys = np.linspace(-ly / 2 + margin, ly / 2 - margin, ny) if ny > 1 else np.zeros(1)
    yaws = np.arange(n_yaw) * np.pi / n_yaw
    tilt = np.radians(tilt_deg)
    dirs = np.arange(4) * np.pi / 2 if tilt else np.zeros(1)
    out = []
    for x in xs:
        for y in ys:
            for yaw in yaws:
                for d in dirs:
                    T = grasp_pose((x, y, 0.0), yaw, tilt, d)
                    # keep the fingertips at `height` above the floor whatever the tilt
                    T[2, 3] = height
                    out.append(T)
    return np.stack(out)


def default_sensor_poses(cfg: Config) -> FloatArray:
    """``(M, 4, 4)`` camera poses: the config's default pose, then one over the bin centre at each
    of ``cfg.views.distances`` (all looking at ``cfg.sensor.default_target``)."""
    target = np.array(cfg.sensor.default_target)
    poses = [look_at(np.array(cfg.sensor.default_eye), target)]
    for d in cfg.views.distances:
        poses.append(look_at(target + np.array([0.0, 0.0, d]), target))
    return np.stack(poses)


def hemisphere_sensor_poses(cfg: Config, elevations_deg: tuple[float, ...] = (45.0, 60.0, 75.0, 90.0),
                            n_azimuth: int = 8) -> FloatArray:
    """``(M, 4, 4)`` camera poses looking at the bin floor centre from the upper hemisphere, at
    each of ``cfg.views.distances``: the kind of candidates the view planner proposes."""
    target = np.array(cfg.sensor.default_target)
    out = []
    for d in cfg.views.distances:
        for el in np.radians(elevations_deg):
            for az in np.arange(n_azimuth if el < np.pi / 2 - 1e-9 else 1) * 2 * np.pi / n_azimuth:
                eye = target + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
                out.append(look_at(eye, target))
    return np.stack(out)


def floor_reach_map(robot: RobotModel, *, step: float = 0.01, height: float = 0.005, n_yaw: int = 8,
                    opening: float = 0.04) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Where a straight-down grasp reaches the bin floor: cell centres ``xs (nx,)``, ``ys (ny,)`` (m)
    of a ``step`` grid over the inner floor and ``ok (nx, ny)``, True where at least one of ``n_yaw``
    yaws with the fingertips ``height`` above the floor and the fingers ``opening`` apart is
    IK-feasible and collision-free, at the grasp and at its approach pose."""
    cfg = robot.cfg
    lx, ly, _ = cfg.bin.inner_size
    xs = np.arange(-lx / 2 + step / 2, lx / 2, step)
    ys = np.arange(-ly / 2 + step / 2, ly / 2, step)
    yaws = np.arange(n_yaw) * np.pi / n_yaw
    T = np.stack([grasp_pose((x, y, height), yaw) for x in xs for y in ys for yaw in yaws])
    ok = robot.grasp_feasible(T, opening=opening, approach_distance=cfg.hand.approach_distance)
    reached: NDArray[np.bool_] = np.asarray(ok.reshape(len(xs), len(ys), n_yaw).any(axis=2))
    return xs, ys, reached


def check_cell(robot: RobotModel) -> dict[str, Any]:
    """Reachability summary of the cell (fractions in [0, 1], counts).

    ``*_ik``: the left arm's IK converges for the grasp or its 180-deg turned twin;
    ``*_feasible``: also collision-free. Tilted grasps near the walls mostly fail because the
    tilted hand itself overlaps the wall, not for lack of reach.
    """
    cfg = robot.cfg
    flip = make_pose(rotation_from_euler("z", [np.pi]))
    xyz, quat = pose_xyz_quat(robot.T_world_base)
    yaw = float(np.arctan2(robot.T_world_base[1, 0], robot.T_world_base[0, 0]))
    bxyz, bquat = pose_xyz_quat(robot.T_base_world)
    out: dict[str, Any] = {"robot": robot.description.name, "mount": cfg.sensor.mount,
                           "base_in_world": {"xyz": _r(xyz), "quat_xyzw": _r(quat)},
                           "bin_pose_in_base": {"xyz": _r(bxyz), "quat_xyzw": _r(bquat)},
                           "base_xyz": _r(xyz),
                           "base_yaw": round(yaw, 4)}
    # tilted hands reach lower at one finger's edge, so the tilted grid keeps the TCP 3 cm up
    for name, tilt, height in (("topdown", 0.0, 0.005), ("tilt30", 30.0, 0.03)):
        T = floor_grasp_grid(cfg, tilt_deg=tilt, height=height)
        ik_ok = robot.ik_batch("left", T)[1] | robot.ik_batch("left", T @ flip)[1]
        feas = robot.grasp_feasible(T)
        out[f"grasps_{name}"] = len(T)
        out[f"grasps_{name}_ik"] = float(ik_ok.mean())
        out[f"grasps_{name}_feasible"] = float(feas.mean())
    _, _, floor = floor_reach_map(robot)
    out["floor_topdown_reachable"] = float(floor.mean())
    if cfg.sensor.mount == "fixed":
        from binpick.views import fixed_coverage

        out.update(fixed_coverage(cfg))
        views = sensor_candidates(cfg, robot)
        out["view_candidates"] = len(views)
        out["view_candidates_tried"] = len(views)
        out["view_candidates_rejected"] = dict(views.rejected)
        out["view_candidates_tilt_deg"] = _tilts(views.T_reached)
        out["view_candidates_sides"] = view_sides(views.T_reached)
        return out
    sensor = []
    for T in default_sensor_poses(cfg):
        q = robot.solve_sensor_pose(T)
        entry: dict[str, Any] = {"eye": [round(float(v), 4) for v in T[:3, 3]], "reachable": q is not None}
        if q is not None:
            entry["q"] = [round(float(v), 4) for v in q]
        sensor.append(entry)
    out["sensor_poses"] = sensor
    out["sensor_default_reachable"] = bool(sensor[0]["reachable"])
    hemi = hemisphere_sensor_poses(cfg)
    out["sensor_hemisphere_poses"] = len(hemi)
    reach = [robot.solve_sensor_pose(T) is not None for T in hemi]
    out["sensor_hemisphere_reachable"] = float(np.mean(reach))
    views = sensor_candidates(cfg, robot)
    out["view_candidates"] = len(views)
    out["view_candidates_tried"] = len(views.tried_status)
    out["view_candidates_rejected"] = dict(views.rejected)
    out["view_candidates_tilt_deg"] = _tilts(views.T_reached)
    out["view_candidates_sides"] = view_sides(views.T_reached)
    return out


def _tilts(T_world_cam: FloatArray) -> list[float]:
    """Each camera's tilt from looking straight down, deg."""
    return [round(float(np.degrees(np.arccos(np.clip(-T[2, 2], -1.0, 1.0)))), 1) for T in T_world_cam]


def _r(v: list[float]) -> list[float]:
    return [round(float(x), 4) + 0.0 for x in v]  # + 0.0: no -0.0


def view_sides(T_world_cam: FloatArray) -> dict[str, int]:
    """How many camera poses ``(M, 4, 4)`` look from above the bin (within 15 deg of straight down)
    and from each of its sides (-x: the robot's side by default; +x; -y; +y), by the camera's
    position relative to the bin's floor centre."""
    out = dict.fromkeys(("top", "-x", "+x", "-y", "+y"), 0)
    for T in np.asarray(T_world_cam).reshape(-1, 4, 4):
        e = T[:3, 3]
        if np.degrees(np.arctan2(np.hypot(e[0], e[1]), e[2])) <= 15.0:
            out["top"] += 1
        elif abs(e[0]) >= abs(e[1]):
            out["-x" if e[0] < 0 else "+x"] += 1
        else:
            out["-y" if e[1] < 0 else "+y"] += 1
    return out
