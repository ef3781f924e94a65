"""``binpick part check MESH``: what a user needs to know before trying their own part.

1. **Mesh.** Loaded and validated as a part (:func:`binpick.parts.load_mesh_part`: units, watertight,
   size); its extents, volume, the symmetry group found from the geometry and the stable resting
   poses with their probabilities.
2. **Grasps.** The grasp database (built or loaded from the cache): size, stability index range and
   a picture (``grasps.png``).
3. **Perception self-test.** ``scenes`` seeded scenes (in ``scene.layout``, flat by default) of
   the part in the simulated cell (``SimWorld``), one capture each from the default view: parts
   found (within 10 mm / 10 degrees), translation and rotation errors modulo symmetry, time; a
   picture of the first scene with the estimated poses drawn over the points (``perception.png``).
   Ground truth is read from the simulator here, for scoring only.
4. **Verdict**: ``ok`` when the self-test meets the perception targets (median at most 1.5 mm and
   2 degrees, at least 8 of 9 found in the median scene); ``check`` when it misses them but finds
   parts; ``unusable`` when the part cannot be used as configured (no grasps, the bin cannot hold
   the scene, no part found). Each failing reason names its cause and a fix (``problems``: problem,
   cause, fix); the report is complete either way (the CLI exits 1 on ``unusable``).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from binpick.config import Config, replace
from binpick.parts import Part, load_mesh_part

TARGET_T_MM = 1.5
TARGET_R_DEG = 2.0


def check_part(cfg: Config, mesh: str | Path, out: Path, scenes: int = 5) -> dict[str, Any]:
    """Run the checks (module doc) on the mesh file ``mesh``; pictures go to ``out``.

    Raises :class:`~binpick.errors.PartError` for a mesh that cannot be a part (``out`` is then not
    created).
    """
    part = load_mesh_part(mesh)
    out.mkdir(parents=True, exist_ok=True)
    res: dict[str, Any] = {"part": part.name, "mesh": _mesh_info(part)}
    res["grasps"] = _grasp_info(cfg, part, out)
    res["perception"] = _self_test(cfg, part, out, scenes)
    problems, unusable = _problems(cfg, res)
    res["verdict"] = "unusable" if unusable else ("check" if problems else "ok")
    res["problems"] = problems
    res["reasons"] = [f"{q['problem']} ({q['cause']}); fix: {q['fix']}" for q in problems]
    return res


def _problems(cfg: Config, res: dict[str, Any]) -> tuple[list[dict[str, str]], bool]:
    """The failing checks of a report as ``{"problem", "cause", "fix"}``, and whether the part is
    unusable as configured."""
    out: list[dict[str, str]] = []
    unusable = False
    p = res["perception"]
    if res["grasps"]["entries"] == 0:
        unusable = True
        out.append({"problem": "no grasps", "cause": "no pair of antipodal contacts fits the hand "
                    f"(opening up to {cfg.hand.stroke * 1e3:.0f} mm)",
                    "fix": "a part narrower than the hand's stroke somewhere, or a wider hand (hand.stroke)"})
    if p.get("error"):
        unusable = True
        out.append({"problem": f"no self-test scene of {cfg.scene.count} parts", "cause": p["error"],
                    "fix": "fewer parts (scene.count), a larger bin (bin.preset = \"deep\") or the pile "
                    "layout (--config with scene.layout = \"pile\")"})
        return out, unusable
    n = p["parts_per_scene"]
    if p["median_found"] < min(8, n):
        cause = _why_not_found(cfg, p)
        if p["median_found"] == 0:
            unusable = True
        out.append({"problem": f"found {p['median_found']:g} of {n} parts (median scene)", "cause": cause[0],
                    "fix": cause[1]})
    if p["median_t_err_mm"] is not None and p["median_t_err_mm"] > TARGET_T_MM:
        out.append({"problem": f"median position error {p['median_t_err_mm']} mm > {TARGET_T_MM} mm",
                    "cause": "the poses found are off (a partly seen or symmetric-looking part)",
                    "fix": "more views per pick (--views), or check the symmetry found above"})
    if p["median_r_err_deg"] is not None and p["median_r_err_deg"] > TARGET_R_DEG:
        out.append({"problem": f"median rotation error {p['median_r_err_deg']} deg > {TARGET_R_DEG} deg",
                    "cause": "the poses found are turned (a symmetry within the sensor's noise, e.g. a "
                    "prism's yaw seen from above)",
                    "fix": "a coarser symmetry tolerance if the part is meant to be symmetric, or more "
                    "views"})
    return out, unusable


def _why_not_found(cfg: Config, p: dict[str, Any]) -> tuple[str, str]:
    """Cause and fix of parts not found in the self-test, from what the scenes produced."""
    if max(p["segments"], default=0) == 0:
        return ("nothing was segmented: the parts' visible tops are smaller than the segmentation keeps "
                f"(perception.min_segment_points = {cfg.perception.min_segment_points}) or they lie "
                f"within perception.floor_margin = {cfg.perception.floor_margin * 1e3:.0f} mm of the floor",
                "a lower perception.min_segment_points, or a part that stands taller than the floor margin")
    if max(p["posed"], default=0) == 0:
        return (f"{max(p['segments'])} segments, but no pose reached perception.min_fitness = "
                f"{cfg.perception.min_fitness} (or none fits inside the part's bounding box)",
                "check the mesh's units and scale against the part you mean")
    return (f"poses were estimated ({p['posed']} per scene) but some are wrong or missing",
            "more views per pick (--views) let perception see the parts it missed")


def _mesh_info(part: Part) -> dict[str, Any]:
    Ts, probs = part.resting_poses  # modulo symmetry: a ring lies on a face or on its mantle
    poses = []
    for T, p in zip(Ts[:6], probs[:6], strict=True):
        down = T[:3, :3].T @ np.array([0.0, 0.0, -1.0])  # the part-frame direction facing the floor
        poses.append({"probability": round(float(p), 3), "down_axis": [round(float(v), 3) for v in down],
                      "height_mm": round(float(T[2, 3]) * 1e3, 1)})
    return {"extents_mm": [round(float(e) * 1e3, 2) for e in part.extents], "units": "metres",
            "watertight": bool(part.mesh.is_watertight),
            "volume_cm3": round(float(part.mesh.volume) * 1e6, 3),
            "triangles": len(part.mesh.faces), "symmetry": part.symmetry.describe(),
            "symmetry_rotations": part.symmetry.order,
            "symmetry_axis": None if part.symmetry.axis is None else [round(float(v), 3)
                                                                     for v in part.symmetry.axis],
            "stable_poses": poses}


def _grasp_info(cfg: Config, part: Part, out: Path) -> dict[str, Any]:
    from binpick.grasping.database import load_or_build
    from binpick.grasping.figures import plot_grasps

    db = load_or_build(part, cfg.hand, cfg.grasping)
    fig = plot_grasps(part, db, cfg.hand, out / "grasps.png")
    return {"entries": len(db), "stability_min": round(float(db.stability.min()), 4),
            "stability_max": round(float(db.stability.max()), 4), "figure": str(fig)}


def _self_test(cfg: Config, part: Part, out: Path, scenes: int) -> dict[str, Any]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from binpick.errors import SceneError
    from binpick.experiments.pose_timing import default_view_capture
    from binpick.perception.evaluate import detection_counts, match_poses
    from binpick.perception.pipeline import Perceiver
    from binpick.sim.world import SimWorld

    cfg = replace(cfg, **{"perception.max_objects": max(cfg.perception.max_objects, cfg.scene.count)})
    found: list[int] = []
    segments: list[int] = []
    posed: list[int] = []
    t_err: list[float] = []
    r_err: list[float] = []
    secs: list[float] = []
    figure = None
    n_parts = cfg.scene.count
    with Perceiver(cfg, part) as per:
        for s in range(scenes):
            try:
                with SimWorld.build(cfg, part, seed=cfg.seed + s) as world:  # in cfg.scene.layout
                    frame = default_view_capture(world)
                    truth = list(world.truth.poses())  # scoring only
            except SceneError as exc:  # the bin cannot hold the scene: the report says so
                return {"scenes": scenes, "parts_per_scene": cfg.scene.count, "error": str(exc), "found": [],
                        "segments": [], "posed": [], "median_found": 0.0, "median_t_err_mm": None,
                        "p90_t_err_mm": None, "median_r_err_deg": None, "p90_r_err_deg": None,
                        "median_seconds": None, "figure": None}
            per.reset()
            t0 = time.perf_counter()
            r = per.pose_deferred(per.observe(frame))
            secs.append(time.perf_counter() - t0)
            segments.append(int(r.labels.max()) + 1 if len(r.labels) else 0)
            posed.append(len(r.hypotheses))
            n_parts = len(truth)
            m = match_poses(part, r.hypotheses, truth)
            found.append(int(detection_counts(m, len(r.hypotheses))["detected"]))
            t_err += [x.t_err * 1e3 for x in m if x.hypothesis >= 0]
            r_err += [float(np.degrees(x.r_err)) for x in m if x.hypothesis >= 0]
            if figure is None:
                figure = str(_plot_poses(part, r.points, r.labels, [h.T_world_obj for h in r.hypotheses],
                                         out / "perception.png"))

    def rnd(x: list[float], q: float) -> float | None:
        return round(float(np.percentile(x, q)), 3) if x else None

    return {"scenes": scenes, "parts_per_scene": n_parts, "found": found, "segments": segments,
            "posed": posed,
            "median_found": float(np.median(found)) if found else 0.0,
            "median_t_err_mm": rnd(t_err, 50), "p90_t_err_mm": rnd(t_err, 90),
            "median_r_err_deg": rnd(r_err, 50), "p90_r_err_deg": rnd(r_err, 90),
            "median_seconds": round(float(np.median(secs)), 4) if secs else None, "figure": figure}


def _plot_poses(part: Part, points: np.ndarray, labels: np.ndarray, poses: list[np.ndarray],
                path: Path) -> Path:
    """Top view: the segmented points (grey, by segment) with each estimated pose's model outline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(6.0, 5.0), dpi=110)
    ax = fig.add_subplot()
    sel = labels >= 0
    ax.scatter(points[sel, 0], points[sel, 1], s=0.3, c=labels[sel] % 10, cmap="tab10", alpha=0.35)
    rng = np.random.default_rng(0)
    model = part.sample_surface(1500, rng)
    for i, T in enumerate(poses):
        q = model @ T[:3, :3].T + T[:3, 3]
        ax.scatter(q[:, 0], q[:, 1], s=0.2, color="k")
        ax.annotate(str(i), (float(T[0, 3]), float(T[1, 3])), color="red", fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{part.name}: {len(poses)} estimated poses (black) over the segments", fontsize=9)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
