"""Occlusion penalty (paper Sec. 6): ``score = S - alpha * n_b``.

``n_b`` counts the paper's *blue* cells: occluded (``UNKNOWN``) cells of the occupancy grid that
the hand may touch during its approach phase, i.e. cells that overlap the volume swept by the
two fingers (at the preshape opening, chamfered tips included: the boxes of
:func:`~binpick.hand.hand_boxes`) and the palm while moving from the approach pose to the
preshape pose, widened by ``swept_margin``. Occluded cells it cannot touch (the paper's green
ones) do not count.

Which blue cells could another view reveal? In a pile the space beside and under a top part is
hidden from every reachable sensor pose, and looking again cannot change that. Given a
``revealable`` mask (the UNKNOWN cells some view not yet used in this pick would see,
:meth:`binpick.views.ViewPlanner.revealable`), a candidate's blue cells split into revealable
ones (``n_r``, weighted ``alpha``) and hidden ones (``n_b - n_r``, weighted ``alpha_hidden``):
``score = S - alpha * n_r - alpha_hidden * (n_b - n_r)``. Without a mask every blue cell counts as
revealable (the paper's ``S - alpha * n_b``).

"May touch" is tested on cell centres: a cell counts when its centre lies inside the swept
boxes grown by half a cell on every side (exact for cells aligned with the boxes; for rotated
boxes it may also count a cell that only comes within half a cell diagonal).
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from binpick.config import GraspingConfig, HandConfig
from binpick.geometry import FloatArray
from binpick.hand import hand_boxes
from binpick.types import UNKNOWN, OccupancyGrid


class OcclusionPenalty:
    """Counts blue cells for many candidates against one occupancy grid (None: no grid, n_b = 0)."""

    def __init__(self, grid: OccupancyGrid | None, hand: HandConfig, gcfg: GraspingConfig,
                 revealable: NDArray[np.bool_] | None = None):
        """``revealable``: ``(X, Y, Z)`` cells of ``grid`` another view could reveal (None: all)."""
        self.hand, self.gcfg = hand, gcfg
        if grid is None:
            self.centers = np.zeros((0, 3))
            self.revealable = np.zeros(0, dtype=bool)
        else:
            unknown = np.asarray(grid.states) == UNKNOWN
            self.centers = grid.centers()[unknown].reshape(-1, 3)
            if revealable is not None and np.shape(revealable) != unknown.shape:
                raise ValueError(f"revealable has shape {np.shape(revealable)}, the grid {unknown.shape}")
            self.revealable = (np.ones(len(self.centers), dtype=bool) if revealable is None
                               else np.asarray(revealable, dtype=bool)[unknown])
        self.grow = gcfg.swept_margin + (grid.cell / 2 if grid is not None else 0.0)
        self.tree = cKDTree(self.centers) if len(self.centers) else None

    def blue(
        self, T_world_tcp: FloatArray, opening: ArrayLike
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """``(candidate, cell)`` index pairs of blue cells (cell indexes :attr:`centers`)."""
        T = np.asarray(T_world_tcp, dtype=np.float64).reshape(-1, 4, 4)
        th = np.broadcast_to(np.asarray(opening, dtype=np.float64), (len(T),))
        if self.tree is None or len(T) == 0:
            e = np.zeros(0, dtype=np.int64)
            return e, e
        c_loc, half = hand_boxes(self.hand, th, approach=self.hand.approach_distance, margin=self.grow)
        lo, hi = (c_loc - half).min(axis=1), (c_loc + half).max(axis=1)  # (N, 3) TCP-frame bounds
        mid = (lo + hi) / 2
        centre = np.einsum("nij,nj->ni", T[:, :3, :3], mid) + T[:, :3, 3]
        lists = self.tree.query_ball_point(
            centre, np.linalg.norm(hi - lo, axis=1) / 2 + 1e-9, return_sorted=False
        )
        lens = np.fromiter((len(a) for a in lists), dtype=np.int64, count=len(lists))
        cand = np.repeat(np.arange(len(T)), lens)
        cell = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64, count=int(lens.sum()))
        local = np.einsum("kji,kj->ki", T[cand, :3, :3], self.centers[cell] - T[cand, :3, 3])
        inside = np.zeros(len(cand), dtype=bool)
        for b in range(c_loc.shape[1]):
            inside |= np.all(np.abs(local - c_loc[cand, b]) <= half[cand, b], axis=1)
        return cand[inside], cell[inside]

    def count(self, T_world_tcp: FloatArray, opening: ArrayLike) -> NDArray[np.int64]:
        """``n_b (N,)``: blue cells of each candidate ``T_world_tcp (N, 4, 4)``."""
        T = np.asarray(T_world_tcp, dtype=np.float64).reshape(-1, 4, 4)
        cand, _ = self.blue(T, opening)
        return np.bincount(cand, minlength=len(T)).astype(np.int64)

    def count_revealable(self, T_world_tcp: FloatArray, opening: ArrayLike) -> tuple[
            NDArray[np.int64], NDArray[np.int64]]:
        """``(n_b, n_r)``, each ``(N,)``: blue cells of each candidate, and how many of them another
        view could reveal."""
        T = np.asarray(T_world_tcp, dtype=np.float64).reshape(-1, 4, 4)
        cand, cell = self.blue(T, opening)
        n_b = np.bincount(cand, minlength=len(T)).astype(np.int64)
        n_r = np.bincount(cand[self.revealable[cell]], minlength=len(T)).astype(np.int64)
        return n_b, n_r

    def revealable_blue(self, T_world_tcp: FloatArray, opening: ArrayLike) -> FloatArray:
        """``(K, 3)`` centres of the blue cells of the candidates ``T_world_tcp`` that another view
        could reveal (each cell once): what the next view should look at."""
        _, cell = self.blue(T_world_tcp, opening)
        cell = np.unique(cell[self.revealable[cell]])
        return self.centers[cell]

    def apply(self, S: FloatArray, n_b: NDArray[np.int64],
              n_r: NDArray[np.int64] | None = None) -> FloatArray:
        """``S - alpha * n_r - alpha_hidden * (n_b - n_r)`` (``n_r`` None: ``S - alpha * n_b``)."""
        nb = np.asarray(n_b, dtype=np.float64)
        nr = nb if n_r is None else np.asarray(n_r, dtype=np.float64)
        return (np.asarray(S, dtype=np.float64) - self.gcfg.alpha * nr
                - self.gcfg.alpha_hidden * (nb - nr))
