"""Sensor-pose planning (paper Section 4): candidate camera poses and the choice among them.

Planner side: this module never imports :mod:`binpick.sim` and never reads ground truth.

**Candidates** (:func:`sensor_candidates`). A regular polyhedron with ``views.polyhedron_faces``
faces is centred at the centre of the bin's bottom surface (the world origin). For each face
normal ``n`` (:func:`polyhedron_normals`) and each distance ``l`` in ``views.distances`` the
camera sits at ``l n`` and looks at the centre (:func:`binpick.geometry.look_at`, OpenCV axes).
The polyhedron's orientation is ours (the paper does not give one): one face lies on top, so its
normal is ``+z`` and the straight-down view is a candidate; the polyhedron is then turned about
``z`` so that the highest of the other normals points towards ``-x`` (the robot's side).
The candidates are ordered face by face, nearest distance first.

**Filters**, in order; ``ViewCandidates.rejected`` counts the candidates each one drops:

1. ``below_floor``: the camera is not above the bin's bottom surface (paper);
2. ``below_rim``: the camera is lower than the rim plus ``views.rim_margin`` (ours: a camera
   lower than the rim sees the floor only through the walls);
3. ``ik``: no right-arm IK solution for any camera roll about the optical axis (paper);
4. ``collision``: IK solutions exist but every one collides (paper; the rolls and the
   collision check are :meth:`binpick.robot.RobotModel.solve_sensor_pose`'s).

The pose kept is the one the arm reaches (``T_reached``, forward kinematics of the joints): it may
be turned about the optical axis, which turns the image's field of view too, so visibility is
predicted for the reached pose.

**Visibility of a cell** from a candidate: its centre projects into the image
(:meth:`binpick.geometry.Intrinsics.from_fov` of ``cfg.sensor``), its depth along the optical axis
lies in ``[sensor.min_range, sensor.max_range]`` (as the sensor measures), the segment from the
camera to it does not pass through the bin's walls (it enters the bin's inner prism above the
rim), and no OCCUPIED cell lies on that segment, apart from the cell itself and, by default, its
26 neighbours (``views.blocker_clearance = 1``, ours: a camera sees a cell's near faces past a
neighbour's corner, and a side face of a part is measured in the cells beside its top; with 0 the
rule is :func:`binpick.perception.occupancy.predict_visible`'s, which does not know the walls).
The first three conditions do not depend on the grid: they and every such cell's ray traversal
are computed once per candidate in :class:`ViewPlanner`; scoring a grid is then one sparse
matrix-vector product (rays x cells: "does an OCCUPIED cell block this ray") and a ``bincount``.

**First view of a bin** (:meth:`ViewPlanner.first_view`). The paper: "selecting a 3D sensor's pose
minimizing the number of cells including the box's bottom surface". Our reading: before the first
capture only the empty bin is known; the cells that include the bottom surface are the grid's
lowest layer, and the pose to choose leaves the fewest of them unseen (outside the field of view
or range, or hidden by the walls). Ties (several poses see the whole floor) go to the pose nearest
to looking straight down, then the nearer distance (finer depth), then the lower index.

**Later views** (:meth:`ViewPlanner.next_view`, a further view of the same pick or the first
view of the next pick): the candidate that would see the most UNKNOWN ("occluded") cells of the
current grid; ties go to the lower index; ``exclude`` removes candidates (e.g. the pose just used).

**Measured** with the defaults (icosahedron, distances 0.45 and 0.55 m, rim margin 0.05 m), by
``python benchmarks/views.py`` (5 seeded 9-part scenes per built-in part, one core, shared machine):

* of 40 candidates 20 are below the floor, 0 below the rim, 13 fail IK and 1 collides: 6 are kept
  (straight down and two side directions on the right arm's side, -y, each at both distances;
  the right shoulder reaches about 0.61 m, so the far side +x and the left side +y are out of
  reach; at 0.65 m only the straight-down one was, hence the distances);
* the first view is the straight-down pose at 0.45 m; it sees the whole floor (0 cells unseen);
* building the planner takes 0.2-1.2 s (IK, collisions, traversals; machine load); ``next_view``
  takes 0.16-0.19 ms median for the 6 candidates (``predict_visible`` per candidate: 140-170 ms);
* occluded cells revealed by the planned second view: 2.3x (flat) and 2.7x (tight) those of a
  seeded random valid candidate, 1.78x and 1.68x the mean over all other candidates; the rank
  correlation of predicted and revealed counts is 0.87 (median over scenes).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from scipy import sparse
from scipy.spatial.transform import Rotation

from binpick.config import Config
from binpick.errors import ConfigError, ViewError
from binpick.geometry import FloatArray, Intrinsics, look_at, make_pose, rotation_from_euler
from binpick.perception.occupancy import make_grid, traverse
from binpick.types import OCCUPIED, UNKNOWN, OccupancyGrid

__all__ = ["FILTERS", "SensingArm", "ViewCandidates", "ViewChoice", "ViewPlanner", "plot_views",
           "polyhedron_normals", "sensor_candidates"]

FILTERS: tuple[str, ...] = ("below_floor", "below_rim", "ik", "collision")
"""The candidate filters, in the order they are applied."""

_PHI = (1.0 + 5.0 ** 0.5) / 2.0


class SensingArm(Protocol):
    """What the planner needs of the robot model (:class:`binpick.robot.RobotModel` has it)."""

    def ik_batch(self, arm: str, T_targets: NDArray[np.floating]) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Right-arm IK of ``(N, 4, 4)`` targets: ``q (N, 6)`` and converged ``(N,)``, no collisions."""
        ...

    def solve_sensor_pose(self, T_world_cam: NDArray[np.floating]) -> FloatArray | None:
        """Collision-free right-arm joints ``(6,)`` for the camera pose, any roll; None if none."""
        ...

    def sensor_pose(self, q_right: NDArray[np.floating]) -> FloatArray:
        """Camera pose ``(4, 4)`` reached with right-arm joints ``(6,)``."""
        ...


