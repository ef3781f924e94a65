"""Sensor-pose planning: polyhedron geometry, candidate filters, first view, occluded-cell choice."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from binpick.config import Config, load_config
from binpick.errors import ConfigError, ViewError
from binpick.geometry import look_at, make_pose, rotation_from_euler
from binpick.perception.occupancy import make_grid, predict_visible
from binpick.robot import RobotModel
from binpick.types import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from binpick.views import (
    FILTERS,
    ViewPlanner,
    plot_views,
    polyhedron_normals,
    sensor_candidates,
    static_visibility,
)

# n faces: (neighbours per face, angle between neighbouring normals in deg, rotation order about a
# face normal)
POLYHEDRA = {4: (3, 109.4712, 3), 6: (4, 90.0, 4), 8: (3, 70.5288, 3), 12: (5, 63.4349, 5),
             20: (3, 41.8103, 3)}


class FakeArm:
    """A sensing arm whose IK and collisions the test decides, by camera position."""

    def __init__(self, ik_ok=lambda eye: True, collides=lambda eye: False, roll: float = np.pi / 2):
        self.ik_ok, self.collides, self.roll = ik_ok, collides, roll
        self.ik_targets: list[np.ndarray] = []

    def ik_batch(self, arm, T_targets):
        assert arm == "right"
        T = np.asarray(T_targets)
        self.ik_targets.append(T)
        return np.zeros((len(T), 6)), np.full(len(T), bool(self.ik_ok(T[0, :3, 3])))

    def solve_sensor_pose(self, T_world_cam):
        eye = np.asarray(T_world_cam)[:3, 3]
        if not self.ik_ok(eye) or self.collides(eye):
            return None
        return np.r_[eye, 0.0, 0.0, 0.0]

    def sensor_pose(self, q_right):
        turn = make_pose(rotation_from_euler("z", [self.roll]))
        return look_at(np.asarray(q_right)[:3], np.zeros(3)) @ turn


@pytest.fixture(scope="module")
def real_robot() -> RobotModel:
    return RobotModel.from_config(load_config())


@pytest.fixture(scope="module")
def real_planner(real_robot: RobotModel) -> ViewPlanner:
    return ViewPlanner(load_config(), real_robot)


def _matches(a: np.ndarray, b: np.ndarray) -> bool:
    """Every row of a equals some row of b (and vice versa: same size)."""
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    return len(a) == len(b) and bool(np.all(d.min(axis=1) < 1e-9)) and bool(np.all(d.min(axis=0) < 1e-9))


# --------------------------------------------------------------------------------- polyhedra
@pytest.mark.parametrize("n", sorted(POLYHEDRA))
def test_polyhedron_normals_geometry(n: int) -> None:
    k_nb, angle, order = POLYHEDRA[n]
    v = polyhedron_normals(n)
    assert v.shape == (n, 3)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(v.sum(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(v[0], [0.0, 0.0, 1.0], atol=1e-12)  # a face on top
    G = np.clip(v @ v.T, -1, 1)
    # face-transitive: every face sees the same multiset of angles to the others
    rows = np.sort(np.round(G, 9), axis=1)
    assert np.all(rows == rows[0])
    # each face has k_nb nearest neighbours, all at the polyhedron's neighbour angle
    np.fill_diagonal(G, -2.0)
    nearest = G.max(axis=1)
    np.testing.assert_allclose(np.degrees(np.arccos(nearest)), angle, atol=1e-3)
    assert np.all(np.isclose(G, nearest[:, None], atol=1e-9).sum(axis=1) == k_nb)
    # closed under the rotation by 2 pi / order about every face normal
    for axis in v:
        from scipy.spatial.transform import Rotation

        R = Rotation.from_rotvec(axis * 2 * np.pi / order).as_matrix()
        assert _matches(v @ R.T, v)


def test_polyhedron_bad_face_count() -> None:
    with pytest.raises(ConfigError, match="4, 6, 8, 12, 20"):
        polyhedron_normals(7)


# --------------------------------------------------------------------------------- filters
def _octa_cfg(**kw) -> Config:
    # octahedron: +z, three normals at z = 1/3 (azimuths 60, 180, -60 deg), three at -1/3, -z
    return load_config(**{"views.polyhedron_faces": 8, "views.distances": (0.3, 0.5), **kw})


def test_each_filter_on_a_hand_made_case() -> None:
    # at l = 0.3 the ring is at z = 0.1 < rim 0.06 + margin 0.05; at l = 0.5 it is at 0.167
    arm = FakeArm(ik_ok=lambda e: e[1] < 0.2, collides=lambda e: e[1] < -0.2)
    c = sensor_candidates(_octa_cfg(), arm)
    assert tuple(c.rejected) == FILTERS
    assert c.rejected == {"below_floor": 8, "below_rim": 3, "ik": 1, "collision": 1}
    assert len(c.tried_status) == 16 and c.tried_status.count("kept") == 3 == len(c)
    eyes = c.T_world_cam[:, :3, 3]
    np.testing.assert_allclose(eyes, [[0, 0, 0.3], [0, 0, 0.5], [-0.5 * np.sqrt(8) / 3, 0, 0.5 / 3]],
                               atol=1e-9)
    np.testing.assert_array_equal(c.face, [0, 0, 2])
    np.testing.assert_allclose(c.distance, [0.3, 0.5, 0.5])
    # each pose looks at the centre of the bin's bottom surface
    for T in c.T_world_cam:
        np.testing.assert_allclose(T[:3, 2], -T[:3, 3] / np.linalg.norm(T[:3, 3]), atol=1e-12)
    # the joints and the reached (rolled) pose are the robot's
    np.testing.assert_allclose(c.q_right[:, :3], eyes)
    for T, R in zip(c.T_world_cam, c.T_reached, strict=True):
        np.testing.assert_allclose(R, T @ make_pose(rotation_from_euler("z", [np.pi / 2])), atol=1e-12)
    # IK is asked for every camera roll about the optical axis, smallest turn first
    T_ik = arm.ik_targets[0]
    assert len(T_ik) == load_config().robot.sensor_roll_steps
    np.testing.assert_allclose(T_ik[:, :3, 3], np.broadcast_to(T_ik[0, :3, 3], (len(T_ik), 3)))
    np.testing.assert_allclose(T_ik[:, :3, 2], np.broadcast_to(T_ik[0, :3, 2], (len(T_ik), 3)), atol=1e-12)
    np.testing.assert_allclose(T_ik[0], look_at(T_ik[0, :3, 3], np.zeros(3)), atol=1e-12)


def test_rim_margin_takes_effect() -> None:
    assert sensor_candidates(_octa_cfg(), FakeArm()).rejected["below_rim"] == 3
    c = sensor_candidates(_octa_cfg(**{"views.rim_margin": 0.0}), FakeArm())
    assert c.rejected["below_rim"] == 0 and len(c) == 8
    c = sensor_candidates(_octa_cfg(**{"views.rim_margin": 0.2}), FakeArm())
    assert c.rejected["below_rim"] == 6 and len(c) == 2


def test_no_candidate_left_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="no sensor pose candidate"):
        ViewPlanner(_octa_cfg(), FakeArm(ik_ok=lambda e: False))


def test_distances_are_validated() -> None:
    for bad in ((), (0.5, -0.1), (0.5, 0.5)):
        with pytest.raises(ConfigError, match="distances"):
            load_config(**{"views.distances": bad})
    with pytest.raises(ConfigError, match="rim_margin"):
        load_config(**{"views.rim_margin": -0.01})


def test_real_robot_candidates(real_robot: RobotModel, real_planner: ViewPlanner) -> None:
    c = real_planner.candidates
    # the defaults (icosahedron, 0.45 and 0.55 m): half the directions are below the floor,
    # the right arm reaches the straight-down and two side directions at both distances
    assert c.rejected == {"below_floor": 20, "below_rim": 0, "ik": 13, "collision": 1}
    assert len(c) == 6
    for T, q, R in zip(c.T_world_cam, c.q_right, c.T_reached, strict=True):
        assert not real_robot.in_collision(real_robot.full_q(right=q))
        np.testing.assert_allclose(real_robot.sensor_pose(q), R, atol=1e-9)
        np.testing.assert_allclose(R[:3, 3], T[:3, 3], atol=1e-3)  # same optical centre and axis
        np.testing.assert_allclose(R[:3, 2], T[:3, 2], atol=1e-2)
    # the rejected ones really fail: no collision-free IK, and the collision one has IK solutions
    normals = polyhedron_normals(20)
    tried = [look_at(float(d) * n, np.zeros(3)) for n in normals for d in (0.45, 0.55)]
    for T, status in zip(tried, c.tried_status, strict=True):
        if status in ("ik", "collision"):
            assert real_robot.solve_sensor_pose(T) is None
        if status == "collision":
            rolls = np.stack([T @ make_pose(rotation_from_euler("z", [a]))
                              for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)])
            assert real_robot.ik_batch("right", rolls)[1].any()


def test_deep_bin_preset_keeps_cameras_above_its_rim() -> None:
    # the deep bin's 15 cm walls push the 70-deg side views below rim + margin; the right arm still
    # reaches straight down and the 42-deg views at both distances (binpick robot check says so)
    deep = load_config(**{"bin.preset": "deep"})
    c = sensor_candidates(deep, RobotModel.from_config(deep))
    assert c.rejected["below_rim"] == 12 and len(c) == 4
    assert np.all(c.T_reached[:, 2, 3] >= 0.15 + deep.views.rim_margin - 1e-3)
    tilt = np.degrees(np.arccos(-c.T_reached[:, 2, 2]))
    np.testing.assert_allclose(np.sort(tilt), [0.0, 0.0, 41.8, 41.8], atol=0.5)
    grid = ViewPlanner(deep, FakeArm())._grid0
    assert grid.states.shape[2] == round(0.15 / deep.perception.grid_cell)


# --------------------------------------------------------------------------------- visibility
def test_static_visibility_walls_and_range() -> None:
    cfg = Config()
    g = make_grid(cfg.bin, cfg.perception)
    sc = cfg.sensor
    from binpick.geometry import Intrinsics

    intr = Intrinsics.from_fov(sc.width, sc.height, sc.fov_x_deg, sc.fov_y_deg)
    T = look_at(np.array([0.0, -0.5, 0.3]), np.zeros(3))
    vis = static_visibility(g, T, intr, 0.1, 3.5, rim=0.06)
    near = g.index_of(np.array([[0.0, -0.115, 0.005]]))[0]  # floor cell by the near (-y) wall
    far = g.index_of(np.array([[0.0, 0.115, 0.005]]))[0]
    assert not vis[tuple(near)] and vis[tuple(far)]
    # without walls (rim at the floor) the near cell is visible
    assert static_visibility(g, T, intr, 0.1, 3.5, rim=0.0)[tuple(near)]
    # a camera too close: nothing in range
    assert not static_visibility(g, T, intr, 1.0, 3.5, rim=0.0).any()
    # straight down from 0.5 m: the whole bin in view
    assert static_visibility(g, look_at(np.array([0, 0, 0.5]), np.zeros(3)), intr, 0.35, 3.5, 0.06).all()


def _ico_planner(**kw) -> ViewPlanner:
    """Four candidates at 0.5 m: straight down, then azimuth 60, 180 and -60 deg at 48 deg elevation."""
    cfg = load_config(**{"views.polyhedron_faces": 20, "views.distances": (0.5,), **kw})
    return ViewPlanner(cfg, FakeArm(ik_ok=lambda e: e[2] > 0.3))


def _pocket_grid(planner: ViewPlanner, roof: bool = True) -> OccupancyGrid:
    """Everything FREE but an UNKNOWN pocket near the floor, walled in by OCCUPIED cells on its
    -x, +x and -y sides and (if roof) above: it is open only towards +y."""
    g = make_grid(planner.cfg.bin, planner.cfg.perception)
    s = np.full(g.states.shape, FREE, np.uint8)
    s[16:20, 15:17, 0:2] = UNKNOWN
    s[15, 14:18, 0:4] = OCCUPIED
    s[20, 14:18, 0:4] = OCCUPIED
    s[15:21, 14, 0:4] = OCCUPIED
    if roof:
        s[15:21, 14:17, 3] = OCCUPIED
    return OccupancyGrid(s, g.origin, g.cell)


def test_next_view_sees_the_pocket_from_its_open_side() -> None:
    pl = _ico_planner()
    eyes = pl.candidates.T_reached[:, :3, 3]
    assert len(pl.candidates) == 4 and eyes[1, 1] > 0.2  # candidate 1 looks from +y (and +x)
    grid = _pocket_grid(pl)
    s = pl.scores(grid)
    assert s.dtype == np.int64 and s.shape == (4,)
    assert s[1] > 0 and s[0] == s[2] == s[3] == 0
    ch = pl.next_view(grid)
    assert ch is not None and ch.index == 1 and ch.rule == "occluded" and ch.score == s[1]
    np.testing.assert_allclose(ch.T_world_cam, pl.candidates.T_reached[1])
    # without its roof, the pocket is seen from straight above too: all of it
    open_top = pl.scores(_pocket_grid(pl, roof=False))
    assert open_top[0] == 16 and open_top[0] > s[0]
    # exclude: the next best, and None once nothing is left
    second = pl.next_view(grid, exclude=[1])
    assert second is not None and second.index == 0 and second.score == 0
    assert pl.next_view(grid, exclude=[0, 1, 2, 3]) is None


def test_revealable_separates_what_some_view_sees_from_what_none_can() -> None:
    """The pocket under its roof: only candidate 1 (from +y) sees into it. A cell sealed on every
    side is hidden from all four views: UNKNOWN, but not revealable."""
    pl = _ico_planner()
    grid = _pocket_grid(pl)
    s = grid.states.copy()
    s[3:8, 3:8, 0:3] = OCCUPIED  # a shell two cells out (nearer blockers are seen past)
    s[4:7, 4:7, 0:2] = FREE
    s[5, 5, 0] = UNKNOWN  # sealed in it
    grid = OccupancyGrid(s, grid.origin, grid.cell)
    rev = pl.revealable(grid)
    pocket = np.zeros(s.shape, dtype=bool)
    pocket[16:20, 15:17, 0:2] = True
    assert rev.shape == s.shape and not rev[5, 5, 0] and rev[pocket].sum() == pl.scores(grid)[1]
    assert not rev[s != UNKNOWN].any()
    # once candidate 1 has been used in this pick, nothing in the pocket is revealable any more
    assert not pl.revealable(grid, exclude=[1])[pocket].any()
    assert not pl.revealable(grid, exclude=[0, 1, 2, 3]).any()


def test_focus_looks_at_the_cells_that_matter() -> None:
    """The most UNKNOWN cells overall are seen from straight down (an open UNKNOWN patch); the
    blue cells of the grasp are in the pocket, which only candidate 1 sees: the focus rule takes 1,
    and says no view helps when the cells of interest are hidden from all."""
    pl = _ico_planner()
    grid = _pocket_grid(pl)
    s = grid.states.copy()
    s[24:30, 18:24, 0:2] = UNKNOWN  # an open patch in the +x +y corner: candidate 1 sees it least
    grid = OccupancyGrid(s, grid.origin, grid.cell)
    assert pl.next_view(grid).index != 1
    centres = grid.centers()[16:20, 15:17, 0:2].reshape(-1, 3)
    ch = pl.next_view(grid, focus=centres)
    assert ch is not None and ch.index == 1 and ch.rule == "focus" and ch.score > 0
    assert pl.next_view(grid, exclude=[1], focus=centres) is None


def test_scores_agree_with_predict_visible() -> None:
    pl = _ico_planner(**{"views.blocker_clearance": 0})
    rng = np.random.default_rng(3)
    g = make_grid(pl.cfg.bin, pl.cfg.perception)
    values = np.array([UNKNOWN, FREE, OCCUPIED], np.uint8)
    states = rng.choice(values, size=g.states.shape, p=[0.5, 0.45, 0.05])
    grid = OccupancyGrid(states, g.origin, g.cell)
    s = pl.scores(grid)
    K = pl.intrinsics.K
    sc = pl.cfg.sensor
    for c, T in enumerate(pl.candidates.T_reached):
        vis = predict_visible(grid, T, K, sc.width, sc.height) & pl.static_visible[c]
        assert s[c] == int((vis & (states == UNKNOWN)).sum())
        np.testing.assert_array_equal(pl.visible(grid)[c], vis)
    assert s.min() > 0 and len(set(s.tolist())) > 1


def test_blocker_clearance_takes_effect() -> None:
    """A floor cell with OCCUPIED neighbours above it and on the camera's side: seen past their
    corners with clearance 1 (the default), hidden with 0; an OCCUPIED wall farther away hides it
    in both."""
    strict, default = _ico_planner(**{"views.blocker_clearance": 0}), _ico_planner()
    assert default.cfg.views.blocker_clearance == 1
    cam = 2  # looking from -x, 48 deg down
    assert default.candidates.T_reached[cam, 0, 3] < -0.3
    g = make_grid(default.cfg.bin, default.cfg.perception)
    s = np.full(g.states.shape, FREE, np.uint8)
    s[15, 12, 0] = UNKNOWN
    s[15, 12, 1] = s[14, 12, 1] = s[14, 12, 0] = OCCUPIED
    grid = OccupancyGrid(s, g.origin, g.cell)
    assert strict.scores(grid)[cam] == 0 and default.scores(grid)[cam] == 1
    s2 = s.copy()
    s2[11, :, :] = OCCUPIED
    grid2 = OccupancyGrid(s2, g.origin, g.cell)
    assert strict.scores(grid2)[cam] == 0 and default.scores(grid2)[cam] == 0


def test_bad_queries_are_refused() -> None:
    pl = _ico_planner()
    grid = _pocket_grid(pl)
    with pytest.raises(ViewError, match="candidate indices"):
        pl.next_view(grid, exclude=[4])
    with pytest.raises(ViewError, match="candidate indices"):
        pl.next_view(grid, exclude=[True])
    other = OccupancyGrid(np.zeros((3, 3, 3), np.uint8), np.zeros(3), 0.01)
    with pytest.raises(ViewError, match="not this planner's"):
        pl.scores(other)


# --------------------------------------------------------------------------------- first view
def test_first_view_on_the_empty_bin(real_planner: ViewPlanner) -> None:
    ch = real_planner.first_view()
    c = real_planner.candidates
    assert ch.rule == "first" and 0 <= ch.index < len(c)
    np.testing.assert_allclose(ch.T_world_cam, c.T_reached[ch.index])
    # the whole floor in view, looking straight down from the nearer distance
    assert ch.score == 0
    assert ch.T_world_cam[2, 2] < -0.999 and c.distance[ch.index] == min(c.distance)
    # the side views leave floor cells unseen behind the walls
    bottom = real_planner.static_visible[:, :, :, 0].reshape(len(c), -1)
    side = c.T_world_cam[:, 2, 2] > -0.99
    assert side.any() and np.all(bottom[side].sum(axis=1) < bottom.shape[1])


def test_first_view_prefers_covering_the_floor_over_being_near() -> None:
    # straight down at 0.2 m sees only part of the floor (0.22 x 0.17 m of 0.30 x 0.24 m); 0.5 m sees it all
    cfg = load_config(**{"views.polyhedron_faces": 6, "views.distances": (0.2, 0.5), "sensor.min_range": 0.1})
    pl = ViewPlanner(cfg, FakeArm())
    assert list(pl.candidates.distance) == [0.2, 0.5]
    ch = pl.first_view()
    assert ch.index == 1 and ch.score == 0
    # with only the near one, it is chosen and its score counts the unseen floor cells
    cfg1 = load_config(**{"views.polyhedron_faces": 6, "views.distances": (0.2,), "sensor.min_range": 0.1})
    ch1 = ViewPlanner(cfg1, FakeArm()).first_view()
    assert ch1.index == 0 and 0 < ch1.score < 30 * 24


def test_plot_views_writes_a_png(tmp_path: Path) -> None:
    pl = _ico_planner()
    grid = _pocket_grid(pl)
    chosen = [pl.first_view()]
    nxt = pl.next_view(grid, exclude=[chosen[0].index])
    assert nxt is not None
    out = tmp_path / "figs" / "views.png"
    plot_views(pl, grid, [*chosen, nxt], out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    plot_views(pl, None, [], tmp_path / "bare.png")
    assert (tmp_path / "bare.png").is_file()


def test_fixed_cameras_are_the_candidates_and_the_next_one_is_looked_through() -> None:
    """sensor.mount = "fixed": no view planning, the candidates are the fixed cameras (no arm asked);
    the first view is the one seeing the whole floor, and after it the other camera is the next
    view (a predicted failure looks through it before executing); each pick may use both again."""
    cams = [[0.35, 0.0, 1.52, 1.0, 0.0, 0.0, 0.0],  # 0.6 m above the floor centre, straight down
            [0.2, -0.35, 1.45, *Rotation.from_euler("x", 180 + 40, degrees=True).as_quat()]]
    cfg = load_config(**{"sensor.mount": "fixed", "sensor.T_base_cam": cams})
    arm = FakeArm(ik_ok=lambda eye: False)
    planner = ViewPlanner(cfg, arm)
    assert len(planner.candidates) == 2 and not arm.ik_targets
    np.testing.assert_allclose(planner.candidates.T_world_cam[0][:3, 3], [0.0, 0.0, 0.6], atol=1e-9)
    assert planner.first_view().index == 0
    grid = make_grid(cfg.bin, cfg.perception)
    nxt = planner.next_view(grid, exclude=[0])
    assert nxt is not None and nxt.index == 1
    assert planner.next_view(grid, exclude=[0, 1]) is None

    from binpick.parts import get_part
    from binpick.picking.picker import Picker

    picker = Picker.from_config(cfg, get_part("rect"))
    picker.mark_used(0)
    picker.mark_used(1)
    picker.begin_pick()
    assert picker.used_views == ()  # with fixed cameras a new pick may capture from all of them
