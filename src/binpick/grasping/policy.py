"""Grasp policies as plain callables: ``policy(state) -> ScoredGrasp | None``.

* :class:`NaivePolicy`, the paper's training-data policy: among the feasible candidates, the one
  with the highest stability index; no discriminator, no contact avoidance. Its feature and
  ``n_b`` are still computed for the chosen grasp (they are the training data).
* :class:`LearnedPolicy`: the paper's procedure: subsets best first; feasible candidates get the
  swept-volume feature, the discriminator's ``S`` and the occlusion penalty,
  ``score = S - alpha * n_b``; the walk stops at the first subset holding a predicted success
  (``score >= success_threshold``) and returns its best-scored candidate.

``policy.plan(state)`` returns a :class:`PlanResult` with the counts and stage timings as well.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from binpick.config import Config
from binpick.geometry import FloatArray
from binpick.grasping.candidates import (
    Candidates,
    Feasibility,
    GraspCandidate,
    SubsetScores,
    WalkResult,
    make_candidates,
    walk_subsets,
)
from binpick.grasping.database import GraspDatabase
from binpick.grasping.discriminator import Discriminator
from binpick.grasping.penalty import OcclusionPenalty
from binpick.grasping.swept import FeatureParams, SweptFeaturizer
from binpick.parts import Part
from binpick.types import GraspCommand, ObjectHypothesis, OccupancyGrid


@dataclass(frozen=True)
class PlanningState:
    """What the planner sees: pose hypotheses, the merged cloud and the occupancy grid, and the
    grasps that already failed in this bin.

    points: ``(P, 3)`` merged cloud, world frame, metres. grid: None = no penalty (n_b = 0).
    failed: ``(K, 4, 4)`` TCP poses of executed grasps that failed; candidates near one of them
    (``grasping.retry_distance`` / ``retry_angle_deg``) count as infeasible.
    revealable: ``(X, Y, Z)`` grid cells a sensor pose not yet used in this pick could reveal
    (:meth:`binpick.views.ViewPlanner.revealable`); None: every UNKNOWN cell counts as revealable.
    """

    hypotheses: tuple[ObjectHypothesis, ...]
    points: FloatArray
    grid: OccupancyGrid | None = None
    failed: FloatArray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    revealable: NDArray[np.bool_] | None = None


def near_failed(T_world_tcp: FloatArray, failed: FloatArray, distance: float, angle_deg: float) -> np.ndarray:
    """``(N,) bool``: candidates ``T_world_tcp (N, 4, 4)`` whose TCP lies within ``distance`` (m) and
    ``angle_deg`` of one of the ``failed (K, 4, 4)`` TCP poses (none when K = 0 or distance = 0)."""
    T = np.asarray(T_world_tcp, dtype=np.float64).reshape(-1, 4, 4)
    F = np.asarray(failed, dtype=np.float64).reshape(-1, 4, 4)
    if len(F) == 0 or len(T) == 0 or distance <= 0:
        return np.zeros(len(T), dtype=bool)
    close = np.linalg.norm(T[:, None, :3, 3] - F[None, :, :3, 3], axis=2) <= distance  # (N, K)
    # rotation angle of R_f^T R: trace = 1 + 2 cos(angle)
    tr = np.einsum("nab,kab->nk", T[:, :3, :3], F[:, :3, :3])
    turned = np.arccos(np.clip((tr - 1) / 2, -1, 1)) <= np.radians(angle_deg)
    return np.asarray((close & turned).any(axis=1))


def _avoiding(feasible: Feasibility, state: PlanningState, cfg: Config) -> Feasibility:
    """``feasible`` with the candidates near a failed grasp of ``state`` removed."""
    if len(state.failed) == 0 or cfg.grasping.retry_distance <= 0:
        return feasible

    def check(T: FloatArray, opening: FloatArray) -> np.ndarray:
        # the cheap test first: a candidate near a failed grasp needs no IK
        ok = ~near_failed(T, state.failed, cfg.grasping.retry_distance, cfg.grasping.retry_angle_deg)
        if ok.any():
            ok[ok] = np.asarray(feasible(T[ok], opening[ok]), dtype=bool)
        return ok

    return check


@dataclass(frozen=True)
class ScoredGrasp:
    """A chosen grasp with what the planner thought of it.

    S: predicted success rate (nan for the naive policy); n_b: blue cells; score: S - alpha*n_b
    (``S - alpha * n_r - alpha_hidden * (n_b - n_r)`` with a revealable mask; the stability index
    for the naive policy); feature: ``(b_y*b_z,)`` counts; predicted_success: score >= threshold
    (always True for the naive policy); n_r: the blue cells another view could reveal.
    """

    candidate: GraspCandidate
    S: float
    n_b: int
    score: float
    feature: FloatArray
    predicted_success: bool
    n_r: int = 0

    @property
    def stability(self) -> float:
        return self.candidate.stability

    def command(self, approach_distance: float) -> GraspCommand:
        return self.candidate.command(approach_distance)


@dataclass(frozen=True)
class PlanResult:
    """A plan: the best grasp (None if nothing feasible), candidates per stage (cumulative over the
    subsets walked), seconds per stage, and ``funnel``: the paper's counts for the subset the
    choice came from (``subset_size``, ``ik_feasible``, ``predicted_success``).

    rescuable: the candidates (at most :data:`RESCUABLE`, most hopeful first) that are predicted
    failures only for blue cells another view could reveal: with those cells seen free they would
    be predicted successes (``S - alpha_hidden * hidden >= threshold``). Empty when the best grasp
    is a predicted success, or when no view can change any candidate's verdict."""

    best: ScoredGrasp | None
    counts: dict[str, int] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    subset: int = -1
    funnel: dict[str, int] = field(default_factory=dict)
    rescuable: tuple[GraspCandidate, ...] = ()


