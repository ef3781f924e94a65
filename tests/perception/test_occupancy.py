import numpy as np

from binpick.config import Config
from binpick.perception.occupancy import make_grid, predict_visible, traverse, update_grid
from binpick.types import FREE, OCCUPIED, UNKNOWN, OccupancyGrid


def _grid(shape=(4, 1, 1)):
    return OccupancyGrid(np.zeros(shape, np.uint8), np.zeros(3), 0.1)


def test_grid_covers_the_bin():
    cfg = Config()
    g = make_grid(cfg.bin, cfg.perception)
    lx, ly, lz = cfg.bin.inner_size
    c = cfg.perception.grid_cell
    assert g.states.shape == (round(lx / c), round(ly / c), round(lz / c))
    np.testing.assert_allclose(g.origin, [-lx / 2, -ly / 2, 0.0])
    assert np.all(g.states == UNKNOWN)


def test_traverse_diagonal_by_hand():
    g = _grid((4, 3, 2))
    ray, cells, t0, t1 = traverse(g, np.array([[-0.05, 0.05, 0.05]]), np.array([[0.35, 0.25, 0.15]]))
    # Crossings: x=0 at t=1/8 (entry), y=0.1 at 1/4, x=0.1 at 3/8, z=0.1 at 1/2, x=0.2 at 5/8,
    # y=0.2 at 3/4, x=0.3 at 7/8, end at t=1.
    expected = [(0, 0, 0), (0, 1, 0), (1, 1, 0), (1, 1, 1), (2, 1, 1), (2, 2, 1), (3, 2, 1)]
    assert [tuple(c) for c in cells] == expected
    np.testing.assert_allclose(t0, [1 / 8, 2 / 8, 3 / 8, 4 / 8, 5 / 8, 6 / 8, 7 / 8])
    np.testing.assert_allclose(t1[-1], 1.0)
    assert np.all(ray == 0)


def test_update_marks_free_then_occupied_and_leaves_the_rest_unknown():
    g = _grid()
    g2, seen = update_grid(g, np.array([[0.25, 0.05, 0.05]]), np.array([-0.1, 0.05, 0.05]))
    assert list(g2.states[:, 0, 0]) == [FREE, FREE, OCCUPIED, UNKNOWN]
    assert list(seen[:, 0, 0]) == [True, True, True, False]
    assert np.all(g.states == UNKNOWN)  # input untouched
    # The part is gone: a ray now passes through cell 2 and ends in cell 3.
    g3, _ = update_grid(g2, np.array([[0.35, 0.05, 0.05]]), np.array([-0.1, 0.05, 0.05]))
    assert list(g3.states[:, 0, 0]) == [FREE, FREE, FREE, OCCUPIED]


def test_occupied_wins_within_one_frame():
    g = _grid()
    cam = np.array([-0.1, 0.05, 0.05])
    g2, _ = update_grid(g, np.array([[0.15, 0.05, 0.05], [0.35, 0.05, 0.05]]), cam)
    assert list(g2.states[:, 0, 0]) == [FREE, OCCUPIED, FREE, OCCUPIED]


def test_prediction_stops_at_occupied_cells():
    g = _grid()
    g.states[2, 0, 0] = OCCUPIED
    # Camera on the x axis looking along +x (OpenCV: z forward); a wide image sees every cell.
    T = np.eye(4)
    T[:3, :3] = np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], float)  # cam z -> world x
    T[:3, 3] = [-0.2, 0.05, 0.05]
    K = np.array([[10.0, 0, 4.5], [0, 10.0, 4.5], [0, 0, 1]])
    vis = predict_visible(g, T, K, 10, 10)
    assert list(vis[:, 0, 0]) == [True, True, True, False]
    # Looking the other way nothing is visible.
    T2 = T.copy()
    T2[:3, :3] = T[:3, :3] @ np.diag([-1.0, 1.0, -1.0])
    assert not predict_visible(g, T2, K, 10, 10).any()
    # UNKNOWN cells do not block.
    g.states[2, 0, 0] = UNKNOWN
    assert predict_visible(g, T, K, 10, 10)[:, 0, 0].all()


def test_deep_bin_preset_takes_effect_in_the_grid_and_the_bin_mask():
    from binpick.config import replace
    from binpick.perception.cloud import bin_mask

    tray, deep = Config(), replace(Config(), **{"bin.preset": "deep"})
    c = deep.perception.grid_cell
    assert make_grid(deep.bin, deep.perception).states.shape[2] == round(0.15 / c)
    assert make_grid(tray.bin, tray.perception).states.shape[2] == round(0.06 / c)
    p = np.array([[0.0, 0.0, 0.13]])  # a part on top of a deep pile, above the tray's rim + 5 cm
    assert bin_mask(p, deep.bin)[0] and not bin_mask(p, tray.bin)[0]
