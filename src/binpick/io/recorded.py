"""Sensors for recorded data: replay frames in order, or record what another sensor captures.

:class:`RecordedSensor` implements :class:`binpick.faces.Sensor` by handing out recorded frames
one per :meth:`~RecordedSensor.capture`, in order. It is also the worked example of a Sensor
for a real cell: a camera driver does the same with a live frame. The pose asked for is not
where the recorded camera was; each frame keeps the pose it was recorded from (a real wrist
camera likewise reports the pose the robot actually reached).

:class:`RecordingSensor` wraps any Sensor and writes each frame it captures to
``folder/frame-000/``, ``frame-001/``, ... (the ``binpick plan --frame`` format, depth.npy:
lossless float32 metres).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from binpick.config import BinConfig
from binpick.errors import DataError
from binpick.faces import Sensor
from binpick.types import DepthFrame, GraspCommand, PickOutcome, PushCommand, PushOutcome


class RecordedSensor:
    """Replays ``frames`` in order (see the module doc). ``poses`` keeps the poses asked for."""

    def __init__(self, frames: Sequence[DepthFrame]) -> None:
        if not frames:
            raise DataError("a RecordedSensor needs at least one frame")
        self.frames = tuple(frames)
        self.next = 0
        self.requested: list[NDArray[np.float64]] = []

    @classmethod
    def from_folders(cls, folders: Sequence[str | Path], bin_cfg: BinConfig | None = None) -> RecordedSensor:
        """Frames from frame folders (``depth.*`` + ``camera.json``), validated, in the order given."""
        from binpick.io.frames import load_frame_dir

        return cls([load_frame_dir(f, bin_cfg) for f in folders])

    @classmethod
    def from_sequence(cls, folder: str | Path, bin_cfg: BinConfig | None = None) -> RecordedSensor:
        """Frames from the sub-folders of ``folder`` in name order (what :class:`RecordingSensor` writes)."""
        d = Path(folder)
        subs = sorted(p for p in d.iterdir() if p.is_dir() and (p / "camera.json").is_file()) \
            if d.is_dir() else []
        if not subs:
            raise DataError(f"{d} holds no frame folders (sub-folders with camera.json)")
        return cls.from_folders(subs, bin_cfg)

    @classmethod
    def from_bag(cls, path: str | Path, depth_topic: str | None = None, info_topic: str | None = None,
                 camera_pose: NDArray[np.float64] | None = None,
                 world_frame: str = "world", tf_max_age: float = 0.05) -> RecordedSensor:
        """Frames of a ROS 2 bag (see :func:`binpick.io.bag.read_bag`; ``tf_max_age``: ``io.tf_max_age``)."""
        from binpick.io.bag import read_bag

        return cls(read_bag(path, depth_topic, info_topic, camera_pose, world_frame, tf_max_age).frames)

    @property
    def remaining(self) -> int:
        return len(self.frames) - self.next

    def capture(self, T_world_cam: NDArray[np.float64]) -> DepthFrame:
        """The next recorded frame (with its own recorded pose); DataError when none is left."""
        if self.next >= len(self.frames):
            raise DataError(f"the recording has no frame left ({len(self.frames)} replayed)")
        self.requested.append(np.asarray(T_world_cam, dtype=np.float64).copy())
        frame = self.frames[self.next]
        self.next += 1
        return frame


class RecordingSensor:
    """Wraps a :class:`~binpick.faces.Sensor`; writes every captured frame to ``folder/frame-NNN/``."""

    def __init__(self, sensor: Sensor, folder: str | Path) -> None:
        self.sensor, self.folder, self.count = sensor, Path(folder), 0

    def capture(self, T_world_cam: NDArray[np.float64]) -> DepthFrame:
        from binpick.io.frames import write_frame_dir

        frame = self.sensor.capture(T_world_cam)
        write_frame_dir(frame, self.folder / f"frame-{self.count:03d}", fmt="npy")
        self.count += 1
        return frame


class DryRunRobot:
    """A :class:`~binpick.faces.Robot` for replays: every sensor pose counts as reached where the
    recording was made, and no grasp or push is executed (``PickOutcome(valid=False)``,
    ``PushOutcome(valid=False)``)."""

    def __init__(self) -> None:
        self.executed: list[GraspCommand] = []
        self.pushed: list[PushCommand] = []

    def park(self) -> None:
        """Nothing to move."""

    def move_sensor(self, T_world_cam: NDArray[np.float64]) -> NDArray[np.float64] | None:
        return np.asarray(T_world_cam, dtype=np.float64)

    def execute(self, grasp: GraspCommand) -> PickOutcome:
        self.executed.append(grasp)
        return PickOutcome(success=False, valid=False, reason="dry run: nothing executed")

    def push(self, cmd: PushCommand) -> PushOutcome:
        """A :class:`~binpick.faces.Pusher` that pushes nothing (``valid=False``: the Picker then
        decides on what it saw, as without a push)."""
        self.pushed.append(cmd)
        return PushOutcome(valid=False, reason="dry run: nothing pushed")