RESCUABLE = 5  # candidates whose revealable blue cells the next view looks at (ours)


class Policy(Protocol):
    """A grasp planner: one planning state in, a :class:`PlanResult` out (naive, learned, ...)."""

    def plan(self, state: PlanningState) -> PlanResult: ...


class GraspScorer:
    """Feature -> discriminator -> penalty for the candidates of one planning state."""

    def __init__(self, part: Part, cfg: Config, model: Discriminator | None = None, use_penalty: bool = True):
        self.part, self.cfg, self.model, self.use_penalty = part, cfg, model, use_penalty
        self.fp = FeatureParams.from_config(cfg.grasping, cfg.hand)

    def prepare(self, state: PlanningState) -> tuple[SweptFeaturizer, OcclusionPenalty]:
        feat = SweptFeaturizer.for_scene(state.points, self.part, state.hypotheses, self.fp)
        pen = OcclusionPenalty(state.grid if self.use_penalty else None, self.cfg.hand, self.cfg.grasping,
                               state.revealable)
        return feat, pen

    def score(
        self, feat: SweptFeaturizer, pen: OcclusionPenalty, cands: Candidates, timings: dict[str, float]
    ) -> SubsetScores:
        t0 = time.perf_counter()
        X = feat(cands.T_world_tcp, cands.opening, cands.hypothesis)
        t1 = time.perf_counter()
        S = self.model.success_probability(X) if self.model is not None else np.full(len(cands), np.nan)
        t2 = time.perf_counter()
        n_b, n_r = pen.count_revealable(cands.T_world_tcp, cands.opening)
        score = pen.apply(S, n_b, n_r)
        t3 = time.perf_counter()
        for k, v in (("feature", t1 - t0), ("forest", t2 - t1), ("penalty", t3 - t2)):
            timings[k] = timings.get(k, 0.0) + v
        success = score >= self.cfg.discriminator.success_threshold
        return SubsetScores(score, success, {"feature": X, "S": S, "n_b": n_b, "n_r": n_r})


def _scored(cands: Candidates, result: WalkResult) -> ScoredGrasp | None:
    if result.best is None or result.scores is None:
        return None
    i = int(np.flatnonzero(result.members == result.best)[0])
    ex = result.scores.extras
    return ScoredGrasp(
        cands.get(result.best),
        float(ex["S"][i]),
        int(ex["n_b"][i]),
        float(result.scores.score[i]),
        np.asarray(ex["feature"][i], dtype=np.float64),
        bool(result.success),
        int(ex["n_r"][i]),
    )


