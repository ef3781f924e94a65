"""Pose estimation for user meshes on ray-cast scenes of four generated shapes (issue 9).

Each shape (written as STL to a tmp dir and loaded like a user's file) lies in a 3 x 3 layout on
the bin floor in its stable resting poses at random yaws; the exact depth image gets the test
sensor model's noise. Targets: median error at most 1.5 mm / 2 deg modulo symmetry, p90 at most
3 mm / 4 deg, at least 8 of 9 found.
"""

from __future__ import annotations

import numpy as np
import pytest
import raycast_scenes as rs

from binpick.config import Config, replace
from binpick.geometry import make_pose, rotation_from_euler
from binpick.parts import get_part
from binpick.perception.evaluate import detection_counts, match_poses
from binpick.perception.pipeline import Perceiver
from binpick.shapes import EXAMPLE_SHAPES, write_example

CFG = replace(Config(), **{"perception.max_objects": 9})


def resting_layout(part, rng: np.random.Generator, count: int = 9,
                   rest: int | None = None) -> list[np.ndarray]:
    """``count`` poses on the floor in a 3-column grid: each a stable resting pose (the most probable
    ones in turn, or ``rest``) turned by a random yaw, footprints 6-10 mm apart."""
    Ts, probs = part.stable_poses
    use = [i for i in range(len(probs)) if probs[i] >= 0.05] if rest is None else [rest]
    poses = []
    pitch = float(np.max(part.extents)) + 0.008
    for k in range(count):
        T0 = Ts[use[k % len(use)]]
        yaw = rng.uniform(0, 2 * np.pi)
        T = make_pose(rotation_from_euler("z", [yaw])) @ T0
        r, c = divmod(k, 3)
        jitter = rng.uniform(-0.002, 0.002, 2)
        T[:3, 3] += [(c - 1) * pitch + jitter[0], (r - 1) * pitch + jitter[1], 0.0]
        poses.append(T)
    return poses


def _run(part, seed: int, rest: int | None = None):
    rng = np.random.default_rng(seed)
    truth = resting_layout(part, rng, rest=rest)
    frame = rs.add_noise(rs.render(CFG, part, truth), rng)
    with Perceiver(CFG, part) as per:
        res = per.observe(frame)
    m = match_poses(part, res.hypotheses, truth)
    return m, detection_counts(m, len(res.hypotheses))["detected"]


@pytest.mark.parametrize("shape", EXAMPLE_SHAPES)
def test_user_shape_meets_the_targets(shape, tmp_path):
    part = get_part(write_example(shape, tmp_path))
    assert part.kind == "mesh"
    t, r, found = [], [], []
    for seed in range(2):
        m, det = _run(part, seed)
        found.append(det)
        t += [x.t_err * 1e3 for x in m if x.hypothesis >= 0]
        r += [float(np.degrees(x.r_err)) for x in m if x.hypothesis >= 0]
    assert min(found) >= 8, found
    assert np.median(t) <= 1.5 and np.percentile(t, 90) <= 3.0, (np.median(t), np.percentile(t, 90))
    assert np.median(r) <= 2.0 and np.percentile(r, 90) <= 4.0, (np.median(r), np.percentile(r, 90))


def _sim_errors(part, cfg, frames):
    t = []
    with Perceiver(cfg, part) as per:
        for frame, truth in frames:
            per.reset()
            m = match_poses(part, per.observe(frame).hypotheses, truth)
            t += [x.t_err * 1e3 for x in m if x.hypothesis >= 0]
    return float(np.median(t)), float(np.percentile(t, 90))


def test_flat_tops_are_placed_by_their_visible_outline(tmp_path):
    # On the simulated sensor (edge dropout, grazing walls lost) point-to-plane ICP lets a flat top
    # slide and the outline polish pulls it away from the camera: the triprism's median error was
    # 2.9 mm before the top face's measured extents placed it.
    from binpick.sim.sensor import default_sensor_pose
    from binpick.sim.world import SimWorld

    part = get_part(write_example("triprism", tmp_path))
    frames = []
    for seed in (3000, 3001):
        with SimWorld.build(CFG, part, seed, layout="flat") as world:
            frames.append((world.sensor.capture(world.robot.move_sensor(default_sensor_pose(CFG))),
                           list(world.truth.poses())))
    med, p90 = _sim_errors(part, CFG, frames)
    assert med <= 1.5 and p90 <= 3.0, (med, p90)
    no_centre = _sim_errors(part, replace(CFG, **{"perception.top_face_centre": False}), frames)
    assert no_centre[0] > 1.5 and no_centre[0] > med + 0.8, (no_centre, med)


_SAME_POSES = """
import sys, numpy as np
sys.path.insert(0, sys.argv[2])
import raycast_scenes as rs
from test_user_shapes import CFG, resting_layout
from binpick.parts import get_part
from binpick.perception.pipeline import Perceiver
part = get_part(sys.argv[1])
rng = np.random.default_rng(4)
frame = rs.add_noise(rs.render(CFG, part, resting_layout(part, rng)), rng)
with Perceiver(CFG, part) as per:
    res = per.observe(frame)
np.save(sys.argv[3], np.stack([h.T_world_obj for h in res.hypotheses]))
"""


def test_the_same_frame_gives_the_same_mesh_poses_in_another_process(tmp_path):
    # Open3D's ICP sums its normal equations over threads in the order they finish: with two
    # threads the bracket's poses differed between processes in 2 of 3 pairs (the demo then made
    # other picks). perception.open3d_threads = 1 makes them bit-identical.
    import os
    import subprocess
    import sys
    from pathlib import Path

    import open3d as o3d

    from binpick.perception.pose import PoseEstimator

    part = get_part(write_example("bracket", tmp_path))
    o3d.utility.set_max_threads(0)
    default = o3d.utility.get_max_threads()
    PoseEstimator(part, CFG.perception)
    assert o3d.utility.get_max_threads() == 1  # the setting takes effect (process-wide)
    PoseEstimator(part, replace(CFG, **{"perception.open3d_threads": 0}).perception)
    assert o3d.utility.get_max_threads() == default
    PoseEstimator(part, CFG.perception)
    here = str(Path(__file__).parent)
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    out = []
    for k in range(3):
        f = tmp_path / f"poses{k}.npy"
        subprocess.run([sys.executable, "-c", _SAME_POSES, str(tmp_path / "bracket.stl"), here, str(f)],
                       check=True, env=env, timeout=300)
        out.append(np.load(f))
    assert all(np.array_equal(out[0], o) for o in out[1:])
