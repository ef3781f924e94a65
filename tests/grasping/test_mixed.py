"""MixedPolicy: one policy per kind on the parts identified as it, the best plan kept."""

from __future__ import annotations

import numpy as np

from binpick.config import Config
from binpick.grasping.candidates import GraspCandidate
from binpick.grasping.mixed import MixedPolicy
from binpick.grasping.policy import PlanningState, PlanResult, ScoredGrasp
from binpick.parts import get_part
from binpick.types import ObjectHypothesis


def _hyp(kind: str, x: float, z: float = 0.01) -> ObjectHypothesis:
    T = np.eye(4)
    T[:3, 3] = (x, 0.0, z)
    return ObjectHypothesis(kind, T, 0.95, 0.001)


class _Fake:
    """A kind's policy: grasps its last hypothesis with score ``score``; records what it was given."""

    def __init__(self, score: float | None, success: bool = True):
        self.score, self.success = score, success
        self.seen: list[tuple[str, ...]] = []

    def plan(self, state: PlanningState) -> PlanResult:
        self.seen.append(tuple(h.part for h in state.hypotheses))
        counts = {"candidates": 10 * len(state.hypotheses), "pruned": 1, "checked": 2, "feasible": 1}
        if self.score is None:
            return PlanResult(None, counts)
        j = len(state.hypotheses) - 1
        c = GraspCandidate(state.hypotheses[j].T_world_obj.copy(), 0.04, 0.03, 0.5, 0, j)
        return PlanResult(ScoredGrasp(c, self.score, 0, self.score, np.zeros(25), self.success), counts)


def _policy(rect: _Fake, cyl: _Fake, learned: bool = True) -> MixedPolicy:
    return MixedPolicy({"rect": rect, "cyl": cyl}, {"rect": get_part("rect"), "cyl": get_part("cyl")},
                       Config(), learned=learned)


HYPS = (_hyp("cyl", 0.0), _hyp("rect", 0.05), _hyp("cyl", 0.10), _hyp("rect", -0.05))


def test_each_kind_plans_on_its_own_parts_and_the_index_refers_to_all():
    rect, cyl = _Fake(0.6), _Fake(0.8)
    res = _policy(rect, cyl).plan(PlanningState(HYPS, np.zeros((0, 3))))
    assert rect.seen == [("rect", "rect")] and cyl.seen == [("cyl", "cyl")]
    assert res.best is not None and res.best.score == 0.8
    assert res.best.candidate.hypothesis == 2  # cyl's second part: index 2 of the whole state
    assert res.counts["candidates"] == 40  # counted over both kinds


def test_a_predicted_success_beats_a_higher_scored_failure_and_none_is_skipped():
    res = _policy(_Fake(0.9, success=False), _Fake(0.6)).plan(PlanningState(HYPS, np.zeros((0, 3))))
    assert res.best is not None and res.best.score == 0.6
    assert HYPS[res.best.candidate.hypothesis].part == "cyl"
    res = _policy(_Fake(None), _Fake(0.3, success=False)).plan(PlanningState(HYPS, np.zeros((0, 3))))
    assert res.best is not None and HYPS[res.best.candidate.hypothesis].part == "cyl"
    res = _policy(_Fake(None), _Fake(None)).plan(PlanningState(HYPS, np.zeros((0, 3))))
    assert res.best is None and res.counts["feasible"] == 2


def test_the_naive_top_rule_takes_the_topmost_part_of_any_kind():
    from binpick.config import replace

    hyps = (_hyp("rect", 0.0, z=0.01), _hyp("cyl", 0.1, z=0.05))  # the cylinder lies on top
    policy = MixedPolicy({"rect": _Fake(0.9), "cyl": _Fake(0.1)},
                         {"rect": get_part("rect"), "cyl": get_part("cyl")},
                         replace(Config(), **{"grasping.naive_target": "top"}), learned=False)
    res = policy.plan(PlanningState(hyps, np.zeros((0, 3))))
    assert res.best is not None and hyps[res.best.candidate.hypothesis].part == "cyl"


def test_no_hypotheses_asks_one_kinds_policy():
    rect, cyl = _Fake(None), _Fake(None)
    res = _policy(rect, cyl).plan(PlanningState((), np.zeros((0, 3))))
    assert res.best is None and rect.seen == [()]