def _raw_normals(n_faces: int) -> FloatArray:
    """Face normals of the regular polyhedra in their textbook orientation (the dual's vertices)."""
    cube = np.array(np.meshgrid([-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0], indexing="ij")).reshape(3, -1).T
    if n_faces == 4:
        v = np.array([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]])
    elif n_faces == 6:
        v = np.vstack([np.eye(3), -np.eye(3)])
    elif n_faces == 8:
        v = cube
    elif n_faces in (12, 20):
        # icosahedron vertices (0, +-1, +-phi) cyclic; dodecahedron: the cube's and (0, +-1/phi, +-phi)
        a_vals = (-1.0, 1.0) if n_faces == 12 else (-1.0 / _PHI, 1.0 / _PHI)
        rows = [[0.0, a, b] for a in a_vals for b in (-_PHI, _PHI)]
        cyc = [np.roll(np.array(r), k) for r in rows for k in range(3)]
        v = np.array(cyc) if n_faces == 12 else np.vstack([cube, np.array(cyc)])
    else:
        raise ConfigError(f"polyhedron_faces must be one of 4, 6, 8, 12, 20 (got {n_faces})")
    out: FloatArray = v / np.linalg.norm(v, axis=1, keepdims=True)
    return out


def polyhedron_normals(n_faces: int) -> FloatArray:
    """``(n, 3)`` unit outward face normals of the regular polyhedron with ``n`` in {4, 6, 8, 12, 20}
    faces, centred at the origin (tetrahedron, cube, octahedron, dodecahedron, icosahedron).

    Orientation (ours): the first normal is ``+z`` (a face on top); the polyhedron is turned about
    ``z`` so that the highest other normal points towards ``-x``. Rows are sorted by decreasing
    ``z``, then by azimuth, so the order is deterministic.
    """
    v = _raw_normals(int(n_faces))
    R1 = Rotation.align_vectors(np.array([[0.0, 0.0, 1.0]]), v[:1])[0].as_matrix()
    v = v @ R1.T
    v[0] = (0.0, 0.0, 1.0)
    others = np.flatnonzero(np.arange(len(v)) > 0)
    second = others[np.argmax(np.round(v[others, 2], 9))]
    yaw = np.pi - np.arctan2(v[second, 1], v[second, 0])
    v = v @ rotation_from_euler("z", [yaw]).T
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v[np.abs(v) < 1e-12] = 0.0
    az = np.round(np.mod(np.arctan2(v[:, 1], v[:, 0]), 2 * np.pi), 9)
    order = np.lexsort((az, -np.round(v[:, 2], 9)))
    out: FloatArray = v[order]
    return out


