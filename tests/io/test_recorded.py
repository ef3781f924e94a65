"""RecordedSensor replays frames in order; RecordingSensor writes what it captures."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import floor_frame

from binpick.config import Config
from binpick.errors import DataError
from binpick.faces import Robot, Sensor
from binpick.io.frames import write_frame_dir
from binpick.io.recorded import DryRunRobot, RecordedSensor, RecordingSensor
from binpick.types import GraspCommand


def test_replays_in_order_and_records_losslessly(tmp_path):
    cfg = Config()
    a, b = floor_frame(cfg), floor_frame(cfg, eye=(0.05, 0.0, 0.55))
    src = RecordedSensor([a, b])
    assert isinstance(src, Sensor) and src.remaining == 2
    rec = RecordingSensor(src, tmp_path / "seq")
    assert isinstance(rec, Sensor)
    got = [rec.capture(np.eye(4)), rec.capture(np.eye(4))]
    assert got[0] is a and got[1] is b and src.remaining == 0 and len(src.requested) == 2
    with pytest.raises(DataError, match="no frame left"):
        rec.capture(np.eye(4))
    again = RecordedSensor.from_sequence(tmp_path / "seq", cfg.bin)
    for want in (a, b):  # depth.npy: bit-exact
        f = again.capture(np.eye(4))
        np.testing.assert_array_equal(f.depth, want.depth)
        np.testing.assert_array_equal(f.T_world_cam, want.T_world_cam)
    with pytest.raises(DataError, match="no frame folders"):
        RecordedSensor.from_sequence(tmp_path / "nothing")
    with pytest.raises(DataError, match="at least one frame"):
        RecordedSensor([])


def test_folders_in_the_order_given(tmp_path):
    cfg = Config()
    a, b = floor_frame(cfg), floor_frame(cfg, eye=(0.05, 0.0, 0.55))
    write_frame_dir(a, tmp_path / "z")
    write_frame_dir(b, tmp_path / "a")
    s = RecordedSensor.from_folders([tmp_path / "z", tmp_path / "a"], cfg.bin)
    first = s.capture(np.eye(4))
    np.testing.assert_array_equal(first.T_world_cam, a.T_world_cam)


def test_dry_run_robot_is_a_robot():
    r = DryRunRobot()
    assert isinstance(r, Robot)
    out = r.execute(GraspCommand(np.eye(4), 0.03))
    assert not out.valid and "dry run" in out.reason and len(r.executed) == 1


def test_the_dry_run_robot_pushes_nothing():
    """A replay cannot push: DryRunRobot is a Pusher whose push is not valid, so the Picker decides
    on what it saw."""
    from binpick.faces import Pusher
    from binpick.types import PushCommand

    robot = DryRunRobot()
    assert isinstance(robot, Pusher)
    out = robot.push(PushCommand(np.eye(4), np.array([1.0, 0.0, 0.0]), 0.04))
    assert not out.valid and len(robot.pushed) == 1
