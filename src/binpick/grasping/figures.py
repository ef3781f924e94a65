"""Figures of the grasping stage (matplotlib, PNG), after the paper's:

* :func:`plot_grasps`: the grasp database on the part (part mesh + finger boxes of a subset);
* :func:`plot_swept_volume`: a chosen grasp's finger swept volume, the cloud around it, and the
  neighbour points inside the volume in red (the paper's "swept volume of finger motion");
* :func:`plot_feature`: the ``b_y x b_z`` feature as a 3-D bar histogram with the counts.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from binpick.config import HandConfig
from binpick.geometry import FloatArray
from binpick.grasping.database import GraspDatabase
from binpick.grasping.swept import FeatureParams, SweptFeaturizer
from binpick.hand import FINGER_BOXES, box_corners, hand_boxes
from binpick.parts import Part

_EDGES = [(a, b) for a in range(8) for bit in (4, 2, 1) if not a & bit for b in [a | bit]]


def _figure(size: tuple[float, float] = (6.0, 5.0)):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, plt.figure(figsize=size, dpi=110)


def _save(plt, fig, path: str | Path) -> Path:
    """Write ``fig`` to the PNG ``path`` (creating its folder) and close it."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p)
    plt.close(fig)
    return p


def _draw_box(
    ax, T: FloatArray, center: FloatArray, half: FloatArray, color: str, lw: float = 0.8, alpha: float = 1.0
) -> None:
    corners = box_corners(center, half) @ T[:3, :3].T + T[:3, 3]
    for a, b in _EDGES:
        ax.plot(*zip(corners[a], corners[b], strict=True), color=color, lw=lw, alpha=alpha)


def _equal_axes(ax, pts: FloatArray) -> None:
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    c, r = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-3)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)