@dataclass(frozen=True)
class ViewCandidates:
    """The valid sensor poses and what the filters dropped.

    T_world_cam: ``(M, 4, 4)`` requested camera poses (OpenCV axes, looking at the world origin).
    face: ``(M,)`` polyhedron face index; distance: ``(M,)`` l, metres.
    q_right: ``(M, 6)`` right-arm joints, rad; T_reached: ``(M, 4, 4)`` camera pose they reach
        (may be turned about the optical axis).
    rejected: candidates dropped by each filter, in the order of :data:`FILTERS`.
    tried_eye: ``(K, 3)`` camera position of every candidate constructed (kept or not), metres;
        tried_status: ``(K,)`` "kept" or the name of the filter that dropped it.
    """

    T_world_cam: FloatArray
    face: NDArray[np.int64]
    distance: FloatArray
    q_right: FloatArray
    T_reached: FloatArray
    rejected: dict[str, int]
    tried_eye: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    tried_status: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.face.shape[0])


def _roll_targets(T: FloatArray, steps: int) -> FloatArray:
    """``(steps, 4, 4)``: ``T`` turned about its optical axis, smallest turn first (as the robot)."""
    angles = np.arange(steps) * (2 * np.pi / steps)
    angles = np.where(angles > np.pi, angles - 2 * np.pi, angles)
    angles = angles[np.argsort(np.abs(angles), kind="stable")]
    return np.stack([T @ make_pose(rotation_from_euler("z", [a])) for a in angles])


def ring_normals(tilts_deg: Sequence[float], azimuths: int) -> FloatArray:
    """``(len(tilts) * azimuths, 3)`` unit directions tilted ``tilts_deg`` from ``+z``, at
    ``azimuths`` evenly spaced azimuths from ``-x`` (the robot's side), tilt by tilt."""
    out = []
    for t in tilts_deg:
        for k in range(azimuths):
            a, th = np.pi + 2 * np.pi * k / azimuths, np.radians(t)
            out.append([np.sin(th) * np.cos(a), np.sin(th) * np.sin(a), np.cos(th)])
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def view_directions(cfg: Config) -> FloatArray:
    """``(F, 3)``: the polyhedron's face normals, then the rings of ``views.ring_tilts_deg`` (ours:
    the icosahedron leaves the right arm only the straight-down pose and two side directions 42
    and 71 deg from vertical, all on the -y side)."""
    vc = cfg.views
    rings = ring_normals(vc.ring_tilts_deg, vc.ring_azimuths)
    return np.vstack([polyhedron_normals(vc.polyhedron_faces), rings])


def sensor_candidates(cfg: Config, robot: SensingArm) -> ViewCandidates:
    """The valid sensor poses of ``cfg`` for ``robot`` (see the module doc for the construction and
    the filters). ``robot`` is a :class:`binpick.robot.RobotModel` (or anything with its
    ``ik_batch``, ``solve_sensor_pose`` and ``sensor_pose``)."""
    if cfg.sensor.mount == "fixed":
        return fixed_candidates(cfg)
    vc = cfg.views
    rim = float(cfg.bin.inner_size[2])
    normals = view_directions(cfg)
    rejected = dict.fromkeys(FILTERS, 0)
    eyes, status = [], []
    keep_T, keep_face, keep_l, keep_q, keep_R = [], [], [], [], []
    for f, nrm in enumerate(normals):
        for dist in vc.distances:
            eye = float(dist) * nrm
            eyes.append(eye)
            if eye[2] <= 0.0:
                reason = "below_floor"
            elif eye[2] < rim + vc.rim_margin:
                reason = "below_rim"
            else:
                T = look_at(eye, np.zeros(3))
                _, ok = robot.ik_batch("right", _roll_targets(T, cfg.robot.sensor_roll_steps))
                if not np.any(ok):
                    reason = "ik"
                else:
                    q = robot.solve_sensor_pose(T)
                    if q is None:
                        reason = "collision"
                    else:
                        reason = "kept"
                        keep_T.append(T)
                        keep_face.append(f)
                        keep_l.append(float(dist))
                        keep_q.append(np.asarray(q, dtype=np.float64).reshape(6))
                        keep_R.append(np.asarray(robot.sensor_pose(q), dtype=np.float64))
            status.append(reason)
            if reason != "kept":
                rejected[reason] += 1
    m = len(keep_T)
    return ViewCandidates(
        T_world_cam=np.array(keep_T).reshape(m, 4, 4),
        face=np.array(keep_face, dtype=np.int64),
        distance=np.array(keep_l, dtype=np.float64),
        q_right=np.array(keep_q).reshape(m, 6),
        T_reached=np.array(keep_R).reshape(m, 4, 4),
        rejected=rejected,
        tried_eye=np.array(eyes).reshape(-1, 3),
        tried_status=tuple(status),
    )


