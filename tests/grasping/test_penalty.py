from __future__ import annotations

import numpy as np

from binpick.config import replace
from binpick.geometry import make_pose
from binpick.grasping.penalty import OcclusionPenalty
from binpick.types import FREE, UNKNOWN, OccupancyGrid

DOWN = np.column_stack([[-1, 0, 0], [0, 1, 0], [0, 0, -1]]).astype(float)  # approach down, closing along y


def _grid(unknown_cells):
    """A 12 x 12 x 10 grid of 1 cm cells centred on the origin in x, y, floor at z = 0."""
    states = np.full((12, 12, 10), FREE, dtype=np.uint8)
    for c in unknown_cells:
        states[c] = UNKNOWN
    return OccupancyGrid(states, np.array([-0.06, -0.06, 0.0]), 0.01)


def test_counts_only_occluded_cells_the_approach_may_touch(small_cfg):
    cfg = replace(small_cfg, **{"grasping.swept_margin": 0.0})
    # fingers at y = +-[0.02, 0.028] (opening 0.04), fingertips at z = 0.005, |x| <= 0.01
    T = make_pose(DOWN, [0.0, 0.0, 0.005])
    blue = [
        (6, 8, 0),  # centre (0.005, 0.025, 0.005): inside the +y finger's path
        (6, 3, 1),
    ]  # centre (0.005, -0.025, 0.015): inside the -y finger's path
    green = [
        (6, 6, 0),  # centre (0.005, 0.005, 0.005): between the fingers (the target's place)
        (0, 0, 0),  # a far corner
        (6, 11, 0),
    ]  # centre y = 0.055: beyond the finger (grown by half a cell: 0.033)
    pen = OcclusionPenalty(_grid(blue + green), cfg.hand, cfg.grasping)
    assert pen.count(T[None], np.array([0.04])).tolist() == [2]
    # the same grid with only the green cells: nothing to count
    assert OcclusionPenalty(_grid(green), cfg.hand, cfg.grasping).count(T[None], [0.04]).tolist() == [0]
    # vectorised over candidates: one shifted far away sees none
    T2 = make_pose(DOWN, [0.2, 0.2, 0.005])
    assert pen.count(np.stack([T, T2]), np.array([0.04, 0.04])).tolist() == [2, 0]
    # score = S - alpha * n_b
    S = np.array([0.9, 0.9])
    assert np.allclose(pen.apply(S, np.array([2, 0])), [0.9 - 2 * cfg.grasping.alpha, 0.9])


def test_no_grid_means_no_penalty(small_cfg):
    pen = OcclusionPenalty(None, small_cfg.hand, small_cfg.grasping)
    assert pen.count(make_pose(DOWN)[None], [0.04]).tolist() == [0]


def test_hidden_and_revealable_blue_cells_are_weighed_apart(small_cfg):
    """The two blue cells of the first test: one another view could reveal, one no view can."""
    cfg = replace(small_cfg, **{"grasping.swept_margin": 0.0, "grasping.alpha": 0.1,
                                "grasping.alpha_hidden": 0.02})
    T = make_pose(DOWN, [0.0, 0.0, 0.005])
    grid = _grid([(6, 8, 0), (6, 3, 1), (0, 0, 0)])
    revealable = np.zeros(grid.states.shape, dtype=bool)
    revealable[6, 8, 0] = True
    revealable[0, 0, 0] = True  # revealable but not in the swept volume
    pen = OcclusionPenalty(grid, cfg.hand, cfg.grasping, revealable)
    n_b, n_r = pen.count_revealable(T[None], np.array([0.04]))
    assert n_b.tolist() == [2] and n_r.tolist() == [1]
    assert np.allclose(pen.apply(np.array([0.9]), n_b, n_r), [0.9 - 0.1 - 0.02])
    assert np.allclose(pen.revealable_blue(T[None], np.array([0.04])), [[0.005, 0.025, 0.005]])
    # without a mask every blue cell counts as revealable: the paper's S - alpha * n_b
    plain = OcclusionPenalty(grid, cfg.hand, cfg.grasping)
    nb, nr = plain.count_revealable(T[None], np.array([0.04]))
    assert nr.tolist() == [2] and np.allclose(plain.apply(np.array([0.9]), nb, nr), [0.7])
