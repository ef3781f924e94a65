"""The arm drawn in the MuJoCo cell: a robot from a description (the UR5e) on a stand beside the bin.

The cell's hand is binpick's floating two-finger hand (:mod:`binpick.sim.cell`), whatever the robot:
physics decides the pick with it. For a robot other than the built-in HiroNX, the arm itself is
in the scene too, so that the depth camera sees what a real one would: each link's collision shape
of the description (its mesh, or a sphere, box, cylinder or capsule) as a body of its own with no
joint, no mass and no contacts (``contype = conaffinity = 0``), posed by the description's forward
kinematics (:func:`arm_poses`, applied by :meth:`binpick.sim.cell.SimCell.pose_arm`: at each capture,
and during a pick at the IK of the hand's approach, grasp and lift,
:meth:`~binpick.sim.cell.SimCell.carry`), and a stand from the ground up to the robot's base. The
hand and the wrist camera's body are not drawn: the floating hand is the hand, and the camera sits
at the front of its own body.
"""

from __future__ import annotations

from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from binpick.config import Config
from binpick.geometry import FloatArray
from binpick.robot import RobotModel

PREFIX = "arm_"
# geometry the robot model adds for the planner (the hand, the camera body, the bin and table)
_NOT_DRAWN = ("hand_", "camera", "bin_", "table")
STAND_HALF = 0.10  # the stand's half width, m (ours)


def drawn(cfg: Config) -> bool:
    """Whether the cell draws the arm: every robot but the built-in HiroNX (whose cell, the paper's,
    keeps its floating hand alone)."""
    return cfg.robot.model != "hironx"


def _objects(robot: RobotModel) -> list[int]:
    return [i for i, o in enumerate(robot.geom_model.geometryObjects) if not o.name.startswith(_NOT_DRAWN)]


def _geom(o: pin.GeometryObject, name: str) -> tuple[str, str]:
    """(asset xml, geom xml) of one geometry object, in its own body's frame."""
    common = f'name="{name}" contype="0" conaffinity="0" group="1" rgba="0.55 0.6 0.65 1"'
    path = Path(str(o.meshPath)) if o.meshPath else None
    if path is not None and path.is_file():
        s = " ".join(f"{float(v):.9g}" for v in o.meshScale)
        return (f'<mesh name="{name}_mesh" file="{path}" scale="{s}"/>',
                f'<geom {common} type="mesh" mesh="{name}_mesh"/>')
    g = o.geometry
    if isinstance(g, coal.Sphere):
        return "", f'<geom {common} type="sphere" size="{g.radius:.9g}"/>'
    if isinstance(g, coal.Box):
        return "", f'<geom {common} type="box" size="{" ".join(f"{v:.9g}" for v in g.halfSide)}"/>'
    if isinstance(g, coal.Cylinder | coal.Capsule):
        kind = "cylinder" if isinstance(g, coal.Cylinder) else "capsule"
        return "", f'<geom {common} type="{kind}" size="{g.radius:.9g} {g.halfLength:.9g}"/>'
    return "", ""  # a shape MuJoCo cannot draw from here: left out


def arm_mjcf(robot: RobotModel) -> tuple[str, str]:
    """(assets, bodies) MJCF of the drawn arm and its stand (empty for the HiroNX)."""
    if not drawn(robot.cfg):
        return "", ""
    assets, bodies = [], []
    for i in _objects(robot):
        a, g = _geom(robot.geom_model.geometryObjects[i], f"{PREFIX}{i}")
        if g:
            assets.append(a)
            bodies.append(f'<body name="{PREFIX}{i}">{g}</body>')
    base = robot.T_world_base[:3, 3]
    ground = -robot.cfg.bin.wall_thickness
    h = (base[2] - ground) / 2
    if h > 1e-3:
        bodies.append(f'<body name="{PREFIX}stand" pos="{base[0]:.9g} {base[1]:.9g} {ground + h:.9g}">'
                      f'<geom name="{PREFIX}stand" type="box" size="{STAND_HALF} {STAND_HALF} {h:.9g}" '
                      'contype="0" conaffinity="0" group="1" rgba="0.3 0.3 0.32 1"/></body>')
    return "".join(assets), "".join(bodies)


def arm_poses(robot: RobotModel, q_full: NDArray[np.floating]) -> tuple[list[str], FloatArray]:
    """Body names of the drawn links and their world poses ``(N, 4, 4)`` at the configuration ``q_full``."""
    pin.updateGeometryPlacements(robot.model, robot.data, robot.geom_model, robot.geom_data,
                                 np.asarray(q_full, dtype=np.float64))
    idx = _objects(robot)
    T = np.stack([robot.T_world_model @ robot.geom_data.oMg[i].homogeneous for i in idx]) if idx \
        else np.zeros((0, 4, 4))
    return [f"{PREFIX}{i}" for i in idx], T


def mj_quat(R: FloatArray) -> FloatArray:
    """MuJoCo's ``w x y z`` quaternion of a rotation ``(3, 3)``."""
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])