def fixed_candidates(cfg: Config) -> ViewCandidates:
    """With ``sensor.mount = "fixed"`` the candidates are the fixed cameras themselves
    (``sensor.T_base_cam`` in the world), in the config's order: nothing to reach, nothing
    dropped; ``face`` is -1 and ``distance`` the camera's distance to the bin's floor centre."""
    from binpick.robot.description import fixed_cameras

    T = fixed_cameras(cfg)
    m = len(T)
    return ViewCandidates(T_world_cam=T, face=np.full(m, -1, dtype=np.int64),
                          distance=np.linalg.norm(T[:, :3, 3], axis=1), q_right=np.zeros((m, 6)),
                          T_reached=T.copy(), rejected=dict.fromkeys(FILTERS, 0),
                          tried_eye=T[:, :3, 3].copy(), tried_status=("kept",) * m)


@dataclass(frozen=True)
class ViewChoice:
    """A chosen sensor pose.

    index: into the planner's candidates; T_world_cam: ``(4, 4)`` the reached pose (what the robot
    should be sent to); score: cells counted by the rule used ("first": bottom-surface cells left
    unseen, lower is better; "occluded": UNKNOWN cells seen, higher is better); rule: which rule.
    """

    index: int
    T_world_cam: FloatArray
    score: int
    rule: str


