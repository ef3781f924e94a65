"""Pictures and JSON of perception results: segments and poses, the occupancy grid per capture.

Planner-side helpers (no simulator): ``binpick perceive``, the demo and recorded frames use them.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from binpick.parts import Part
from binpick.perception.pipeline import PerceptionResult
from binpick.types import ObjectHypothesis


def hypothesis_json(h: ObjectHypothesis, m: Any) -> dict[str, Any]:
    """One hypothesis for hypotheses.json; with its ground-truth match ``m`` (or None) its errors."""
    d: dict[str, Any] = {"part": h.part, "T_world_obj": np.round(h.T_world_obj, 6).tolist(),
                         "fitness": round(h.fitness, 4), "rmse_mm": round(h.rmse * 1e3, 3),
                         "segment": h.segment, "reused": h.reused}
    if h.identity_margin is not None:  # a mixed bin: the lead of its kind over the runner-up
        d["identity_margin"] = h.identity_margin
    if m is not None:  # evaluation against the simulator's ground truth
        d.update({"truth_index": m.truth, "t_err_mm": round(m.t_err * 1e3, 3),
                  "r_err_deg": round(float(np.degrees(m.r_err)), 3)})
    return d


def plot_segments(res: PerceptionResult, part: Part | Sequence[Part], path: Path) -> None:
    """Top view: the merged cloud coloured by segment, and the estimated poses overlaid (a mixed
    bin's kinds: each pose drawn with its identified kind's outline and labelled with its name)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(12, 5.2))
    P, L = res.points, res.labels
    for ax, title in zip(axs, ("segments", "estimated poses"), strict=True):
        ok = L >= 0
        ax.scatter(P[~ok, 0], P[~ok, 1], s=0.2, c="0.7")
        ax.scatter(P[ok, 0], P[ok, 1], s=0.2, c=L[ok] % 20, cmap="tab20", vmin=0, vmax=19)
        ax.set_aspect("equal")
        ax.set_title(title)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    kinds = (part,) if isinstance(part, Part) else tuple(part)
    hulls = {p.name: np.asarray(p.mesh.convex_hull.vertices) for p in kinds}
    for h in res.hypotheses:
        hull = hulls.get(h.part, hulls[kinds[0].name])
        V = hull @ h.T_world_obj[:3, :3].T + h.T_world_obj[:3, 3]
        from scipy.spatial import ConvexHull

        ch = ConvexHull(V[:, :2])
        loop = np.r_[ch.vertices, ch.vertices[:1]]
        axs[1].plot(V[loop, 0], V[loop, 1], "k-", lw=1.0)
        c = h.T_world_obj[:3, 3]
        kind = f"{h.part} " if len(kinds) > 1 else ""
        axs[1].annotate(f"{kind}{h.fitness:.2f}{' R' if h.reused else ''}", c[:2], fontsize=7, ha="center")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_grid(res: PerceptionResult, path: Path) -> None:
    """Cells holding object points: newly captured in the last frame (red), captured before (green)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(7, 5.5))
    _draw_cells(fig.add_subplot(projection="3d"), res, "grid cells")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def captured_cells(res: PerceptionResult) -> tuple[np.ndarray, np.ndarray]:
    """``(X, Y, Z)`` masks of the cells holding object points: newly captured by the last frame, and
    captured earlier (merged from previous frames) - the paper's red and green cells (Fig. 6)."""
    now = res.grid.cells_holding(res.points[~res.previous])
    new = now & ~res.captured_before
    old = res.grid.cells_holding(res.points) & ~new
    return new, old


def _draw_cells(ax: Any, res: PerceptionResult, title: str) -> None:
    new, old = captured_cells(res)
    colors = np.zeros((*new.shape, 4))
    colors[new] = (0.85, 0.1, 0.1, 0.8)
    colors[old] = (0.1, 0.6, 0.2, 0.6)
    ax.voxels(new | old, facecolors=colors, edgecolor=(0, 0, 0, 0.15), linewidth=0.2)
    ax.set_title(f"{title}: new (red, {int(new.sum())}) / earlier (green, {int(old.sum())})", fontsize=9)
    ax.set_xlabel("x cell")
    ax.set_ylabel("y cell")
    ax.set_zlabel("z cell")
    ax.set_box_aspect(new.shape)


def plot_grid_series(results: Sequence[PerceptionResult], path: Path, max_panels: int = 9) -> None:
    """The grid cells of the last capture of each pick (up to ``max_panels`` picks), newly captured
    red and earlier green (paper Fig. 6)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = list(results)[:max_panels]
    if not shown:
        return
    cols = min(3, len(shown))
    rows = (len(shown) + cols - 1) // cols
    fig = plt.figure(figsize=(4.6 * cols, 3.9 * rows))
    for k, res in enumerate(shown):
        _draw_cells(fig.add_subplot(rows, cols, k + 1, projection="3d"), res, f"pick {k + 1}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
