"""Grasp candidates ``G_c`` = database x pose hypotheses, their subsets, bin pruning, the walk.

Paper Sec. 6: ``r_ij = r_oj + R_oj r_i`` and ``R_ij = R_oj R_i`` for database entry ``i`` and
hypothesis ``j``; the candidates are split into ``f`` subsets by the stability index with
thresholds ``t_k`` chosen so the subsets have equal sizes (within one); the subsets are walked
best first: in each, the IK-solvable and collision-free candidates are scored, and the walk
stops at the first subset that contains a predicted success.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from binpick.config import BinConfig, GraspingConfig, HandConfig
from binpick.geometry import FloatArray
from binpick.grasping.database import GraspDatabase
from binpick.hand import box_corners, hand_boxes
from binpick.types import GraspCommand, ObjectHypothesis

#: ``feasible(T_world_tcp (N, 4, 4), opening (N,) m) -> (N,) bool``: IK-solvable and collision-free
#: with the fingers at their preshape opening (robot stage)
Feasibility = Callable[[FloatArray, FloatArray], NDArray[np.bool_]]


class GraspFeasibleRobot(Protocol):
    """What :func:`robot_feasibility` needs of a robot (``binpick.robot.model.RobotModel`` has it)."""

    def grasp_feasible(
        self, T_world_tcp: FloatArray, /, *, approach_distance: float | None = ...,
        opening: ArrayLike | None = ...,
    ) -> ArrayLike:
        """``(N,)`` True where the TCP pose ``(N, 4, 4)`` is IK-solvable and collision-free with the
        fingers at ``opening (N,)`` m."""
        ...


def robot_feasibility(robot: GraspFeasibleRobot, approach_distance: float | None = None) -> Feasibility:
    """The robot stage's check as a :data:`Feasibility`: ``robot.grasp_feasible`` (IK + collisions).

    robot: a ``binpick.robot.model.RobotModel`` (anything with ``grasp_feasible(T,
    approach_distance=, opening=)``); approach_distance: also require the approach pose to be
    reachable (m), or None. Each candidate is checked with its fingers at its preshape opening, as
    the hand approaches (the fully open hand, 80 mm, hit a wall near which a 40 mm preshape fits).
    """

    def feasible(T_world_tcp: FloatArray, opening: FloatArray) -> NDArray[np.bool_]:
        ok = robot.grasp_feasible(T_world_tcp, approach_distance=approach_distance, opening=opening)
        return np.asarray(ok, dtype=np.bool_)

    return feasible


@dataclass(frozen=True)
class GraspCandidate:
    """One candidate ``(r_ij, R_ij, theta_i, I_i)``.

    T_world_tcp: ``(4, 4)`` TCP pose at preshape, world frame. opening, width: m.
    grasp: database row ``i``; hypothesis: index ``j`` into the hypotheses it was built from.
    """

    T_world_tcp: FloatArray
    opening: float
    width: float
    stability: float
    grasp: int
    hypothesis: int

    def command(self, approach_distance: float) -> GraspCommand:
        """The :class:`GraspCommand` that executes this candidate."""
        return GraspCommand(self.T_world_tcp.copy(), float(self.opening), float(approach_distance))


@dataclass(frozen=True)
class Candidates:
    """A set of N candidates as arrays (see :class:`GraspCandidate` for the fields' meaning)."""

    T_world_tcp: FloatArray  # (N, 4, 4)
    opening: FloatArray  # (N,)
    width: FloatArray  # (N,)
    stability: FloatArray  # (N,)
    grasp: NDArray[np.int64]  # (N,)
    hypothesis: NDArray[np.int64]  # (N,)

    def __len__(self) -> int:
        return int(self.opening.shape[0])

    def take(self, idx: NDArray[np.int64] | NDArray[np.bool_]) -> Candidates:
        """The candidates at ``idx`` (index array or mask)."""
        return Candidates(
            self.T_world_tcp[idx],
            self.opening[idx],
            self.width[idx],
            self.stability[idx],
            self.grasp[idx],
            self.hypothesis[idx],
        )

    def get(self, i: int) -> GraspCandidate:
        return GraspCandidate(
            self.T_world_tcp[i].copy(),
            float(self.opening[i]),
            float(self.width[i]),
            float(self.stability[i]),
            int(self.grasp[i]),
            int(self.hypothesis[i]),
        )


def make_candidates(
    db: GraspDatabase, hypotheses: list[ObjectHypothesis] | tuple[ObjectHypothesis, ...]
) -> Candidates:
    """``G_c``: every database entry at every hypothesis pose, ``N = d * e``, hypothesis-major."""
    e, d = len(hypotheses), len(db)
    if e == 0:
        z = np.zeros(0)
        return Candidates(np.zeros((0, 4, 4)), z, z, z, np.zeros(0, np.int64), np.zeros(0, np.int64))
    T_wo = np.stack([np.asarray(h.T_world_obj, dtype=np.float64) for h in hypotheses])  # (e, 4, 4)
    R_o, r_o = T_wo[:, :3, :3], T_wo[:, :3, 3]
    R_i, r_i = db.T_obj_tcp[:, :3, :3], db.T_obj_tcp[:, :3, 3]
    T = np.zeros((e, d, 4, 4))
    T[..., :3, :3] = np.einsum("jab,ibc->jiac", R_o, R_i)  # R_ij = R_oj R_i
    T[..., :3, 3] = r_o[:, None] + np.einsum("jab,ib->jia", R_o, r_i)  # r_ij = r_oj + R_oj r_i
    T[..., 3, 3] = 1.0
    tile = np.tile
    return Candidates(
        T.reshape(-1, 4, 4),
        tile(db.opening, e),
        tile(db.width, e),
        tile(db.stability, e),
        tile(np.arange(d, dtype=np.int64), e),
        np.repeat(np.arange(e, dtype=np.int64), d),
    )


def _copies(cands: Candidates, T: FloatArray, m: int) -> Candidates:
    """``cands`` repeated ``m`` times with the new poses ``T (m * N, 4, 4)`` (copy-major): each copy
    keeps its source candidate's opening, width, stability, grasp and hypothesis."""
    return Candidates(T, np.tile(cands.opening, m), np.tile(cands.width, m), np.tile(cands.stability, m),
                      np.tile(cands.grasp, m), np.tile(cands.hypothesis, m))


def _turned_about_tcp_axis(cands: Candidates, axis: int, max_deg: float, step_deg: float) -> Candidates:
    """The candidates turned about their own TCP axis ``axis`` (0 = x, 1 = y; through the TCP) by
    ``+-step_deg, +-2 step_deg, ...`` up to ``max_deg``, angle-major; empty when ``max_deg`` or
    ``step_deg`` is 0."""
    if max_deg <= 0 or step_deg <= 0 or len(cands) == 0:
        return cands.take(np.zeros(0, np.int64))
    k = int(np.floor(max_deg / step_deg + 1e-9))
    angles = np.radians(np.concatenate([[s * i * step_deg for s in (-1, 1)] for i in range(1, k + 1)]))
    c, s_ = np.cos(angles), np.sin(angles)
    j, k2 = (axis + 1) % 3, (axis + 2) % 3  # the plane the turn acts in, right-handed about axis
    R = np.zeros((len(angles), 4, 4))
    R[:, j, j], R[:, j, k2], R[:, k2, j], R[:, k2, k2] = c, -s_, s_, c
    R[:, axis, axis] = R[:, 3, 3] = 1.0
    T = np.einsum("nab,kbc->knac", cands.T_world_tcp, R).reshape(-1, 4, 4)
    return _copies(cands, T, len(angles))


def tilted_about_closing_axis(cands: Candidates, max_deg: float, step_deg: float) -> Candidates:
    """The candidates turned about their own closing axis (TCP y, through the TCP) by
    ``+-step_deg, +-2 step_deg, ...`` up to ``max_deg``: the finger faces stay in their planes and
    the TCP where it was, so each contact is the same while the approach leans by that angle (a
    cell's answer to a part against a wall: lean the hand away from it). Angle-major: every
    candidate at the first angle, then at the next; ``grasp``, ``hypothesis`` and ``stability``
    are the source candidate's. Empty when ``max_deg`` or ``step_deg`` is 0."""
    return _turned_about_tcp_axis(cands, 1, max_deg, step_deg)


def rolled_about_finger_axis(cands: Candidates, max_deg: float, step_deg: float) -> Candidates:
    """The candidates turned about their TCP x axis (the fingers' width direction, through the TCP)
    by ``+-step_deg, +-2 step_deg, ...`` up to ``max_deg``: the closing axis and the approach both
    lean within the closing plane, so the finger faces meet the part ``step_deg``-ish off its faces
    and squeeze it into line as they close (a palm or a finger that would just touch a wall along
    the closing axis clears it). Angle-major, like :func:`tilted_about_closing_axis`; empty when
    ``max_deg`` or ``step_deg`` is 0."""
    return _turned_about_tcp_axis(cands, 0, max_deg, step_deg)


def symmetric_copies(cands: Candidates, hypotheses: list[ObjectHypothesis] | tuple[ObjectHypothesis, ...],
                     discrete: FloatArray, axis: FloatArray | None,
                     axis_step_deg: float = 30.0) -> Candidates:
    """The candidates carried by the part's symmetries: each grasp of the database at each rotation
    ``g`` of the symmetry group (``discrete (K, 3, 3)`` and, with a revolution ``axis (3,)``, turns
    about it every ``axis_step_deg``; object frame, the identity left out) is the same grasp of
    the same part, ``T_world_obj g T_obj_tcp``: a cylinder estimated rolled over its axis has the
    database's top-down grasps pointing up, and its copies turn them back down. Symmetry-major."""
    G = [np.asarray(g, dtype=np.float64) for g in np.asarray(discrete).reshape(-1, 3, 3)]
    if axis is not None:
        a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
        # rotation about a: R = I cos + sin [a]x + (1 - cos) a a^T
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        turns = [np.eye(3) * np.cos(t) + np.sin(t) * K + (1 - np.cos(t)) * np.outer(a, a)
                 for t in np.radians(np.arange(0.0, 360.0 - 1e-9, axis_step_deg))]
        G = [r @ g for r in turns for g in G]
    G = [g for g in G if not np.allclose(g, np.eye(3), atol=1e-9)]
    if not G or len(cands) == 0 or not hypotheses:
        return cands.take(np.zeros(0, np.int64))
    G4 = np.zeros((len(G), 4, 4))
    G4[:, :3, :3], G4[:, 3, 3] = np.stack(G), 1.0
    T_wo = np.stack([np.asarray(h.T_world_obj, dtype=np.float64) for h in hypotheses])[cands.hypothesis]
    T_ow = np.linalg.inv(T_wo)
    # T_world_tcp' = T_wo g T_wo^-1 T_world_tcp, for every g and candidate
    T = np.einsum("nab,kbc,ncd,nde->knae", T_wo, G4, T_ow, cands.T_world_tcp).reshape(-1, 4, 4)
    return _copies(cands, T, len(G))


def concat(*sets: Candidates) -> Candidates:
    """The candidate sets one after another."""
    return Candidates(*(np.concatenate([getattr(c, f) for c in sets]) for f in
                        ("T_world_tcp", "opening", "width", "stability", "grasp", "hypothesis")))


WALLS = ("+x", "-x", "+y", "-y")


def nearest_wall(points: FloatArray, bin_cfg: BinConfig) -> tuple[str, float]:
    """The inner wall nearest to ``points (P, 3)`` (world, m) and the gap to it, m (negative: the
    points reach into it). Walls are named by their outward normal: ``"+x"`` is the wall at
    ``x = inner_size[0] / 2``."""
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    hx, hy = bin_cfg.inner_size[0] / 2, bin_cfg.inner_size[1] / 2
    gaps = (hx - P[:, 0].max(), P[:, 0].min() + hx, hy - P[:, 1].max(), P[:, 1].min() + hy)
    k = int(np.argmin(gaps))
    return WALLS[k], float(gaps[k])


def out_of_walls(cands: Candidates, hypotheses: list[ObjectHypothesis] | tuple[ObjectHypothesis, ...],
                 vertices: FloatArray, bin_cfg: BinConfig) -> tuple[Candidates, FloatArray]:
    """The candidates moved with their part where its estimated pose reaches into a wall (a part
    cannot: it lies against it, and the estimate is off by the overlap): each hypothesis' model
    ``vertices (V, 3)`` (object frame, m) are pushed back inside the inner footprint along x and y.
    Returns the moved candidates and the shift of each hypothesis ``(e, 3)``, m (zero where none
    reaches into a wall)."""
    hx, hy = bin_cfg.inner_size[0] / 2, bin_cfg.inner_size[1] / 2
    shift = np.zeros((len(hypotheses), 3))
    for j, h in enumerate(hypotheses):
        T = np.asarray(h.T_world_obj, dtype=np.float64)
        P = np.asarray(vertices, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
        for ax, half in ((0, hx), (1, hy)):
            lo, hi = P[:, ax].min() + half, half - P[:, ax].max()
            if hi < 0 <= lo + hi:
                shift[j, ax] = hi
            elif lo < 0 <= lo + hi:
                shift[j, ax] = -lo
    T = cands.T_world_tcp.copy()
    T[:, :3, 3] += shift[cands.hypothesis] if len(cands) else 0.0
    return Candidates(T, cands.opening, cands.width, cands.stability, cands.grasp, cands.hypothesis), shift


def split_subsets(stability: FloatArray, f: int) -> tuple[list[NDArray[np.int64]], FloatArray]:
    """Split candidate indices into ``f`` subsets by decreasing ``stability`` (sizes equal within one).

    Returns the subsets (index arrays, best first, each sorted by decreasing index) and the
    thresholds ``t_1..t_{f-1}`` (the index of the last member of each of the first f-1 subsets:
    subset k holds ``t_k <= I <= t_{k-1}``; ties at a threshold are split by candidate order).
    """
    if f < 1:
        raise ValueError(f"number of subsets must be >= 1 (got {f})")
    order = np.argsort(-np.asarray(stability), kind="stable")
    subsets = [s.astype(np.int64) for s in np.array_split(order, f)]
    thresholds = np.array([stability[s[-1]] for s in subsets[:-1] if len(s)], dtype=np.float64)
    return subsets, thresholds


def bin_prune_mask(
    T_world_tcp: FloatArray,
    opening: FloatArray,
    hand: HandConfig,
    bin_cfg: BinConfig,
    floor_clearance: float = 0.0,
) -> NDArray[np.bool_]:
    """``(N,)`` True for candidates whose hand stays clear of the bin during the approach phase.

    The fingers (at the preshape opening) and the palm, swept from the approach pose to the
    preshape pose, are boxes. A candidate is pruned when any part of them lies below
    ``floor_clearance`` (approach from below the floor, or fingertips into it), or when the part
    of them below the rim (z = inner depth) leaves the inner x/y footprint (through a wall).
    Both tests are exact for boxes: the lowest point of a box is a corner, and the part of a box
    below a plane is a convex polytope whose vertices are the corners below it and the points
    where the box's edges cross it.
    """
    T = np.asarray(T_world_tcp, dtype=np.float64).reshape(-1, 4, 4)
    n = len(T)
    if n == 0:
        return np.zeros(0, dtype=bool)
    centers, half = hand_boxes(hand, opening, approach=hand.approach_distance)
    nb = centers.shape[1]
    corners = box_corners(centers, half).reshape(n, nb * 8, 3)  # boxes x 8 corners, TCP frame
    world = np.einsum("nij,nkj->nki", T[:, :3, :3], corners) + T[:, None, :3, 3]
    keep = world[..., 2].min(axis=1) >= floor_clearance
    hx, hy, rim = bin_cfg.inner_size[0] / 2, bin_cfg.inner_size[1] / 2, bin_cfg.inner_size[2]
    w = world.reshape(n, nb, 8, 3)
    # box edges: corner pairs differing in one sign bit (corner index bits: x=4, y=2, z=1)
    a = np.array([i for i in range(8) for bit in (4, 2, 1) if not i & bit])
    b = np.array([i | bit for i in range(8) for bit in (4, 2, 1) if not i & bit])
    pa, pb = w[:, :, a], w[:, :, b]  # (n, boxes, 12, 3)
    za, zb = pa[..., 2], pb[..., 2]
    crosses = (za - rim) * (zb - rim) < 0
    s = np.where(crosses, (rim - za) / np.where(crosses, zb - za, 1.0), 0.0)
    cross_pts = pa + s[..., None] * (pb - pa)

    def outside(p: FloatArray) -> NDArray[np.bool_]:
        return (np.abs(p[..., 0]) > hx) | (np.abs(p[..., 1]) > hy)

    bad = (outside(w) & (w[..., 2] < rim)).reshape(n, -1).any(axis=1)
    bad |= (outside(cross_pts) & crosses).reshape(n, -1).any(axis=1)
    return keep & ~bad


@dataclass(frozen=True)
class SubsetScores:
    """What a scorer returns for the feasible candidates of one subset (arrays of length n)."""

    score: FloatArray
    success: NDArray[np.bool_]
    extras: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class WalkResult:
    """Outcome of walking the subsets.

    best: index into the candidates of the chosen one (None when no candidate was feasible).
    success: whether it is a predicted success. subset: 0-based subset it came from.
    scores: the :class:`SubsetScores` of the subset ``best`` came from, with ``members`` the
    candidate indices they refer to. counts: candidates per stage; timings: seconds per stage.
    """

    best: int | None
    success: bool
    subset: int
    members: NDArray[np.int64]
    scores: SubsetScores | None
    counts: dict[str, int]
    timings: dict[str, float]
    funnel: dict[str, int] = field(default_factory=dict)


def _funnel(size: int, members: NDArray[np.int64], sc: SubsetScores) -> dict[str, int]:
    """The paper's funnel for the subset the choice came from (its 453 -> 98 -> 50): candidates in
    the subset, IK-feasible and collision-free among them, predicted successes among those."""
    return {"subset_size": int(size), "ik_feasible": len(members),
            "predicted_success": int(np.sum(sc.success))}


def walk_subsets(
    cands: Candidates,
    f: int,
    hand: HandConfig,
    bin_cfg: BinConfig,
    gcfg: GraspingConfig,
    feasible: Feasibility,
    scorer: Callable[[Candidates], SubsetScores],
    stop_at_feasible: bool = False,
    until: float | None = None,
) -> WalkResult:
    """The paper's walk: subsets best first; prune, check feasibility, score; stop at a success.

    scorer: maps the feasible candidates of a subset to :class:`SubsetScores`.
    stop_at_feasible: stop at the first subset with any feasible candidate (the naive policy).
    until: stop only at a subset whose best predicted success scores at least this
    (``grasping.walk_until``); when none does, the best predicted success of every subset walked
    is returned. None: stop at the first predicted success (the paper's Algorithm 1).
    When no subset holds a predicted success, the best-scored feasible candidate seen is
    returned with ``success=False`` (the picker may then capture another view).
    """
    timings = {"prune": 0.0, "feasible": 0.0, "score": 0.0}
    counts = {"candidates": len(cands), "pruned": 0, "checked": 0, "feasible": 0, "scored": 0, "subsets": 0}
    subsets, _ = split_subsets(cands.stability, f) if len(cands) else ([], None)
    fallback: tuple[float, int, int, NDArray[np.int64], SubsetScores, int] | None = None
    held: tuple[float, int, int, NDArray[np.int64], SubsetScores, int] | None = None  # best success
    for k, idx in enumerate(subsets):
        if len(idx) == 0:
            continue
        size = len(idx)
        counts["subsets"] = k + 1
        t0 = time.perf_counter()
        keep = bin_prune_mask(cands.T_world_tcp[idx], cands.opening[idx], hand, bin_cfg, gcfg.floor_clearance)
        idx = idx[keep]
        counts["pruned"] += int((~keep).sum())
        t1 = time.perf_counter()
        timings["prune"] += t1 - t0
        if len(idx):
            ok = np.asarray(feasible(cands.T_world_tcp[idx], cands.opening[idx]), dtype=bool).reshape(-1)
            if ok.shape[0] != len(idx):
                raise ValueError(f"feasible() returned {ok.shape[0]} values for {len(idx)} candidates")
            counts["checked"] += len(idx)
            idx = idx[ok]
        t2 = time.perf_counter()
        timings["feasible"] += t2 - t1
        counts["feasible"] += len(idx)
        if len(idx) == 0:
            continue
        sc = scorer(cands.take(idx))
        timings["score"] += time.perf_counter() - t2
        counts["scored"] += len(idx)
        b = int(np.argmax(sc.score))
        if stop_at_feasible:
            return WalkResult(int(idx[b]), bool(sc.success[b]), k, idx, sc, counts, timings,
                              _funnel(size, idx, sc))
        if np.any(sc.success):  # the best success (custom scorers may call a lower score a success)
            b = int(np.flatnonzero(sc.success)[np.argmax(sc.score[sc.success])])
            if until is None or sc.score[b] >= until:
                return WalkResult(int(idx[b]), True, k, idx, sc, counts, timings, _funnel(size, idx, sc))
            if held is None or sc.score[b] > held[0]:
                held = (float(sc.score[b]), int(idx[b]), k, idx, sc, size)
        if fallback is None or sc.score[b] > fallback[0]:
            fallback = (float(sc.score[b]), int(idx[b]), k, idx, sc, size)
    if held is not None:
        _, best, k, idx, sc, size = held
        return WalkResult(best, True, k, idx, sc, counts, timings, _funnel(size, idx, sc))
    if fallback is None:
        return WalkResult(None, False, -1, np.zeros(0, np.int64), None, counts, timings)
    _, best, k, idx, sc, size = fallback
    return WalkResult(best, False, k, idx, sc, counts, timings, _funnel(size, idx, sc))