def static_visibility(grid: OccupancyGrid, T_world_cam: NDArray[np.floating], intr: Intrinsics,
                      min_range: float, max_range: float, rim: float) -> NDArray[np.bool_]:
    """``(X, Y, Z)`` cells a camera at ``T_world_cam (4, 4)`` could see whatever the grid holds: the
    centre projects into the image, its depth lies in ``[min_range, max_range]`` (m) and the segment
    from the camera enters the bin's inner prism (the grid's x-y footprint) at or above ``rim`` (m,
    the walls' height above the floor)."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    C = grid.centers().reshape(-1, 3)
    pc = (C - T[:3, 3]) @ T[:3, :3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * pc[:, 0] / z + intr.cx
        v = intr.fy * pc[:, 1] / z + intr.cy
    ok = (z >= min_range) & (z <= max_range)
    ok &= (u >= -0.5) & (u < intr.width - 0.5) & (v >= -0.5) & (v < intr.height - 0.5)
    # walls: where the segment eye -> centre enters the footprint |x| <= hx, |y| <= hy
    lo = grid.origin[:2]
    hi = grid.origin[:2] + np.array(grid.states.shape[:2]) * grid.cell
    e = T[:3, 3]
    d = C - e
    s_in = np.zeros(len(C))
    for ax in range(2):
        with np.errstate(divide="ignore", invalid="ignore"):
            s_lo = (lo[ax] - e[ax]) / d[:, ax]
            s_hi = (hi[ax] - e[ax]) / d[:, ax]
        outside = (e[ax] < lo[ax]) | (e[ax] > hi[ax])
        if outside:
            s_in = np.maximum(s_in, np.where(np.isfinite(s_lo), np.minimum(s_lo, s_hi), 0.0))
    z_in = e[2] + s_in * d[:, 2]
    ok &= z_in >= rim - 1e-9
    out: NDArray[np.bool_] = ok.reshape(grid.states.shape)
    return out


class ViewPlanner:
    """The sensor-pose planner of one cell (see the module doc).

    Building it computes the candidates (IK and collision checks, 0.2-1.2 s with the defaults)
    and, for each, the cells it could see and their ray traversals. It holds no grid: the caller
    passes the current :class:`~binpick.types.OccupancyGrid` to :meth:`scores` / :meth:`next_view`.
    Raises :class:`~binpick.errors.ConfigError` when no candidate survives the filters.
    """

    def __init__(self, cfg: Config, robot: SensingArm) -> None:
        self.cfg = cfg
        self.candidates = sensor_candidates(cfg, robot)
        if len(self.candidates) == 0:
            raise ConfigError(
                f"no sensor pose candidate survives the filters (dropped: {self.candidates.rejected}); "
                "try other views.distances, views.polyhedron_faces or views.rim_margin")
        sc = cfg.sensor
        self.intrinsics = Intrinsics.from_fov(sc.width, sc.height, sc.fov_x_deg, sc.fov_y_deg)
        self._grid0 = make_grid(cfg.bin, cfg.perception)
        shape = self._grid0.states.shape
        n_cells = int(np.prod(shape))
        rim = float(cfg.bin.inner_size[2])
        self.static_visible = np.stack([
            static_visibility(self._grid0, T, self.intrinsics, sc.min_range, sc.max_range, rim)
            for T in self.candidates.T_reached])  # (M, X, Y, Z)
        centers = self._grid0.centers().reshape(-1, 3)
        ray_cand, ray_target, rows, cols = [], [], [], []
        n_rays = 0
        for c, T in enumerate(self.candidates.T_reached):
            tgt = np.flatnonzero(self.static_visible[c].ravel())
            ray, cells, _t0, _t1 = traverse(self._grid0, np.broadcast_to(T[:3, 3], (len(tgt), 3)),
                                            centers[tgt])
            flat: NDArray[np.int64] = np.asarray(np.ravel_multi_index(tuple(cells.T), shape), dtype=np.int64)
            tcell = np.stack(np.unravel_index(tgt[ray], shape), axis=1)
            other = np.abs(cells - tcell).max(axis=1) > self.cfg.views.blocker_clearance
            rows.append(ray[other] + n_rays)
            cols.append(flat[other])
            ray_cand.append(np.full(len(tgt), c, dtype=np.int64))
            ray_target.append(tgt)
            n_rays += len(tgt)
        self._ray_cand = np.concatenate(ray_cand)
        self._ray_target = np.concatenate(ray_target)
        r, k = np.concatenate(rows), np.concatenate(cols)
        # A[ray, cell] = 1 when the ray to the ray's target cell crosses that (other) cell
        self._A = sparse.csr_matrix((np.ones(len(r), dtype=np.float32), (r, k)), shape=(n_rays, n_cells))
        self._A.sum_duplicates()

    def _check_grid(self, grid: OccupancyGrid) -> None:
        g0 = self._grid0
        if (grid.states.shape != g0.states.shape or not np.allclose(grid.origin, g0.origin)
                or not np.isclose(grid.cell, g0.cell)):
            raise ViewError(
                f"the occupancy grid (shape {grid.states.shape}, origin {np.round(grid.origin, 4)}, cell "
                f"{grid.cell}) is not this planner's (shape {g0.states.shape}, origin "
                f"{np.round(g0.origin, 4)}, cell {g0.cell}): make it with the same bin and perception config")

    def _seen_rays(self, grid: OccupancyGrid) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
        """``grid``'s states, flat, and per precomputed ray (candidate, target cell) whether no
        OCCUPIED cell blocks it: one sparse product, the test every visibility query shares."""
        self._check_grid(grid)
        states = grid.states.ravel()
        occ = (states == OCCUPIED).astype(np.float32)
        return states, (self._A @ occ) == 0

    def visible(self, grid: OccupancyGrid) -> NDArray[np.bool_]:
        """``(M, X, Y, Z)`` cells of ``grid`` each candidate would see (see the module doc)."""
        _, seen = self._seen_rays(grid)
        out = np.zeros((len(self.candidates), grid.states.size), dtype=bool)
        out[self._ray_cand[seen], self._ray_target[seen]] = True
        return out.reshape(len(self.candidates), *grid.states.shape)

    def first_view(self) -> ViewChoice:
        """First capture of a bin: the pose leaving the fewest bottom-surface cells (the grid's lowest
        layer) unseen in the empty bin; ties: nearest to straight down, nearer, lower index."""
        bottom = self.static_visible[:, :, :, 0]
        unseen = bottom[0].size - bottom.reshape(len(bottom), -1).sum(axis=1)
        c = self.candidates
        down = np.round(c.T_world_cam[:, 2, 2] * -1.0, 9)  # optical axis z component, -1 = straight down
        order = np.lexsort((np.arange(len(c)), np.round(c.distance, 9), -down, unseen))
        i = int(order[0])
        return ViewChoice(i, c.T_reached[i].copy(), int(unseen[i]), "first")

    def scores(self, grid: OccupancyGrid) -> NDArray[np.int64]:
        """``(M,)`` number of UNKNOWN (occluded) cells of ``grid`` each candidate would see."""
        states, seen = self._seen_rays(grid)
        return self._counts(seen, states == UNKNOWN)

    def _counts(self, seen: NDArray[np.bool_], want: NDArray[np.bool_]) -> NDArray[np.int64]:
        """``(M,)``: per candidate, its unblocked rays (``seen``) to cells of the flat mask ``want``."""
        hit = seen & want[self._ray_target]
        out: NDArray[np.int64] = np.bincount(self._ray_cand[hit], minlength=len(self.candidates)).astype(
            np.int64)
        return out

    def _excluded(self, exclude: Sequence[int]) -> NDArray[np.bool_]:
        m = len(self.candidates)
        ex = np.zeros(m, dtype=bool)
        for e in exclude:
            if isinstance(e, bool) or not isinstance(e, int | np.integer) or not 0 <= int(e) < m:
                raise ViewError(f"exclude holds {e!r}: candidate indices are integers in [0, {m})")
            ex[int(e)] = True
        return ex

    def revealable(self, grid: OccupancyGrid, exclude: Sequence[int] = ()) -> NDArray[np.bool_]:
        """``(X, Y, Z)`` UNKNOWN cells of ``grid`` that some candidate not in ``exclude`` would see
        (predicted as :meth:`visible`): what looking again could reveal. The rest of the UNKNOWN
        cells (in a pile, beside and under the top parts) stay hidden whatever the next view."""
        ex = self._excluded(exclude)
        states = grid.states.ravel()
        out = np.zeros(states.size, dtype=bool)
        if not ex.all():
            _, seen = self._seen_rays(grid)
            seen &= ~ex[self._ray_cand]
            out[self._ray_target[seen]] = True
        out &= states == UNKNOWN
        return out.reshape(grid.states.shape)

    def next_view(self, grid: OccupancyGrid, exclude: Sequence[int] = (),
                  focus: NDArray[np.floating] | None = None) -> ViewChoice | None:
        """The candidate seeing the most UNKNOWN cells of ``grid`` (ties: lower index), never one of
        ``exclude`` (candidate indices); None when every candidate is excluded.

        ``focus``: ``(K, 3)`` centres of the cells that matter (the blue cells of the best grasps):
        the candidate seeing the most of them wins (rule "focus"; ties: the most UNKNOWN cells); None
        when no candidate sees any, since no view would then change the grasp's score."""
        ex = self._excluded(exclude)
        if ex.all():
            return None
        states, seen = self._seen_rays(grid)
        unknown = states == UNKNOWN
        s = self._counts(seen, unknown)
        if focus is not None:
            f = self._counts(seen, unknown & grid.cells_holding(focus).ravel())
            if not np.any(f[~ex] > 0):
                return None
            key = np.where(ex, -1, f * (int(s.max()) + 1) + s)
            i = int(np.argmax(key))
            return ViewChoice(i, self.candidates.T_reached[i].copy(), int(f[i]), "focus")
        masked = np.where(ex, -1, s)
        i = int(np.argmax(masked))
        return ViewChoice(i, self.candidates.T_reached[i].copy(), int(s[i]), "occluded")


