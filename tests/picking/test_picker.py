"""The Picker needs nothing but the faces: a fake Sensor/Robot pair (Open3D ray casting, no MuJoCo)
drives ``pick_once``; the loop's view budget, predicted-failure handling and records."""

from __future__ import annotations

import numpy as np
import pytest
import raycast_scenes as rs

from binpick.config import Config, replace
from binpick.errors import BinPickError
from binpick.parts import get_part
from binpick.picking import Picker
from binpick.types import DepthFrame, GraspCommand, PickOutcome


class FakeCell:
    """A Sensor and a Robot over a list of part poses: capture ray-casts them (with noise); execute
    removes the part nearest the grasp and reports success. No simulator anywhere."""

    def __init__(self, cfg: Config, part, poses, seed: int = 0) -> None:
        self.cfg, self.part, self.poses = cfg, part, list(poses)
        self.rng = np.random.default_rng(seed)
        self.moves: list[np.ndarray] = []
        self.executed: list[GraspCommand] = []
        self.parked = 0

    def capture(self, T_world_cam) -> DepthFrame:
        return rs.add_noise(rs.render(self.cfg, self.part, self.poses, T_world_cam), self.rng)

    def move_sensor(self, T_world_cam):
        self.moves.append(np.asarray(T_world_cam))
        return np.asarray(T_world_cam, dtype=np.float64)

    def park(self) -> None:
        self.parked += 1

    def execute(self, grasp: GraspCommand) -> PickOutcome:
        self.executed.append(grasp)
        d = [np.linalg.norm(P[:3, 3] - grasp.T_world_tcp[:3, 3]) for P in self.poses]
        self.poses.pop(int(np.argmin(d)))
        return PickOutcome(success=True, finger_contact=False, reason="fake: removed")


class FixedForest:
    """A discriminator stand-in predicting S for every candidate; S may change per call."""

    def __init__(self, values):
        self.values = list(values)
        self.calls = 0

    def success_probability(self, X):
        v = self.values[min(self.calls, len(self.values) - 1)]
        self.calls += 1
        return np.full(len(X), float(v))


@pytest.fixture(scope="module")
def scene():
    cfg = replace(Config(), **{"scene.count": 4, "grasping.alpha": 0.0, "views.on_failure": "execute"})
    part = get_part("rect")
    poses = rs.make_layout(part, np.random.default_rng(3), count=4)
    return cfg, part, poses


def _picker(cfg, part, forest=None, **kw) -> Picker:
    p = Picker.from_config(cfg, part, None, **kw)
    if forest is not None:  # the learned policy with a stand-in discriminator
        from binpick.grasping.policy import LearnedPolicy

        naive = p.policy
        p.policy = LearnedPolicy(naive.db, part, cfg, naive.feasible, forest)  # type: ignore[attr-defined]
    return p


def test_fake_faces_clear_a_bin(scene):
    cfg, part, poses = scene
    cell = FakeCell(cfg, part, poses)
    with _picker(cfg, part) as picker:
        recs = []
        for _ in range(6):
            if not cell.poses:
                break
            recs.append(picker.pick_once(cell, cell))
    assert not cell.poses and len(recs) == 4
    assert all(r.success and len(r.views) == 1 and r.views[0].detected >= 1 for r in recs)
    assert cell.parked == 4 and len(cell.moves) == 4
    assert all(r.views[0].rule == "first" for r in recs)  # every pick starts from the first-trial pose
    f = recs[0].views[0].funnel
    assert f["subset_size"] >= f["ik_feasible"] >= f["predicted_success"] >= 1


def test_paper_rule_for_the_first_view_of_later_picks(scene):
    cfg, part, poses = scene
    cfg = replace(cfg, **{"views.pick_first_view": "occluded"})
    cell = FakeCell(cfg, part, poses)
    with _picker(cfg, part) as picker:
        recs = [picker.pick_once(cell, cell) for _ in range(2)]
    assert recs[0].views[0].rule == "first" and recs[1].views[0].rule == "occluded"


def test_loop_stops_at_max_views_and_executes_a_predicted_failure(scene):
    cfg, part, poses = scene
    cfg = replace(cfg, **{"views.next_view_rule": "occluded"})  # the paper's rule: look again anyway
    cell = FakeCell(cfg, part, poses)
    with _picker(cfg, part, FixedForest([0.2]), max_views=3) as picker:
        rec = picker.pick_once(cell, cell)
    assert len(rec.views) == 3 and len(cell.moves) == 3
    assert not rec.predicted_success and rec.initially_predicted_failure and not rec.rescued
    assert rec.executed is not None and len(cell.executed) == 1
    assert all(v.S == pytest.approx(0.2) and not v.predicted_success for v in rec.views)
    poses_seen = np.array([v.T_world_cam[:3, 3] for v in rec.views])
    assert len({tuple(np.round(p, 4)) for p in poses_seen}) == 3  # three different sensor poses


