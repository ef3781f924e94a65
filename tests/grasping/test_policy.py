from __future__ import annotations

import numpy as np
import pytest

from binpick.grasping.candidates import bin_prune_mask, make_candidates
from binpick.grasping.discriminator import Discriminator
from binpick.grasping.policy import LearnedPolicy, NaivePolicy, PlanningState
from binpick.grasping.swept import FeatureParams
from binpick.grasping.synthetic import approach_cone_feasible, flat_scene


@pytest.fixture(scope="module")
def scene(small_cfg, rect):
    return flat_scene(rect, small_cfg, np.random.default_rng(4))


def test_naive_policy_picks_the_highest_index_among_feasible(small_cfg, rect, rect_db, scene):
    state = PlanningState(scene.hypotheses, scene.points, scene.grid)
    c = make_candidates(rect_db, scene.hypotheses)
    ok = bin_prune_mask(
        c.T_world_tcp, c.opening, small_cfg.hand, small_cfg.bin, small_cfg.grasping.floor_clearance
    )
    cone = approach_cone_feasible(60.0)
    ok &= cone(c.T_world_tcp, c.opening)
    best_I = c.stability[ok].max()
    res = NaivePolicy(rect_db, rect, small_cfg, cone).plan(state)
    g = res.best
    assert g is not None and g.stability == pytest.approx(best_I)
    assert np.isnan(g.S) and g.feature.shape == (25,) and g.n_b >= 0
    # forbid the best grasps: the policy falls back to the best of the rest
    top = {int(i) for i in np.flatnonzero(ok & (c.stability >= best_I - 1e-12))}
    banned = {tuple(np.round(c.T_world_tcp[i, :3, 3], 9)) for i in top}

    def feasible(T, opening):
        return cone(T, opening) & np.array([tuple(np.round(t[:3, 3], 9)) not in banned for t in T])

    g2 = NaivePolicy(rect_db, rect, small_cfg, feasible)(state)
    rest = ok.copy()
    rest[list(top)] = False
    assert g2 is not None and g2.stability == pytest.approx(c.stability[rest].max())
    assert g2.stability < g.stability
    # nothing feasible: None
    assert NaivePolicy(rect_db, rect, small_cfg, lambda T, opening: np.zeros(len(T), bool))(state) is None
    assert NaivePolicy(rect_db, rect, small_cfg, cone)(PlanningState((), scene.points, None)) is None


def test_learned_policy_scores_and_penalises(small_cfg, rect, rect_db, scene):
    fp = FeatureParams.from_config(small_cfg.grasping, small_cfg.hand)
    rng = np.random.default_rng(0)
    X = rng.poisson(1.0, (30, 25)).astype(float)
    X[:15] += 5  # crowded volumes fail, empty ones succeed
    y = np.r_[np.zeros(15, int), np.ones(15, int)]
    model = Discriminator.train(X, y, small_cfg.discriminator, fp, "rect")
    state = PlanningState(scene.hypotheses, scene.points, scene.grid)
    res = LearnedPolicy(rect_db, rect, small_cfg, approach_cone_feasible(60.0), model).plan(state)
    g = res.best
    assert g is not None
    assert g.score == pytest.approx(g.S - small_cfg.grasping.alpha * g.n_b)
    assert g.predicted_success == (g.score >= small_cfg.discriminator.success_threshold)
    assert g.S == pytest.approx(model.success_probability(g.feature[None])[0])
    assert {"feature", "forest", "penalty", "feasible", "prune", "total"} <= set(res.timings)
    assert res.counts["scored"] > 0
    cmd = g.command(small_cfg.hand.approach_distance)
    assert np.allclose(cmd.T_world_tcp, g.candidate.T_world_tcp) and cmd.opening == g.candidate.opening