_STATUS_STYLE = {"kept": ("tab:green", "o"), "below_floor": ("0.75", "x"), "below_rim": ("tab:olive", "x"),
                 "ik": ("tab:gray", "^"), "collision": ("tab:purple", "s")}


def plot_views(planner: ViewPlanner, grid: OccupancyGrid | None, chosen: Sequence[ViewChoice],
               path: Path, labels: Sequence[str] | None = None) -> None:
    """Write a PNG of the candidates (kept in green, rejected by filter), the ``chosen`` poses
    (numbered in order, or named by ``labels``, e.g. "pick.view" over a series of picks, with their
    optical axes), the bin and, if given, the grid's OCCUPIED (red) and UNKNOWN (blue) cells."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = planner.candidates
    fig = plt.figure(figsize=(7.0, 6.0), dpi=110)
    ax = fig.add_subplot(projection="3d")
    lx, ly, d = planner.cfg.bin.inner_size
    xs, ys = [-lx / 2, lx / 2, lx / 2, -lx / 2, -lx / 2], [-ly / 2, -ly / 2, ly / 2, ly / 2, -ly / 2]
    for zz in (0.0, d):
        ax.plot(xs, ys, [zz] * 5, color="k", lw=0.8)
    for x, y in zip(xs[:4], ys[:4], strict=True):
        ax.plot([x, x], [y, y], [0.0, d], color="k", lw=0.8)
    if grid is not None:
        planner._check_grid(grid)
        P = grid.centers()
        for state, color, label in ((OCCUPIED, "tab:red", "occupied"), (UNKNOWN, "tab:blue", "occluded")):
            sel = P[grid.states == state]
            if len(sel):
                ax.scatter(*sel.T, s=4 if state == UNKNOWN else 2, color=color,
                           alpha=0.8 if state == UNKNOWN else 0.2, label=label)
    status = np.array(c.tried_status)
    for name, (color, marker) in _STATUS_STYLE.items():
        sel = c.tried_eye[status == name] if len(status) else np.zeros((0, 3))
        if len(sel):
            ax.scatter(*sel.T, s=18, color=color, marker=marker, label=f"{name} ({len(sel)})")
    for k, ch in enumerate(chosen, start=1):
        T = ch.T_world_cam
        e, z = T[:3, 3], T[:3, 2]
        ax.plot(*zip(e, np.zeros(3), strict=True), color="tab:orange", lw=0.8, ls="--")
        ax.quiver(*e, *(0.1 * z), color="tab:orange")
        ax.text(*(e + 0.02), labels[k - 1] if labels is not None else f"{k}", color="tab:orange",
                fontsize=11 if labels is None else 8, weight="bold")
    pts = np.vstack([c.tried_eye, np.zeros((1, 3))])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    ctr, r = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 0.05)
    ax.set_xlim(ctr[0] - r, ctr[0] + r)
    ax.set_ylim(ctr[1] - r, ctr[1] + r)
    ax.set_zlim(max(ctr[2] - r, -0.05), ctr[2] + r)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"sensor pose candidates: {len(c)} of {len(c.tried_status)} kept; "
                 f"{len(chosen)} chosen (numbered)", fontsize=9)
    ax.legend(loc="upper left", fontsize=7)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p)
    plt.close(fig)


def fixed_coverage(cfg: Config) -> dict[str, Any]:
    """The fixed cameras' coverage of the bin floor: the share of the grid's floor cells each
    camera sees (in its image and range, not hidden by the walls) and all of them together."""
    from binpick.robot.description import fixed_cameras

    sc = cfg.sensor
    grid = make_grid(cfg.bin, cfg.perception)
    intr = Intrinsics.from_fov(sc.width, sc.height, sc.fov_x_deg, sc.fov_y_deg)
    rim = float(cfg.bin.inner_size[2])
    seen = np.stack([static_visibility(grid, T, intr, sc.min_range, sc.max_range, rim)[:, :, 0]
                     for T in fixed_cameras(cfg)])
    return {"fixed_cameras": len(seen), "fixed_floor_coverage": [round(float(v.mean()), 4) for v in seen],
            "fixed_floor_coverage_any": round(float(seen.any(axis=0).mean()), 4)}
