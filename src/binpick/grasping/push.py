"""Where to push a part that cannot be grasped (``views.on_failure = "push"``), from what the planner
sees: the pose hypotheses, the merged cloud and the bin's config (never the simulator's truth).

A cell that finds nothing it can grasp disturbs the pile and looks again. :func:`choose_push`:

1. **What to push.** The part whose estimated model rests on the target (it overlaps the target in
   plan view and its lowest point lies above the target's centre, within 10 mm of its top):
   moving it frees the target; else the target itself.
2. **Which way.** ``push.directions`` azimuths. For each direction ``u``: ``room``, how far the
   part's estimated model can move along ``u`` before a vertex meets an inner wall (directions with
   less than ``push.min_room`` are not tried: pushing into a wall moves nothing); ``run``, how far
   ahead of the part the corridor it sweeps (its width across ``u``) is free of cloud points above
   the fingertips' height (a neighbour in the way); ``blocked``, how high above the fingertips'
   height cloud points stand where the closed fingers must descend beside the part (the descent
   would stop on them). Best first: an unblocked start, then the longest free travel
   ``min(room, run)`` up to the stroke (in steps of 5 mm), then the one leaving the part farthest
   from the nearest wall after it (off a wall rather than along it), a push before a drag, then
   the lowest start.
3. **The motion.** A *push*: the closed fingers start beside the part on the side opposite ``u``,
   their flat face ``push.clearance`` from its estimated side (tool y along ``u``, tool z straight
   down), the fingertips at ``push.height_fraction`` of its height above its lowest point; they
   move ``push.distance`` along ``u``. A *drag* (``push.drag_press`` > 0), for a part whose side
   the fingers cannot get behind (against a wall, in a corner): the fingertips aim
   ``push.drag_press`` below the part's top at its centre, so the force-limited descent stops
   pressing on it, and friction carries it along ``u``. Both modes of every direction are ranked
   together (the drag after the push when they tie; a drag's start is never blocked). Each is
   tried with the fingers' broad faces along ``u`` (the palm's long side along it), then turned a
   quarter (the palm across ``u``: it fits where the other does not, near a wall); a drag presses
   at the part's centre, then nearer the bin's centre on its top (a corner leaves room only there),
   upright, then leaning each of ``push.drag_tilts_deg`` (the palm toward ``u``, away from the wall
   behind).
4. **Reach.** The start and end poses (and the poses ``hand.approach_distance`` above them, for the
   descent and the rise) must pass the arm's feasibility check, the one the grasp policy uses (IK
   and collisions, ``feasible(T (N, 4, 4), opening (N,))``) with the fingers closed
   (:data:`binpick.hand.CLOSED_OPENING`). The best direction that passes is chosen; None when none
   does.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from binpick.config import Config
from binpick.geometry import FloatArray
from binpick.grasping.candidates import Feasibility
from binpick.hand import CLOSED_OPENING
from binpick.parts import Part
from binpick.types import ObjectHypothesis, PushCommand

RESTING_GAP = 0.01  # m: a part whose lowest point is within this of the target's top may rest on it (ours)
BLOCKED = 0.005  # m: cloud points this far above the fingertips where they descend block the start (ours)
DRAG_EDGE = 0.01  # m: a drag's fingertips press at least this far inside the part's top face (ours)
FEASIBLE_CHUNK = 16  # options checked by the arm at once, best first (ours)
REPEAT_DISTANCE = 0.02  # m: a push starting this near an earlier one of the pick ... (ours)
REPEAT_ANGLE_DEG = 30.0  # ... along a direction this close to it repeats it (ours: 45 deg between directions)
TRAVEL_STEP = 0.005  # m: free travels this close rank alike; the one leaving the part farther off a wall wins


@dataclass(frozen=True)
class PushChoice:
    """A chosen push: the command, the hypothesis it pushes (index into the hypotheses), why that
    part ("target", "resting on the target"), and the chosen direction's figures (m): ``room``
    before a wall, ``run`` free of neighbours ahead, ``blocked`` height of what stands where the
    fingers descend (0: nothing above the fingertips); ``mode``: "push" (from beside the part) or
    "drag" (pressed on its top)."""

    command: PushCommand
    hypothesis: int
    why: str
    room: float
    run: float
    blocked: float
    mode: str = "push"

    def as_dict(self) -> dict[str, object]:
        c = self.command
        return {"T_world_tcp": np.round(c.T_world_tcp, 6).tolist(),
                "direction": np.round(c.direction, 6).tolist(), "distance": round(float(c.distance), 5),
                "hypothesis": self.hypothesis, "why": self.why, "room": round(self.room, 4),
                "run": round(self.run, 4), "blocked": round(self.blocked, 4), "mode": self.mode}


def _repeats(c: PushCommand, done: PushCommand) -> bool:
    """``c`` is push ``done`` again: its start within :data:`REPEAT_DISTANCE` and its direction
    within :data:`REPEAT_ANGLE_DEG`."""
    near = float(np.linalg.norm(c.T_world_tcp[:3, 3] - done.T_world_tcp[:3, 3])) < REPEAT_DISTANCE
    return near and float(np.dot(c.direction, done.direction)) > np.cos(np.radians(REPEAT_ANGLE_DEG))


def posed_vertices(part: Part, h: ObjectHypothesis) -> FloatArray:
    """``(V, 3)`` the part's model vertices at hypothesis ``h`` (world, m)."""
    T = np.asarray(h.T_world_obj, dtype=np.float64)
    return np.asarray(part.mesh.vertices, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def resting_on(target: int, hypotheses: Sequence[ObjectHypothesis], parts: Sequence[Part]) -> int | None:
    """The hypothesis whose estimated model rests on hypothesis ``target`` (module doc; the highest
    when several do), or None. ``parts``: the part of each hypothesis."""
    from scipy.spatial import Delaunay, QhullError

    Vt = posed_vertices(parts[target], hypotheses[target])
    z_mid, z_top = float(Vt[:, 2].mean()), float(Vt[:, 2].max())
    try:
        hull = Delaunay(Vt[:, :2])
    except QhullError:  # a degenerate footprint: nothing can rest on it
        return None
    best, best_z = None, -np.inf
    for j, h in enumerate(hypotheses):
        if j == target:
            continue
        V = posed_vertices(parts[j], h)
        low = float(V[:, 2].min())
        if not z_mid < low <= z_top + RESTING_GAP:
            continue
        if np.any(hull.find_simplex(V[:, :2]) >= 0) and float(V[:, 2].max()) > best_z:
            best, best_z = j, float(V[:, 2].max())
    return best


def wall_room(V: FloatArray, u: FloatArray, inner_size: Sequence[float]) -> float:
    """How far ``V (N, 3)`` (world, m) can move along the horizontal unit ``u (3,)`` before one of
    its points leaves the bin's inner footprint (m, 0 when one is outside already)."""
    room = np.inf
    for ax in (0, 1):
        if abs(u[ax]) < 1e-9:
            continue
        half = inner_size[ax] / 2
        wall = half if u[ax] > 0 else -half
        room = min(room, float(((wall - V[:, ax]) / u[ax]).min()))
    return max(room, 0.0)


def wall_gap(V: FloatArray, inner_size: Sequence[float]) -> float:
    """The smallest gap between ``V (N, 3)`` (world, m) and the bin's four inner walls, m."""
    hx, hy = inner_size[0] / 2, inner_size[1] / 2
    return float(min(hx - V[:, 0].max(), V[:, 0].min() + hx, hy - V[:, 1].max(), V[:, 1].min() + hy))


def push_pose(start: FloatArray, u: FloatArray, face: str = "y", tilt_deg: float = 0.0) -> FloatArray:
    """``(4, 4)`` TCP pose at ``start (3,)`` with tool z straight down and tool ``face`` ("y": the
    closed fingers' broad faces push, the palm's long side along ``u``; "x": their narrow sides,
    the palm turned across ``u``) along ``u``; ``tilt_deg``: the hand then turned about the
    horizontal axis across ``u`` through the TCP so the palm leans toward ``u`` (the fingertips
    reach back, e.g. into a corner, while the palm stays clear of the wall behind)."""
    d = np.asarray(u, dtype=np.float64)
    z = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([np.cross(d, z), d, z] if face == "y" else [d, np.cross(z, d), z])
    if tilt_deg:
        lean = Rotation.from_rotvec(np.radians(tilt_deg) * np.cross([0.0, 0.0, 1.0], d)).as_matrix()
        T[:3, :3] = lean @ T[:3, :3]
    T[:3, 3] = start
    return T


def _own_points(points: FloatArray, part: Part, h: ObjectHypothesis,
                margin: float = 0.003) -> NDArray[np.bool_]:
    """``(P,)`` the cloud points inside the part's estimated bounding box (its frame, grown by
    ``margin`` m): its own surface, not neighbours."""
    T = np.asarray(h.T_world_obj, dtype=np.float64)
    local = (points - T[:3, 3]) @ T[:3, :3]
    lo, hi = np.asarray(part.mesh.bounds, dtype=np.float64)
    return np.asarray(np.all((local >= lo - margin) & (local <= hi + margin), axis=1))


def _drag_starts(V: FloatArray, c: FloatArray, z: float) -> list[FloatArray]:
    """Where a drag's fingertips may press (world, m, at height ``z``): the part's centre ``c``, and
    half-way and all the way (less :data:`DRAG_EDGE`) toward the bin's centre across its top face
    (the vertices of ``V (N, 3)`` within 3 mm of its top): a part in a corner leaves the hand room
    only on its inner end."""
    top = V[V[:, 2] > V[:, 2].max() - 0.003]
    w = -np.array([c[0], c[1], 0.0])
    n = float(np.linalg.norm(w))
    reach = float(((top - c) @ (w / n)).max()) - DRAG_EDGE if n > 1e-9 else 0.0
    steps = (0.0, 0.5, 1.0) if reach > 0 else (0.0,)
    return [np.array([c[0], c[1], z]) + (k * reach / n * w if n > 1e-9 else 0.0) for k in steps]


def push_options(part: Part, h: ObjectHypothesis, points: FloatArray, cfg: Config) -> list[PushChoice]:
    """Every push direction of ``cfg.push`` for the part at ``h`` with enough room before the wall,
    best first (module doc, step 2); the hypothesis index is left -1 and ``why`` empty."""
    pc, hand = cfg.push, cfg.hand
    V = posed_vertices(part, h)
    c = np.asarray(h.T_world_obj, dtype=np.float64)[:3, 3]
    low, top = float(V[:, 2].min()), float(V[:, 2].max())
    z_tip = max(low + pc.height_fraction * (top - low), 0.002)  # never the floor itself
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    others = P[~_own_points(P, part, h)] if len(P) else P
    high = others[others[:, 2] > z_tip]  # what stands above the fingertips' height
    out: list[tuple[tuple[bool, int, float, int, int, float], PushChoice]] = []
    # the closed fingers' half extent along and across u, per face pushing: (face, along, across)
    ft, fw2 = hand.finger_thickness, hand.finger_width / 2
    faces = (("y", ft, fw2), ("x", fw2, ft))
    drags = _drag_starts(V, c, top - pc.drag_press) if pc.drag_press > 0 else []
    for k in range(pc.directions):
        a = 2 * np.pi * k / pc.directions
        u = np.array([np.cos(a), np.sin(a), 0.0])
        v = np.array([-u[1], u[0], 0.0])
        room = wall_room(V, u, cfg.bin.inner_size)
        if room < pc.min_room:
            continue
        along, across = (V - c) @ u, (V - c) @ v
        front, back = float(along.max()), float(-along.min())
        half_w = float(np.abs(across).max())
        run = np.inf
        if len(high):
            d_along, d_across = (high - c) @ u, np.abs((high - c) @ v)
            ahead = (d_along > front) & (d_across < half_w)
            if ahead.any():
                run = float((d_along[ahead] - front).min())
        travel = min(room, run, pc.distance)
        gap = wall_gap(V + travel * u, cfg.bin.inner_size)
        steps, free = -round(travel / TRAVEL_STEP), float(min(run, 1.0))
        for variant, (face, half_along, half_across) in enumerate(faces):
            start = c - (back + pc.clearance + half_along) * u
            start[2] = z_tip
            blocked = 0.0
            if len(high):
                s_along, s_across = (high - start) @ u, np.abs((high - start) @ v)
                under = ((np.abs(s_along) < half_along + pc.clearance)
                         & (s_across < half_across + pc.clearance))
                if under.any():
                    blocked = float(high[under, 2].max() - z_tip)
            cmd = PushCommand(push_pose(start, u, face), u, pc.distance, hand.approach_distance)
            out.append(((blocked > BLOCKED, steps, -gap, 0, variant, blocked),
                        PushChoice(cmd, -1, "", room, free, blocked, "push")))
        tilts = (0.0, *pc.drag_tilts_deg)
        drag_poses = ((t, p, f) for t in tilts for p in drags for f in "yx")
        for variant, (tilt, p_start, face) in enumerate(drag_poses):
            cmd = PushCommand(push_pose(p_start, u, face, tilt), u, pc.distance, hand.approach_distance)
            out.append(((False, steps, -gap, 1, variant, 0.0),
                        PushChoice(cmd, -1, "", room, free, 0.0, "drag")))
    out.sort(key=lambda kc: kc[0])
    return [c for _, c in out]


def choose_push(target: int, hypotheses: Sequence[ObjectHypothesis], parts: Sequence[Part],
                points: FloatArray, cfg: Config, feasible: Feasibility, *,
                follow_resting: bool = True, avoid: Sequence[PushCommand] = ()) -> PushChoice | None:
    """The push for hypothesis ``target`` (module doc): the part resting on it (``follow_resting``)
    or itself, the best direction the arm can make with the fingers closed; None when none can.
    ``parts``: the part of each hypothesis; ``points (P, 3)``: the merged cloud (world, m);
    ``avoid``: pushes already made in this pick, not repeated (an option starting within
    :data:`REPEAT_DISTANCE` of one along a direction within :data:`REPEAT_ANGLE_DEG` of it: when the
    part is still there, that push moved it too little)."""
    j = resting_on(target, hypotheses, parts) if follow_resting else None
    who, why = (target, "target") if j is None else (j, "resting on the target")
    options = [o for o in push_options(parts[who], hypotheses[who], points, cfg)
               if not any(_repeats(o.command, a) for a in avoid)]
    if not options:
        return None
    for i in range(0, len(options), FEASIBLE_CHUNK):  # best first: most choices end in the first chunk
        chunk = options[i:i + FEASIBLE_CHUNK]
        T = np.stack([p for o in chunk for p in (o.command.T_world_tcp, o.command.T_world_end)])
        both = np.asarray(feasible(T, np.full(len(T), CLOSED_OPENING)), dtype=bool).reshape(-1, 2)
        for o, good in zip(chunk, [bool(both[k].all()) for k in range(len(chunk))], strict=True):
            if good:
                return PushChoice(o.command, who, why, o.room, o.run, o.blocked, o.mode)
    return None
