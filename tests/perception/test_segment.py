"""Segmentation keeps parts whose visible top is small (issue 20): the threshold follows the part's
smallest stable top view (``min_segment_cells``), not only ``min_segment_points``."""

import numpy as np
import raycast_scenes as rs
import trimesh

from binpick.config import Config, replace
from binpick.geometry import make_pose, rotation_from_euler
from binpick.parts import get_part
from binpick.perception.segment import MIN_SEGMENT_CELLS, min_segment_cells, segment_frame
from binpick.shapes import write_example

CFG = replace(Config(), **{"perception.max_objects": 9})
CELL = 2.1e-6  # a stride-2 cell at the top of a standing pin seen from the default view, m^2


def _standing_pins(part, seed):
    """Nine pins standing on their collars, 28 mm apart, random yaws; a noisy ray-cast frame."""
    rng = np.random.default_rng(seed)
    T0 = part.stable_poses[0][0]
    assert abs(T0[2, 2]) > 0.999  # the most probable pose of the part's facets: on its collar
    poses = []
    for k in range(9):
        r, c = divmod(k, 3)
        T = make_pose(rotation_from_euler("z", [rng.uniform(0, 2 * np.pi)])) @ T0
        T[:2, 3] += [(c - 1) * 0.028 + rng.uniform(-0.002, 0.002), (r - 1) * 0.028]
        poses.append(T)
    return poses, rs.add_noise(rs.render(CFG, part, poses), rng)


def test_the_threshold_follows_the_smallest_top_view(tmp_path):
    pc = CFG.perception
    assert min_segment_cells(None, pc, CELL) == pc.min_segment_points
    assert min_segment_cells(get_part("rect"), pc, CELL) == pc.min_segment_points  # large tops: unchanged
    pin = get_part(write_example("pin", tmp_path))
    assert 10 <= min_segment_cells(pin, pc, CELL) < pc.min_segment_points
    cube = trimesh.creation.box(extents=(0.004, 0.004, 0.004))
    cube.export(tmp_path / "cube4.stl")
    assert min_segment_cells(get_part(tmp_path / "cube4.stl"), pc, CELL) == MIN_SEGMENT_CELLS


def test_pins_standing_on_their_collars_are_segmented(tmp_path):
    """The end face of a standing pin's shaft is cut off from its collar by the depth jump and holds
    8-11 cells on the simulated sensor: below ``min_segment_points`` (60), which dropped all but 4 of 9."""
    part = get_part(write_example("pin", tmp_path))
    poses, frame = _standing_pins(part, 0)
    seg = segment_frame(frame, CFG.bin, CFG.perception, part)
    tops = np.array([T[:2, 3] for T in poses])
    held = set()
    for s in range(seg.n_segments):
        P = seg.points[seg.labels == s]
        if P[:, 2].max() > 0.030:  # a shaft's end, 40 mm up
            held.add(int(np.argmin(np.linalg.norm(tops - P[:, :2].mean(0), axis=1))))
    assert held == set(range(9))