class LearnedPolicy:
    """The learned policy (Sec. 6). ``feasible``: ``(N, 4, 4) -> (N,) bool`` (IK + collisions)."""

    def __init__(
        self,
        db: GraspDatabase,
        part: Part,
        cfg: Config,
        feasible: Feasibility,
        model: Discriminator,
        use_penalty: bool = True,
    ):
        self.db, self.cfg, self.feasible = db, cfg, feasible
        self.scorer = GraspScorer(part, cfg, model, use_penalty)

    def plan(self, state: PlanningState) -> PlanResult:
        t0 = time.perf_counter()
        cands = make_candidates(self.db, state.hypotheses)
        feat, pen = self.scorer.prepare(state)
        timings: dict[str, float] = {"candidates": time.perf_counter() - t0}
        hopes: list[tuple[float, GraspCandidate]] = []
        g, thr = self.cfg.grasping, self.cfg.discriminator.success_threshold

        def score(c: Candidates) -> SubsetScores:
            sc = self.scorer.score(feat, pen, c, timings)
            ex = sc.extras
            hope = ex["S"] - g.alpha_hidden * (ex["n_b"] - ex["n_r"])  # every revealable cell seen free
            for i in np.flatnonzero(~sc.success & (ex["n_r"] > 0) & (hope >= thr)):
                hopes.append((float(hope[i]), c.get(int(i))))
            return sc

        res = walk_subsets(
            cands,
            self.cfg.grasping.subsets,
            self.cfg.hand,
            self.cfg.bin,
            self.cfg.grasping,
            _avoiding(self.feasible, state, self.cfg),
            score,
        )
        timings.update({k: v for k, v in res.timings.items() if k != "score"})
        timings["total"] = time.perf_counter() - t0
        rescuable: tuple[GraspCandidate, ...] = ()
        if not res.success:
            hopes.sort(key=lambda h: -h[0])
            rescuable = tuple(c for _, c in hopes[:RESCUABLE])
        return PlanResult(_scored(cands, res), res.counts, timings, res.subset, res.funnel, rescuable)

    def __call__(self, state: PlanningState) -> ScoredGrasp | None:
        return self.plan(state).best


class NaivePolicy:
    """Highest stability index among feasible candidates (the paper's training-data policy)."""

    def __init__(self, db: GraspDatabase, part: Part, cfg: Config, feasible: Feasibility):
        self.db, self.cfg, self.feasible = db, cfg, feasible
        self.scorer = GraspScorer(part, cfg, None, use_penalty=True)

    def plan(self, state: PlanningState) -> PlanResult:
        t0 = time.perf_counter()
        cands = make_candidates(self.db, state.hypotheses)
        timings: dict[str, float] = {"candidates": time.perf_counter() - t0}

        def by_stability(c: Candidates) -> SubsetScores:
            return SubsetScores(c.stability.copy(), np.ones(len(c), dtype=bool))

        res = walk_subsets(
            cands,
            self.cfg.grasping.subsets,
            self.cfg.hand,
            self.cfg.bin,
            self.cfg.grasping,
            _avoiding(self.feasible, state, self.cfg),
            by_stability,
            stop_at_feasible=True,
        )
        timings.update({k: v for k, v in res.timings.items() if k != "score"})
        best = None
        if res.best is not None:
            # the chosen grasp's feature and n_b: what the trial store records for training
            feat, pen = self.scorer.prepare(state)
            one = cands.take(np.array([res.best]))
            sc = self.scorer.score(feat, pen, one, timings)
            best = ScoredGrasp(
                cands.get(res.best),
                float("nan"),
                int(sc.extras["n_b"][0]),
                float(one.stability[0]),
                sc.extras["feature"][0].astype(np.float64),
                True,
                int(sc.extras["n_r"][0]),
            )
        timings["total"] = time.perf_counter() - t0
        return PlanResult(best, res.counts, timings, res.subset, res.funnel)

    def __call__(self, state: PlanningState) -> ScoredGrasp | None:
        return self.plan(state).best