def test_naive_policy_with_the_top_target_picks_the_top_most_part(small_cfg, rect, rect_db, scene):
    """naive_target = "top": the highest stability index on the top-most part with a feasible grasp;
    "stability" (the paper's) may choose a buried one."""
    from dataclasses import replace as dc_replace

    from binpick.config import replace as cfg_replace

    cone = approach_cone_feasible(60.0)
    flat = PlanningState(scene.hypotheses, scene.points, scene.grid)
    j = NaivePolicy(rect_db, rect, small_cfg, cone).plan(flat).best.candidate.hypothesis
    for k in [i for i in range(len(scene.hypotheses)) if i != j]:
        T = np.array(scene.hypotheses[k].T_world_obj, dtype=np.float64)
        T[2, 3] += 0.03  # part k rests 30 mm higher than the others
        hyps = tuple(dc_replace(h, T_world_obj=T) if i == k else h for i, h in enumerate(scene.hypotheses))
        state = PlanningState(hyps, scene.points, scene.grid)
        paper = NaivePolicy(rect_db, rect, small_cfg, cone).plan(state).best
        if paper is not None and paper.candidate.hypothesis == j:
            break  # the paper's policy picks another part than the top one
    else:
        raise AssertionError("no part whose raising leaves the paper's choice unchanged")
    top_cfg = cfg_replace(small_cfg, **{"grasping.naive_target": "top"})
    top = NaivePolicy(rect_db, rect, top_cfg, cone).plan(state)
    assert top.best is not None and top.best.candidate.hypothesis == k
    c = make_candidates(rect_db, hyps)
    on_top = (c.hypothesis == k) & cone(c.T_world_tcp, c.opening) & bin_prune_mask(
        c.T_world_tcp, c.opening, top_cfg.hand, top_cfg.bin, top_cfg.grasping.floor_clearance)
    assert top.best.stability == pytest.approx(c.stability[on_top].max())
    assert np.allclose(top.best.candidate.T_world_tcp, c.T_world_tcp[np.flatnonzero(on_top)][
        np.argmax(c.stability[on_top])])

    def not_top(Tq, opening):  # the top part has no feasible grasp: the next one down is picked
        return cone(Tq, opening) & (Tq[:, 2, 3] < T[2, 3] - 0.012)

    g = NaivePolicy(rect_db, rect, top_cfg, not_top)(state)
    assert g is not None and g.candidate.hypothesis != k


#: a cylinder as a 9-part pile left it (seed 0, part 2): lying rolled over its axis, one end 4 mm from the
#: +x wall; every database grasp would take the hand into the wall or the floor
CYL_AT_WALL = np.array([[0.98064, -0.19044, 0.04565, 0.11353], [-0.19583, -0.95362, 0.22861, 0.0694],
                        [0.0, -0.23313, -0.97245, 0.01499], [0.0, 0.0, 0.0, 1.0]])


def test_a_part_against_a_wall_gets_a_turned_grasp_that_lifts_it_in_the_sim_cell():
    from binpick.config import Config, replace
    from binpick.grasping.candidates import robot_feasibility
    from binpick.grasping.database import load_or_build
    from binpick.parts import get_part
    from binpick.robot import shared_robot_model
    from binpick.sim.world import SimWorld
    from binpick.types import ObjectHypothesis

    cfg, cyl = Config(), get_part("cyl")
    T0 = CYL_AT_WALL.copy()
    U, _, Vt = np.linalg.svd(T0[:3, :3])
    T0[:3, :3] = U @ Vt
    db = load_or_build(cyl, cfg.hand, cfg.grasping)
    feasible = robot_feasibility(shared_robot_model(cfg), cfg.hand.approach_distance)
    with SimWorld.from_poses(cfg, cyl, T0[None], settle=0.3) as world:
        T = world.truth.poses()[0]  # the planner is given the settled pose: this tests grasping
        state = PlanningState((ObjectHypothesis("cyl", T, 1.0, 0.0),), np.zeros((0, 3)))
        off = NaivePolicy(db, cyl, replace(cfg, **{"grasping.wall_tilt_max_deg": 0.0}), feasible).plan(state)
        assert off.best is None and off.counts["pruned"] == off.counts["candidates"] == len(db)
        plan = NaivePolicy(db, cyl, cfg, feasible).plan(state)
        assert plan.best is not None and plan.counts["tilted"] > 0 and plan.counts["tilted_feasible"] > 0
        approach = plan.best.candidate.T_world_tcp[:3, 2]
        assert approach[2] < -0.5  # from above, not into the wall
        out = world.robot.execute(plan.best.command(cfg.hand.approach_distance))
        assert out.success, out.reason  # physics: lifted and held


