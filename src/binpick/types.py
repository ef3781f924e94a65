"""Typed records passed between the stages of one pick (frozen dataclasses of numpy arrays).

Follow one pick through them: the sensor returns a :class:`DepthFrame`; perception turns it
into :class:`ObjectHypothesis` records; grasping turns those into a :class:`GraspCommand`;
the robot executes it and returns a :class:`PickOutcome`. When nothing can be grasped the Picker
may send a :class:`PushCommand` instead (the robot reports a :class:`PushOutcome`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from binpick.geometry import backed_off

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class DepthFrame:
    """One depth image with its camera model.

    depth: ``(H, W) float32``, metres along the optical axis, ``0`` = invalid pixel.
    K: ``(3, 3) float64`` camera matrix (pixels).
    T_world_cam: ``(4, 4) float64`` camera pose in the world (OpenCV axes: z forward, y down).
    """

    depth: NDArray[np.float32]
    K: FloatArray
    T_world_cam: FloatArray

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])


@dataclass(frozen=True)
class ObjectHypothesis:
    """An estimated part pose.

    T_world_obj: ``(4, 4)`` pose of the part's frame in the world.
    fitness: fraction of segment points within the registration's inlier distance, in [0, 1].
    rmse: inlier RMS distance (metres).
    segment: label of the segment it was estimated from (``-1`` if none).
    reused: True when the pose was carried over from the previous pick (no re-estimation).
    part: the kind of part it is a pose of (a mixed bin: the kind perception identified it as).
    identity_margin: a mixed bin's identification: the lead of this kind's verification score over
    the runner-up kind's (:mod:`binpick.perception.identify`); None when one kind was posed.
    """

    part: str
    T_world_obj: FloatArray
    fitness: float
    rmse: float
    segment: int = -1
    reused: bool = False
    identity_margin: float | None = None


@dataclass(frozen=True)
class GraspCommand:
    """A grasp for the robot to execute.

    Tool frame (TCP): origin midway between the two fingertips; z is the approach direction
    (palm towards fingertips), y the closing direction (fingers move along +-y), x = y cross z,
    normal to the fingers' motion plane.

    T_world_tcp: ``(4, 4)`` TCP pose at the preshape (grasp) pose.
    opening: distance between the inner finger faces at preshape (metres).
    approach_distance: the approach pose is the preshape pose moved back by this along -z (m).
    """

    T_world_tcp: FloatArray
    opening: float
    approach_distance: float = 0.10

    @property
    def T_world_approach(self) -> FloatArray:
        """``(4, 4)`` TCP pose at the start of the approach phase."""
        return backed_off(self.T_world_tcp, self.approach_distance)


@dataclass(frozen=True)
class PickOutcome:
    """What the cell reports after executing a grasp: what a real controller can tell.

    success: the target part was lifted and held (the simulator's criterion is documented in
        ``binpick.sim.execute``; a real cell reports its own, e.g. gripper width + a weight check).
    valid: False when the attempt does not count as a pick either way (the simulation blew up,
        the controller refused an unreachable grasp); such an attempt must be discarded.
    finger_contact: a finger touched something other than the target on its way in (a real cell
        may know it from finger force sensing or a stalled approach), None when the cell cannot
        tell.
    sim_time: simulated duration of the pick (s, 0 on a real cell); wall_time: wall-clock seconds.
    reason: a short human-readable explanation ("lifted and held", "fingers stalled ...", ...).
    extras: anything else the cell measured (floats).

    The simulator returns a subclass (``binpick.sim.execute.SimOutcome``) that also carries what
    only a simulator knows (true target index, which parts were touched or lifted). That is for
    evaluation only: the planner never reads it.
    """

    success: bool
    valid: bool = True
    finger_contact: bool | None = None
    sim_time: float = 0.0
    wall_time: float = 0.0
    reason: str = ""
    extras: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class PushCommand:
    """A push for the robot to execute: what a cell does when nothing can be grasped (disturb the
    pile, then look again).

    The fingers are closed; the hand descends along its tool z from ``approach_distance`` above
    the start to ``T_world_tcp`` (a compliant arm may stop early on a part), moves ``distance``
    along ``direction`` keeping its orientation, then rises back along -tool z.

    T_world_tcp: ``(4, 4)`` TCP pose at the start of the stroke (tool frame of
        :class:`GraspCommand`; the planner turns tool y along ``direction``, so the fingers' flat
        face pushes).
    direction: ``(3,)`` unit horizontal vector (world), the way the stroke goes.
    distance: length of the stroke, m (>= 0).
    approach_distance: the hand starts this far above the start pose along -tool z, and rises as
        far at the end of the stroke, m.
    """

    T_world_tcp: FloatArray
    direction: FloatArray
    distance: float
    approach_distance: float = 0.10

    @property
    def T_world_approach(self) -> FloatArray:
        """``(4, 4)`` TCP pose the descent starts from."""
        return backed_off(self.T_world_tcp, self.approach_distance)

    @property
    def T_world_end(self) -> FloatArray:
        """``(4, 4)`` TCP pose at the end of the stroke."""
        T = np.asarray(self.T_world_tcp, dtype=np.float64).copy()
        T[:3, 3] += self.distance * np.asarray(self.direction, dtype=np.float64)
        return T


@dataclass(frozen=True)
class PushOutcome:
    """What the cell reports after a push: what a real controller can tell.

    valid: False when nothing was pushed (the controller refused the motion, the hand's start pose
        collided, the simulation blew up); True when the stroke ran (whether anything moved is not
        for the controller to say: the next capture shows it).
    reason: a short human-readable explanation.
    sim_time: simulated duration (s, 0 on a real cell); wall_time: wall-clock seconds.
    extras: anything else the cell measured (floats). The simulator adds what only it knows, for
        evaluation (keys ``truth_*``: how far the parts moved): the planner never reads them.
    """

    valid: bool = True
    reason: str = ""
    sim_time: float = 0.0
    wall_time: float = 0.0
    extras: dict[str, float] = field(default_factory=dict)


# Occupancy grid cell states (Section 4 of the paper). UNKNOWN cells are the "occluded" ones.
UNKNOWN: int = 0
FREE: int = 1
OCCUPIED: int = 2


@dataclass(frozen=True)
class OccupancyGrid:
    """Occupancy grid over the bin's storage volume.

    states: ``(X, Y, Z) uint8``, one of UNKNOWN (never seen: occluded), FREE (a sensor ray passed
        through it) or OCCUPIED (holds points).
    origin: ``(3,)`` world coordinates of the min corner of cell ``(0, 0, 0)``, metres.
    cell: edge length of a cubic cell, metres.
    """

    states: NDArray[np.uint8]
    origin: FloatArray
    cell: float

    def index_of(self, points: NDArray[np.floating]) -> NDArray[np.int64]:
        """Cell indices ``(N, 3)`` of world ``points (N, 3)`` (may lie outside the grid)."""
        return np.floor((np.asarray(points) - self.origin) / self.cell).astype(np.int64)

    def inside(self, idx: NDArray[np.int64]) -> NDArray[np.bool_]:
        """``(N,)`` mask of indices ``(N, 3)`` that lie inside the grid."""
        return np.all((idx >= 0) & (idx < np.array(self.states.shape)), axis=1)

    def cells_holding(self, points: NDArray[np.floating]) -> NDArray[np.bool_]:
        """``(X, Y, Z)`` mask of the cells holding any of ``points (N, 3)`` (world, m)."""
        out = np.zeros(self.states.shape, dtype=bool)
        idx = self.index_of(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        idx = idx[self.inside(idx)]
        out[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        return out

    def centers(self) -> FloatArray:
        """World coordinates ``(X, Y, Z, 3)`` of every cell centre."""
        axes = [self.origin[i] + self.cell * (np.arange(n) + 0.5) for i, n in enumerate(self.states.shape)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
