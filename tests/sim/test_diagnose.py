"""Evaluation-only grasp surroundings: neighbours in the fingers' path, parts resting on the target."""

from __future__ import annotations

import numpy as np

from binpick.config import Config
from binpick.grasping.swept import FeatureParams
from binpick.parts import get_part
from binpick.sim.cell import build_cell
from binpick.sim.diagnose import grasp_surroundings

from .helpers import REST_HEIGHT, pose, top_down


def _fp(cfg: Config) -> FeatureParams:
    return FeatureParams.from_config(cfg.grasping, cfg.hand)


def test_a_neighbour_in_the_fingers_path_is_counted_and_a_far_one_is_not():
    cfg = Config()
    h = REST_HEIGHT["rect"]
    # the +y finger (y 25..33 mm with a 50 mm opening) sweeps the neighbour 40 mm away; the one at
    # 100 mm is nowhere near
    near = build_cell(cfg, get_part("rect"), np.array([pose(0, 0, h), pose(0, 0.04, h)]))
    far = build_cell(cfg, get_part("rect"), np.array([pose(0, 0, h), pose(0, 0.10, h)]))
    a = grasp_surroundings(near, top_down(near.truth_poses()[0], 0.05), _fp(cfg))
    b = grasp_surroundings(far, top_down(far.truth_poses()[0], 0.05), _fp(cfg))
    assert a.target == 0 and b.target == 0
    assert a.in_volume[0] > 0 and a.in_volume[1] >= a.in_volume[0]  # wider margin, more points
    assert b.in_volume == (0, 0)
    assert a.resting_on == () and b.resting_on == () and b.touching == ()


def test_a_part_lying_across_the_target_beyond_the_fingers_rests_on_it():
    cfg = Config()
    h = REST_HEIGHT["rect"]
    # a block along y across the far end of the target (x 13..43 mm), beyond the fingers (|x| <= 12 mm)
    below = pose(0, 0, h)
    across = pose(0.028, 0, 2 * h + 0.0101, yaw=np.pi / 2)
    cell = build_cell(cfg, get_part("rect"), np.array([below, across]), settle=0.1)
    s = grasp_surroundings(cell, top_down(cell.truth_poses()[0], 0.05), _fp(cfg))
    assert s.target == 0
    assert s.resting_on == (1,) and 1 in s.touching
    assert s.in_volume[0] == 0  # the swept volume does not see it
    assert s.as_dict()["in_volume"] == {"2mm": 0, "5mm": s.in_volume[1]}