def test_a_block_whose_palm_would_touch_the_deep_bins_wall_gets_a_rolled_grasp_that_lifts_it():
    """A 30-part deep pile left this block 5 mm from the +y wall, long axis 20 deg off the wall's
    normal: every grasp, turned or not, had the 110 mm palm 1-3 mm into the wall; rolled 5-15 deg
    about the fingers' width axis, one clears it, and physics lifts the block."""
    from scipy.spatial.transform import Rotation

    from binpick.config import Config, replace
    from binpick.grasping.candidates import robot_feasibility
    from binpick.grasping.database import load_or_build
    from binpick.parts import get_part
    from binpick.robot import shared_robot_model
    from binpick.sim.world import SimWorld
    from binpick.types import ObjectHypothesis

    cfg, rect = replace(Config(), **{"bin.preset": "deep"}), get_part("rect")
    T0 = np.eye(4)
    T0[:3, :3] = Rotation.from_euler("z", 110, degrees=True).as_matrix()
    T0[:3, 3] = (0.093, 0.082, 0.012)
    db = load_or_build(rect, cfg.hand, cfg.grasping)
    feasible = robot_feasibility(shared_robot_model(cfg), cfg.hand.approach_distance)
    with SimWorld.from_poses(cfg, rect, T0[None], settle=0.3) as world:
        state = PlanningState((ObjectHypothesis("rect", world.truth.poses()[0], 1.0, 0.0),), np.zeros((0, 3)))
        off = NaivePolicy(db, rect, replace(cfg, **{"grasping.wall_roll_max_deg": 0.0}), feasible).plan(state)
        assert off.best is None and off.counts["tilted"] > 0 and off.counts["tilted_feasible"] == 0
        plan = NaivePolicy(db, rect, cfg, feasible).plan(state)
        assert plan.best is not None
        R = plan.best.candidate.T_world_tcp[:3, :3]
        assert 4.0 < np.degrees(np.arcsin(abs(R[2, 1]))) < 16.0  # the closing axis leans 5-15 deg
        out = world.robot.execute(plan.best.command(cfg.hand.approach_distance))
        assert out.success, out.reason  # physics: lifted and held


def test_a_part_in_a_corner_stops_with_its_pose_and_wall():
    from binpick.config import Config
    from binpick.experiments.demo import no_grasp_reason
    from binpick.grasping.database import load_or_build
    from binpick.parts import get_part
    from binpick.types import ObjectHypothesis

    cfg, rect = Config(), get_part("rect")
    hx, hy = cfg.bin.inner_size[0] / 2, cfg.bin.inner_size[1] / 2
    T = np.eye(4)
    T[:3, 3] = [hx - 0.001 - 0.03, hy - 0.001 - 0.015, 0.01]  # 1 mm from the +x and +y walls
    db = load_or_build(rect, cfg.hand, cfg.grasping)
    state = PlanningState((ObjectHypothesis("rect", T, 1.0, 0.0),), np.zeros((0, 3)))
    plan = NaivePolicy(db, rect, cfg, approach_cone_feasible(90.0)).plan(state)
    assert plan.best is None  # no grasp, turned or not, keeps the hand out of the walls
    assert plan.counts["tilted"] > len(db) and plan.counts["tilted_feasible"] == 0
    why = no_grasp_reason(plan.counts, state.hypotheses, rect, cfg)
    assert why.startswith(f"of {len(db)} candidates, {len(db)} would take the hand into the bin's wall")
    assert f"of {plan.counts['tilted']} turned to lean away from a wall" in why
    assert "part 0 at (119, 104, 10) mm, rotated (0, 0, 0) deg, 1 mm from the +x wall" in why


class _Constant:
    """A discriminator stand-in: the same S for every candidate."""

    def __init__(self, s: float) -> None:
        self.s = s

    def success_probability(self, X):
        return np.full(len(X), self.s)


def test_a_success_by_less_than_the_confident_margin_names_cells_to_look_at(small_cfg, rect, rect_db, scene):
    """Nothing of the grid is known and every cell could be revealed: S 0.9 less the penalty on the
    blue cells is a predicted success, but by less than a margin of 0.3; with the margin the
    candidates that revealing would make sure of, and their cells, are named; without it, none."""
    from binpick.config import replace
    from binpick.types import UNKNOWN, OccupancyGrid

    grid = scene.grid
    unknown = OccupancyGrid(np.full(grid.states.shape, UNKNOWN, dtype=np.uint8), grid.origin, grid.cell)
    state = PlanningState(scene.hypotheses, scene.points, unknown,
                          revealable=np.ones(grid.states.shape, dtype=bool))
    cfg = replace(small_cfg, **{"grasping.alpha": 0.002, "grasping.alpha_hidden": 0.002})
    plain = LearnedPolicy(rect_db, rect, cfg, approach_cone_feasible(60.0), _Constant(0.9)).plan(state)
    g = plain.best
    assert g is not None and g.predicted_success and g.n_r == g.n_b > 0 and g.score < 0.8
    assert plain.rescuable == () and len(plain.focus) == 0
    cfg_m = replace(cfg, **{"views.confident_margin": 0.3})
    sure = LearnedPolicy(rect_db, rect, cfg_m, approach_cone_feasible(60.0), _Constant(0.9)).plan(state)
    assert sure.best is not None and sure.best.score == pytest.approx(g.score)  # the same choice
    assert len(sure.rescuable) > 0 and len(sure.focus) > 0