def plot_grasps(part: Part, db: GraspDatabase, hand: HandConfig, path: str | Path, n: int = 12) -> Path:
    """PNG of the part and the finger boxes of ``n`` database grasps spread over the index range."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    plt, fig = _figure((7.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    tri = np.asarray(part.mesh.vertices)[np.asarray(part.mesh.faces)]
    ax.add_collection3d(Poly3DCollection(tri, facecolor=(0.6, 0.65, 0.75, 0.5), edgecolor="none"))
    idx: NDArray[np.int_] | list[int] = (
        np.unique(np.linspace(0, len(db) - 1, min(n, len(db))).round().astype(int)) if len(db) else []
    )
    cmap = plt.get_cmap("viridis")
    I = db.stability
    span = max(float(I.max() - I.min()), 1e-9) if len(db) else 1.0
    pts = [np.asarray(part.mesh.vertices)]
    for i in idx:
        T = db.T_obj_tcp[i]
        c, h = hand_boxes(hand, db.opening[i])
        col = cmap((I[i] - I.min()) / span)
        for b in (*FINGER_BOXES["left"], *FINGER_BOXES["right"]):  # the two fingers, tips included
            _draw_box(ax, T, c[0, b], h[0, b], col)
            pts.append(box_corners(c[0, b], h[0, b]) @ T[:3, :3].T + T[:3, 3])
        ax.quiver(*T[:3, 3], *(0.02 * T[:3, 2]), color=col, lw=1.0)
    _equal_axes(ax, np.concatenate(pts))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(
        f"{part.name}: {len(idx)} of {len(db)} grasps (colour = stability index {I.min():.2f}..{I.max():.2f})"
        if len(db)
        else f"{part.name}: empty database",
        fontsize=9,
    )
    return _save(plt, fig, path)


def plot_swept_volume(
    featurizer: SweptFeaturizer,
    T_world_tcp: FloatArray,
    opening: float,
    hyp_index: int | None,
    hand: HandConfig,
    path: str | Path,
    radius: float = 0.08,
) -> Path:
    """PNG of one grasp's swept volume: boxes, cloud within ``radius`` (grey), inside points (red)."""
    plt, fig = _figure((7.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    T = np.asarray(T_world_tcp, dtype=np.float64)
    fp = featurizer.fp
    pts = featurizer.points
    near = pts[np.linalg.norm(pts - T[:3, 3], axis=1) < radius]
    if len(near):
        ax.scatter(*near.T, s=1, c="0.6", alpha=0.5, depthshade=False)
    _, p_in, _, _ = featurizer.inside(
        T[None], np.array([opening]), None if hyp_index is None else [hyp_index]
    )
    if len(p_in):
        ax.scatter(*pts[p_in].T, s=4, c="red", depthshade=False)
    ca, ha = hand_boxes(hand, opening, approach=fp.approach_distance, margin=fp.margin)
    fingers = (*FINGER_BOXES["left"], *FINGER_BOXES["right"])
    for b in fingers:
        _draw_box(ax, T, ca[0, b], ha[0, b], "tab:blue", 0.8)  # approach-phase finger sweeps
    grasp_c = np.array([0.0, 0.0, -hand.finger_length / 2])
    grasp_h = np.array(
        [
            hand.finger_width / 2 + fp.margin,
            opening / 2 + hand.finger_thickness + fp.margin,
            hand.finger_length / 2 + fp.margin,
        ]
    )
    _draw_box(ax, T, grasp_c, grasp_h, "tab:orange", 1.2)  # grasp-phase (closing) zone
    ax.quiver(*(T[:3, 3] - 0.03 * T[:3, 2]), *(0.025 * T[:3, 2]), color="k", lw=1.2)
    allp = [box_corners(ca[0, b], ha[0, b]) @ T[:3, :3].T + T[:3, 3] for b in fingers]
    _equal_axes(ax, np.concatenate([*allp, near] if len(near) else allp))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(
        f"finger swept volume (+{fp.margin * 1000:.0f} mm margin): {len(p_in)} neighbour points inside (red)",
        fontsize=9,
    )
    return _save(plt, fig, path)


def plot_feature(feature: ArrayLike, fp: FeatureParams, path: str | Path) -> Path:
    """PNG of the feature as a ``b_y x b_z`` 3-D bar histogram, each bar labelled with its count."""
    f = np.asarray(feature, dtype=np.float64).reshape(fp.b_y, fp.b_z)
    plt, fig = _figure((6.5, 5.0))
    ax = fig.add_subplot(projection="3d")
    jy, jz = np.meshgrid(np.arange(fp.b_y), np.arange(fp.b_z), indexing="ij")
    ax.bar3d(
        jy.ravel(), jz.ravel(), np.zeros(f.size), 0.7, 0.7, f.ravel(), color="tab:red", alpha=0.8, shade=True
    )
    for a, b, v in zip(jy.ravel(), jz.ravel(), f.ravel(), strict=True):
        if v > 0:
            ax.text(a + 0.35, b + 0.35, v, f"{int(v)}", fontsize=7, ha="center")
    ax.set_xlabel(f"j_y (d / {fp.w_y * 1000:.0f} mm)")
    ax.set_ylabel(f"j_z (h / {fp.w_z * 1000:.0f} mm)")
    ax.set_zlabel("points")
    ax.set_xticks(range(fp.b_y))
    ax.set_yticks(range(fp.b_z))
    ax.set_title(f"swept-volume feature ({fp.b_y} x {fp.b_z}), {int(f.sum())} points", fontsize=9)
    return _save(plt, fig, path)


def plot_trial(
    featurizer: SweptFeaturizer, grasp, hand: HandConfig, out_dir: str | Path, stem: str
) -> tuple[Path, Path]:
    """Both figures of one planned grasp (a ``ScoredGrasp``): ``{stem}_swept.png``, ``{stem}_feature.png``."""
    d = Path(out_dir)
    c = grasp.candidate
    swept = plot_swept_volume(
        featurizer, c.T_world_tcp, c.opening, c.hypothesis, hand, d / f"{stem}_swept.png"
    )
    feat = plot_feature(grasp.feature, featurizer.fp, d / f"{stem}_feature.png")
    return swept, feat
