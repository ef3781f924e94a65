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
from collections.abc import Callable
from dataclasses import dataclass, field, replace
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
    concat,
    make_candidates,
    out_of_walls,
    rolled_about_finger_axis,
    symmetric_copies,
    tilted_about_closing_axis,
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
    is a predicted success, or when no view can change any candidate's verdict. With
    ``views.confident_margin`` m > 0, "predicted success" here means a score of at least
    threshold + m: the candidates below it that revealing would lift to it, kept while the best
    grasp is below it. focus: ``(K, 3)``
    centres (world, m) of their revealable blue cells, each once: what the next view should see."""

    best: ScoredGrasp | None
    counts: dict[str, int] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    subset: int = -1
    funnel: dict[str, int] = field(default_factory=dict)
    rescuable: tuple[GraspCandidate, ...] = ()
    focus: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))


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


def wall_fallbacks(cands: Candidates, hypotheses: tuple[ObjectHypothesis, ...] | list[ObjectHypothesis],
                   part: Part, cfg: Config) -> list[Candidates]:
    """What :func:`walk_with_wall_tilts` tries, in order, once ``cands`` hold nothing feasible: the
    grasps of a part estimated reaching into a wall, moved with it out of the wall (it lies
    against it); the same grasps carried by the part's symmetries (exact); then all of them turned
    about their closing axis up to ``grasping.wall_tilt_max_deg``. Empty when that is 0."""
    g = cfg.grasping
    if g.wall_tilt_max_deg <= 0 or len(cands) == 0:
        return []
    inside, shift = out_of_walls(cands, hypotheses, np.asarray(part.mesh.vertices), cfg.bin)
    moved = [inside] if np.any(shift) else []
    sym = symmetric_copies(inside, hypotheses, part.symmetry.discrete, part.symmetry.axis)
    both = concat(inside, sym)
    tilted = tilted_about_closing_axis(both, g.wall_tilt_max_deg, g.wall_tilt_step_deg)
    rolled = rolled_about_finger_axis(both, g.wall_roll_max_deg, g.wall_roll_step_deg)
    rolled_tilted = tilted_about_closing_axis(rolled, g.wall_tilt_max_deg, g.wall_tilt_step_deg)
    return [c for c in (*moved, sym, tilted, rolled, rolled_tilted) if len(c)]


def walk_with_wall_tilts(cands: Candidates, cfg: Config, walk: Callable[[Candidates], WalkResult],
                         hypotheses: tuple[ObjectHypothesis, ...] | list[ObjectHypothesis] = (),
                         part: Part | None = None) -> tuple[Candidates, WalkResult]:
    """``walk(cands)``; when it finds nothing feasible (every grasp of every part would take the
    hand into a wall or the floor, or out of reach), ``walk`` again on :func:`wall_fallbacks`
    (the part's symmetric copies of the grasps, then the grasps turned so the approach leans
    away from the wall, then rolled about the fingers' width axis), first that yields a grasp.
    Returns the candidates the result's indices refer to and the result; its counts are the first
    walk's plus ``tilted``, ``tilted_pruned`` and ``tilted_feasible`` over the fallbacks walked."""
    res = walk(cands)
    if res.best is not None or part is None:
        return cands, res
    counts = {**res.counts, "tilted": 0, "tilted_pruned": 0, "tilted_feasible": 0}
    timings = dict(res.timings)
    for extra in wall_fallbacks(cands, hypotheses, part, cfg):
        again = walk(extra)
        counts["tilted"] += len(extra)
        counts["tilted_pruned"] += again.counts.get("pruned", 0)
        counts["tilted_feasible"] += again.counts.get("feasible", 0)
        for k, v in again.timings.items():
            timings[k] = timings.get(k, 0.0) + v
        if again.best is not None:
            return extra, replace(again, counts=counts, timings=timings)
    return cands, replace(res, counts=counts, timings=timings)


def _walk_parts_in_order(cands: Candidates, order: list[int],
                         walk: Callable[[Candidates], WalkResult]) -> WalkResult:
    """``walk`` on the candidates of one hypothesis after another (``order``) until one yields a
    grasp; the result's indices refer to ``cands`` and its counts add up over the parts walked."""
    counts: dict[str, int] = {}
    timings: dict[str, float] = {}
    res = None
    for j in order:
        idx = np.flatnonzero(cands.hypothesis == j)
        res = walk(cands.take(idx))
        for k, v in res.counts.items():
            counts[k] = counts.get(k, 0) + v
        for k, t in res.timings.items():
            timings[k] = timings.get(k, 0.0) + t
        if res.best is not None:
            return replace(res, best=int(idx[res.best]), members=idx[res.members], counts=counts,
                           timings=timings)
    return WalkResult(None, False, -1, np.zeros(0, np.int64), None, counts, timings)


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
        g, sure = self.cfg.grasping, sure_threshold(self.cfg)

        def score(c: Candidates) -> SubsetScores:
            sc = self.scorer.score(feat, pen, c, timings)
            ex = sc.extras
            hope = ex["S"] - g.alpha_hidden * (ex["n_b"] - ex["n_r"])  # every revealable cell seen free
            for i in np.flatnonzero((sc.score < sure) & (ex["n_r"] > 0) & (hope >= sure)):
                hopes.append((float(hope[i]), c.get(int(i))))
            return sc

        def walk(c: Candidates) -> WalkResult:
            return walk_subsets(c, g.subsets, self.cfg.hand, self.cfg.bin, g,
                                _avoiding(self.feasible, state, self.cfg), score, until=g.walk_until)

        cands, res = walk_with_wall_tilts(cands, self.cfg, walk, state.hypotheses, self.scorer.part)
        timings.update({k: v for k, v in res.timings.items() if k != "score"})
        timings["total"] = time.perf_counter() - t0
        rescuable: tuple[GraspCandidate, ...] = ()
        focus = np.zeros((0, 3))
        best = _scored(cands, res)
        if hopes and (best is None or best.score < sure):
            hopes.sort(key=lambda h: -h[0])
            rescuable = tuple(c for _, c in hopes[:RESCUABLE])
            focus = pen.revealable_blue(np.array([c.T_world_tcp for c in rescuable]),
                                        np.array([c.opening for c in rescuable]))
        return PlanResult(best, res.counts, timings, res.subset, res.funnel, rescuable, focus)

    def __call__(self, state: PlanningState) -> ScoredGrasp | None:
        return self.plan(state).best


def sure_threshold(cfg: Config) -> float:
    """``success_threshold + views.confident_margin``: a score a later view need not question."""
    return cfg.discriminator.success_threshold + cfg.views.confident_margin


def top_height(part: Part, h: ObjectHypothesis) -> float:
    """Height (world z, m) of the highest model point of ``part`` posed at ``h``."""
    V = np.asarray(part.mesh.vertices, dtype=np.float64)
    T = np.asarray(h.T_world_obj, dtype=np.float64)
    return float((V @ T[:3, :3].T)[:, 2].max() + T[2, 3])


def top_first(part: Part, hypotheses: tuple[ObjectHypothesis, ...] | list[ObjectHypothesis]) -> list[int]:
    """Hypothesis indices ordered by the height of their highest model point, top-most first."""
    tops = [top_height(part, h) for h in hypotheses]
    return [int(i) for i in np.argsort(-np.asarray(tops), kind="stable")]


class NaivePolicy:
    """Highest stability index among feasible candidates (the paper's training-data policy); with
    ``grasping.naive_target = "top"`` among those of the top-most part that has one."""

    def __init__(self, db: GraspDatabase, part: Part, cfg: Config, feasible: Feasibility):
        self.db, self.cfg, self.feasible, self.part = db, cfg, feasible, part
        self.scorer = GraspScorer(part, cfg, None, use_penalty=True)

    def plan(self, state: PlanningState) -> PlanResult:
        t0 = time.perf_counter()
        cands = make_candidates(self.db, state.hypotheses)
        timings: dict[str, float] = {"candidates": time.perf_counter() - t0}

        def by_stability(c: Candidates) -> SubsetScores:
            return SubsetScores(c.stability.copy(), np.ones(len(c), dtype=bool))

        def walk(c: Candidates) -> WalkResult:
            g, ok = self.cfg.grasping, _avoiding(self.feasible, state, self.cfg)
            return walk_subsets(c, g.subsets, self.cfg.hand, self.cfg.bin, g, ok, by_stability,
                                stop_at_feasible=True)

        if self.cfg.grasping.naive_target == "top" and len(state.hypotheses) > 1:
            order = top_first(self.part, state.hypotheses)
            cands, res = walk_with_wall_tilts(cands, self.cfg, lambda c: _walk_parts_in_order(c, order, walk),
                                              state.hypotheses, self.part)
        else:
            cands, res = walk_with_wall_tilts(cands, self.cfg, walk, state.hypotheses, self.scorer.part)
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