def test_no_second_look_when_no_view_could_change_the_verdict(scene):
    """The forest predicts failure everywhere: no candidate's blue cells, seen free, would make it a
    predicted success, so looking again is pointless and the Picker decides after one view."""
    cfg, part, poses = scene
    cell = FakeCell(cfg, part, poses)
    with _picker(cfg, part, FixedForest([0.2]), max_views=3) as picker:
        rec = picker.pick_once(cell, cell)
    assert len(rec.views) == 1 and rec.rounds[0].next_view is None and rec.rounds[0].plan.rescuable == ()
    assert rec.executed is not None  # on_failure "execute" (the default): executed, recorded as such
    with _picker(cfg, part, FixedForest([0.2]), max_views=3, on_failure="attention") as picker:
        cell = FakeCell(cfg, part, poses)
        rec = picker.pick_once(cell, cell)
    assert rec.executed is None and cell.executed == [] and rec.stop.startswith("bin needs attention")
    assert "S 0.20" in rec.stop


def test_skip_mode_executes_nothing(scene):
    cfg, part, poses = scene
    cfg = replace(cfg, **{"views.next_view_rule": "occluded"})
    cell = FakeCell(cfg, part, poses)
    with _picker(cfg, part, FixedForest([0.2]), max_views=2, on_failure="skip") as picker:
        rec = picker.pick_once(cell, cell)
    assert len(rec.views) == 2 and rec.executed is None and rec.outcome is None
    assert cell.executed == [] and rec.stop == "predicted failure (skipped)"


def test_a_later_view_rescues_a_predicted_failure(scene):
    cfg, part, poses = scene
    cfg = replace(cfg, **{"grasping.subsets": 1, "views.next_view_rule": "occluded"})  # one forest call
    cell = FakeCell(cfg, part, poses)
    with _picker(cfg, part, FixedForest([0.3, 0.9])) as picker:
        rec = picker.pick_once(cell, cell)
    assert len(rec.views) == 2 and rec.rescued and rec.success
    assert rec.views[0].S == pytest.approx(0.3) and rec.views[1].S == pytest.approx(0.9)
    assert rec.views[1].rule == "occluded"


def test_bad_options_are_refused(scene):
    cfg, part, _ = scene
    with pytest.raises(BinPickError, match="max_views"):
        Picker.from_config(cfg, part, max_views=0)
    with pytest.raises(BinPickError, match="on_failure"):
        Picker.from_config(cfg, part, on_failure="maybe")  # type: ignore[arg-type]


class StallingCell(FakeCell):
    """Every grasp stalls: nothing moves, the pick fails."""

    def execute(self, grasp: GraspCommand) -> PickOutcome:
        self.executed.append(grasp)
        return PickOutcome(success=False, finger_contact=True, reason="fake: stalled")


def test_a_failed_grasp_is_not_tried_again_on_a_part_that_did_not_move(scene):
    cfg, part, poses = scene
    poses = poses[:1]  # one part: the planner's best grasp is the same every time it looks
    cell = StallingCell(cfg, part, poses)
    with _picker(cfg, part) as picker:
        for _ in range(3):
            picker.pick_once(cell, cell)
        assert len(picker.failed_grasps) == 3
        picker.reset()  # a new bin forgets them
        assert picker.failed_grasps == []
    T = np.array([g.T_world_tcp for g in cell.executed])
    for i in range(3):
        for j in range(i):
            moved = np.linalg.norm(T[i, :3, 3] - T[j, :3, 3])
            turned = np.degrees(np.arccos(np.clip((np.trace(T[i, :3, :3].T @ T[j, :3, :3]) - 1) / 2, -1, 1)))
            assert moved > cfg.grasping.retry_distance or turned > cfg.grasping.retry_angle_deg
    # with retries allowed, the planner sees the same bin and chooses the same grasp again
    free = replace(cfg, **{"grasping.retry_distance": 0.0})
    again = StallingCell(free, part, poses)
    with _picker(free, part) as picker:
        for _ in range(2):
            picker.pick_once(again, again)
    a, b = again.executed
    assert np.linalg.norm(a.T_world_tcp[:3, 3] - b.T_world_tcp[:3, 3]) < 0.003


def test_near_failed_matches_position_and_orientation():
    from binpick.grasping.policy import near_failed

    F = np.eye(4)[None]
    T = np.repeat(np.eye(4)[None], 4, axis=0)
    T[1, :3, 3] = [0.004, 0, 0]  # 4 mm away: near
    T[2, :3, 3] = [0.006, 0, 0]  # 6 mm: not
    c, s = np.cos(np.radians(20)), np.sin(np.radians(20))
    T[3, :3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]  # turned 20 deg: not
    assert near_failed(T, F, 0.005, 10.0).tolist() == [True, True, False, False]
    assert not near_failed(T, np.zeros((0, 4, 4)), 0.005, 10.0).any()
    assert not near_failed(T, F, 0.0, 10.0).any()


