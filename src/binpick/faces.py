"""The faces that a real cell implements: a wrist depth sensor and a robot.

The simulated cell (``binpick.sim``) implements both. A real installation implements the same
two protocols (e.g. an OpenNI/RealSense driver and a robot controller) and the planner cannot
tell the difference: it only ever sees :class:`~binpick.types.DepthFrame` and
:class:`~binpick.types.PickOutcome`.

A robot that can also push (:class:`Pusher`: ``push(cmd) -> PushOutcome``) lets the Picker disturb a
pile where nothing can be grasped (``views.on_failure = "push"``); pushing is optional: a Robot without
it works with every other setting, and the Picker refuses ``"push"`` for it with a clear error.
The simulated robot and the replay robot (:class:`binpick.io.recorded.DryRunRobot`) push;
``binpick serve`` (and ``binpick plan``) tell a controller to push with ``"action": "push"`` and the
push command (:func:`binpick.io.plan.push_json`).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from binpick.types import DepthFrame, GraspCommand, PickOutcome, PushCommand, PushOutcome


@runtime_checkable
class Sensor(Protocol):
    """A depth camera."""

    def capture(self, T_world_cam: NDArray[np.float64]) -> DepthFrame:
        """Capture one depth frame with the camera at ``T_world_cam (4, 4)``.

        A wrist camera is moved there by the robot first (:meth:`Robot.move_sensor`); the frame
        returned carries the pose it was actually taken from.
        """
        ...


@runtime_checkable
class Robot(Protocol):
    """A robot that can place the wrist sensor, execute grasps and clear the view."""

    def move_sensor(self, T_world_cam: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """Move the sensing arm so the camera is at ``T_world_cam``.

        Returns the pose actually reached ``(4, 4)``, or None when it is not reachable
        without collision.
        """
        ...

    def execute(self, grasp: GraspCommand) -> PickOutcome:
        """Approach, preshape, close, lift and hold; report what happened (the part leaves the bin
        with the hand when the pick succeeded; the hand then returns out of the sensor's view)."""
        ...

    def park(self) -> None:
        """Move the picking arm out of the sensor's view (before a capture)."""
        ...


@runtime_checkable
class Pusher(Protocol):
    """A robot that can push (optional, besides :class:`Robot`): the Picker's ``views.on_failure =
    "push"`` needs it."""

    def push(self, cmd: PushCommand) -> PushOutcome:
        """Fingers closed: descend (force-limited: stop on whatever is in the way) to
        ``cmd.T_world_tcp``, move ``cmd.distance`` along ``cmd.direction``, rise, leave the sensor's
        view; report whether the stroke ran."""
        ...
