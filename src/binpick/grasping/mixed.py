"""Grasp planning in a mixed bin: one policy per kind of part, each on the parts identified as it.

:class:`MixedPolicy` splits a planning state's hypotheses by the kind perception identified
(``ObjectHypothesis.part``), lets each kind's own policy (its grasp database, its discriminator:
one forest per kind) plan on that kind's parts, with the whole merged cloud as obstacles, and
keeps the best plan: a predicted success before a predicted failure, then the higher score (the
learned policies' ``S - alpha * n_b``; the naive policy's stability index, or with
``grasping.naive_target = "top"`` the top-most part). The chosen grasp's hypothesis index refers
to the whole state's hypotheses again.

Why one forest per kind and not one pooled forest: the swept-volume feature counts the points in
the hand's path and says nothing of the part held, while how well a neighbour's points in the
path are tolerated depends on the part (a cylinder rolls off a finger that a box's flat face
holds); each kind's forest is the one its single-kind bins trained, the paper's procedure
unchanged, and a new kind needs no retraining of the others.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from binpick.config import Config
from binpick.grasping.candidates import GraspCandidate
from binpick.grasping.policy import PlanningState, PlanResult, Policy, ScoredGrasp, sure_threshold, top_height
from binpick.parts import Part


def _remap(c: GraspCandidate, index: list[int]) -> GraspCandidate:
    return replace(c, hypothesis=int(index[c.hypothesis]))


class MixedPolicy:
    """One :class:`~binpick.grasping.policy.Policy` per kind (``policies``: part name -> policy,
    ``parts``: part name -> Part); see the module doc."""

    def __init__(self, policies: Mapping[str, Policy], parts: Mapping[str, Part], cfg: Config,
                 learned: bool) -> None:
        self.policies = dict(policies)
        self.parts = dict(parts)
        self.cfg = cfg
        self.learned = learned

    def _key(self, best: ScoredGrasp, state: PlanningState) -> tuple[float, float]:
        if not self.learned and self.cfg.grasping.naive_target == "top":
            h = state.hypotheses[best.candidate.hypothesis]
            return 1.0, top_height(self.parts[h.part], h)
        return float(best.predicted_success), float(best.score)

    def plan(self, state: PlanningState) -> PlanResult:
        t0 = time.perf_counter()
        hyps = state.hypotheses
        plans: list[tuple[list[int], PlanResult]] = []
        for kind, policy in self.policies.items():
            index = [j for j, h in enumerate(hyps) if h.part == kind]
            if index:
                plans.append((index, policy.plan(replace(state, hypotheses=tuple(hyps[j] for j in index)))))
        if not plans:  # nothing posed: any kind's policy says so in its own terms
            return next(iter(self.policies.values())).plan(state)
        counts: dict[str, int] = {}
        timings: dict[str, float] = {}
        for _, r in plans:
            for k, v in r.counts.items():
                counts[k] = counts.get(k, 0) + v
            for k, t in r.timings.items():
                timings[k] = timings.get(k, 0.0) + t
        chosen: tuple[tuple[float, float], ScoredGrasp, PlanResult] | None = None
        for index, r in plans:
            if r.best is None:
                continue
            best = replace(r.best, candidate=_remap(r.best.candidate, index))
            key = self._key(best, state)
            if chosen is None or key > chosen[0]:
                chosen = (key, best, r)
        rescuable = tuple(_remap(c, index) for index, r in plans for c in r.rescuable)
        focus = np.unique(np.vstack([r.focus for _, r in plans]), axis=0)
        timings["total"] = time.perf_counter() - t0
        if chosen is None:
            return PlanResult(None, counts, timings, -1, {}, rescuable, focus)
        _, best, r = chosen
        if not best.score < sure_threshold(self.cfg):  # LearnedPolicy's rule: no view need question it
            rescuable, focus = (), np.zeros((0, 3))
        return PlanResult(best, counts, timings, r.subset, r.funnel, rescuable, focus)

    def __call__(self, state: PlanningState) -> ScoredGrasp | None:
        return self.plan(state).best