def test_parts_beyond_max_objects_are_posed_when_the_first_hold_no_success(scene):
    cfg, part, poses = scene
    cfg = replace(cfg, **{"perception.max_objects": 1, "grasping.subsets": 1})
    cell = FakeCell(cfg, part, poses)
    forest = FixedForest([0.2, 0.9])  # the first part posed: failure; once all are posed: success
    with _picker(cfg, part, forest, max_views=1) as picker:
        rec = picker.pick_once(cell, cell)
    assert len(rec.views) == 1 and rec.predicted_success and rec.views[0].detected == 4
    assert rec.rounds[0].perception.deferred == 0 and "perception.pose_deferred" in rec.rounds[0].timings


class LateCell(FakeCell):
    """The first ``hidden`` captures see an empty bin (the parts hidden from there)."""

    def __init__(self, *a, hidden: int = 2, **kw) -> None:
        super().__init__(*a, **kw)
        self.hidden, self.captures = hidden, 0

    def capture(self, T_world_cam) -> DepthFrame:
        self.captures += 1
        if self.captures <= self.hidden:
            return rs.add_noise(rs.render(self.cfg, self.part, [], T_world_cam), self.rng)
        return super().capture(T_world_cam)


def test_no_part_seen_looks_from_the_other_poses_before_giving_up(scene):
    cfg, part, poses = scene
    cell = LateCell(cfg, part, poses, hidden=2)
    with _picker(cfg, part, max_views=2) as picker:  # beyond max_views, up to max_search_views
        rec = picker.pick_once(cell, cell)
    assert len(rec.views) == 3 and rec.executed is not None and rec.success
    assert [v.detected for v in rec.views][:2] == [0, 0]
    for kw, views in (({"views.max_search_views": 2}, 2), ({}, 1)):  # max_views 1: exactly one view
        cell = LateCell(cfg, part, poses, hidden=2)
        with _picker(replace(cfg, **kw), part, max_views=2 if kw else 1) as picker:
            rec = picker.pick_once(cell, cell)
        assert len(rec.views) == views and rec.executed is None and rec.stop == "no part seen"


def test_a_success_by_a_small_margin_looks_again_while_views_are_left(scene):
    """With views.confident_margin, a round whose best grasp clears the threshold by less than the
    margin, with a view that could make sure of a candidate, captures again; the last view (or no
    such view, or a clear success) executes. Margin 0 is the paper's: execute any success."""
    from binpick.grasping.candidates import GraspCandidate
    from binpick.grasping.policy import PlanResult, ScoredGrasp
    from binpick.picking.records import PlanRound
    from binpick.views import ViewChoice

    cfg, part, _ = scene

    def rnd(score: float, view: bool) -> PlanRound:
        c = GraspCandidate(np.eye(4), 0.04, 0.03, 1.0, 0, 0)
        g = ScoredGrasp(c, score, 2, score, np.zeros(25), score >= 0.5, 2)
        v = ViewChoice(1, np.eye(4), 3, "focus") if view else None
        return PlanRound(None, None, PlanResult(g), v, {})  # type: ignore[arg-type]

    with _picker(replace(cfg, **{"views.confident_margin": 0.2}), part, max_views=3) as picker:
        assert picker.next_action(rnd(0.55, True), 1) == "capture"
        assert picker.next_action(rnd(0.55, True), 3) == "execute"  # the last view decides
        assert picker.next_action(rnd(0.55, False), 1) == "execute"  # no view could make sure
        assert picker.next_action(rnd(0.75, True), 1) == "execute"  # sure enough
    with _picker(cfg, part, max_views=3) as picker:
        assert picker.next_action(rnd(0.55, True), 1) == "execute"


class PushCell(FakeCell):
    """A FakeCell that can push too (a binpick.faces.Pusher): the part nearest a finger width ahead
    of the start slides 80 % of the stroke along the direction."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.pushed: list = []

    def push(self, cmd):
        from binpick.types import PushOutcome

        self.pushed.append(cmd)
        ahead = cmd.T_world_tcp[:3, 3] + 0.02 * cmd.direction
        i = int(np.argmin([np.linalg.norm((P[:3, 3] - ahead)[:2]) for P in self.poses]))
        P = self.poses[i].copy()
        P[:3, 3] += 0.8 * cmd.distance * cmd.direction
        self.poses[i] = P
        return PushOutcome(valid=True, reason="fake: slid")


def test_push_instead_of_executing_a_predicted_failure(scene):
    """The forest predicts failure everywhere: with on_failure 'push' the Picker pushes the best
    grasp's part, forgets what it saw, looks again from the first-trial pose, and after
    views.max_pushes pushes executes the best predicted failure (the bin still gets cleared)."""
    cfg, part, poses = scene
    cfg = replace(cfg, **{"views.max_pushes": 1})
    cell = PushCell(cfg, part, poses)
    with _picker(cfg, part, FixedForest([0.2]), max_views=3, on_failure="push") as picker:
        rec = picker.pick_once(cell, cell)
        frames = picker.perceiver.frames
    assert len(cell.pushed) == 1 and len(rec.pushes) == 1
    push = rec.pushes[0]
    assert push.trigger == "predicted failure" and push.outcome.valid and len(push.views) == 1
    assert 0 <= push.choice.hypothesis < push.views[0].detected
    assert rec.executed is not None and len(cell.executed) == 1 and not rec.predicted_success  # fallback
    assert rec.attempted and rec.views[0].rule == "first" and len(rec.views) == 1  # a fresh look
    assert frames == 1  # the merged memory was reset after the push: it holds the new capture only
    d = rec.as_dict()
    assert len(d["pushes"]) == 1 and d["pushes"][0]["outcome"]["reason"] == "fake: slid"
    import json

    json.dumps(d)  # picks.json can hold it
    with _picker(cfg, part, FixedForest([0.2]), max_views=3) as picker:  # "execute": no push
        cell = PushCell(cfg, part, poses)
        rec = picker.pick_once(cell, cell)
    assert cell.pushed == [] and rec.pushes == () and rec.executed is not None


def test_push_when_no_grasp_is_feasible(scene):
    """Every grasp is infeasible (e.g. every part against a wall): with 'push' the Picker pushes one
    of the parts it sees and looks again; with nothing feasible after max_pushes it stops."""
    cfg, part, poses = scene
    cfg = replace(cfg, **{"views.max_pushes": 2, "views.max_search_views": 1})
    cell = PushCell(cfg, part, poses)
    with _picker(cfg, part, on_failure="push") as picker:
        from binpick.grasping.policy import NaivePolicy

        db = picker.policy.db  # type: ignore[attr-defined]
        picker.policy = NaivePolicy(db, part, cfg, lambda T, o: np.zeros(len(T), dtype=bool))
        rec = picker.pick_once(cell, cell)
    assert len(rec.pushes) == 2 and all(p.trigger == "no feasible grasp" for p in rec.pushes)
    assert rec.executed is None and rec.stop == "no feasible grasp" and cell.executed == []


def test_push_is_refused_for_a_robot_that_cannot_push(scene):
    cfg, part, poses = scene
    cell = FakeCell(cfg, part, poses)
    with _picker(cfg, part, FixedForest([0.2]), on_failure="push") as picker:
        with pytest.raises(BinPickError, match="push"):
            picker.pick_once(cell, cell)
    assert cell.moves == [] and cell.executed == []  # refused before anything moved


class VanishCell(PushCell):
    """Only the first capture of a pick shows the parts (a wall hides them from the others)."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.captures = 0

    def capture(self, T_world_cam) -> DepthFrame:
        self.captures += 1
        if self.captures > 1:
            return rs.add_noise(rs.render(self.cfg, self.part, [], T_world_cam), self.rng)
        return super().capture(T_world_cam)

    def push(self, cmd):
        self.captures = 0  # the pick starts over
        return super().push(cmd)


@pytest.mark.parametrize("on_failure", ["execute", "push"])
def test_search_views_that_lose_the_parts_do_not_end_the_pick_on_no_part_seen(scene, on_failure):
    """The first view finds parts but no feasible grasp; the search views that follow see nothing.
    The pick ends on what the first view saw ("no feasible grasp", not "no part seen"), and with
    'push' it pushes one of those parts."""
    cfg, part, poses = scene
    cfg = replace(cfg, **{"views.max_pushes": 1, "views.max_search_views": 3})
    cell = VanishCell(cfg, part, poses)
    with _picker(cfg, part, max_views=3, on_failure=on_failure) as picker:
        from binpick.grasping.policy import NaivePolicy

        db = picker.policy.db  # type: ignore[attr-defined]
        picker.policy = NaivePolicy(db, part, cfg, lambda T, o: np.zeros(len(T), dtype=bool))
        rec = picker.pick_once(cell, cell)
    assert rec.executed is None and rec.stop == "no feasible grasp"
    assert len(rec.pushes) == (1 if on_failure == "push" else 0)
    if rec.pushes:
        assert len(rec.pushes[0].views) == 3 and rec.pushes[0].trigger == "no feasible grasp"
