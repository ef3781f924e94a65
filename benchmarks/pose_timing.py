"""Benchmark of perception: depth image -> segments -> poses, on seeded simulated scenes.

For each built-in part, ``--scenes`` seeded scenes (9 parts, ``flat`` layout, and ``tight`` with
0-2 mm gaps alongside) are built with ``binpick.sim.piles.build_scene`` and captured once from the
default view with the simulated sensor (``SimDepthSensor``, noise on). Perception is then timed
on one core (the process is pinned to CPU 0 where the OS allows it) with ``max_objects = 9``;
each frame is perceived ``repeats`` times (3; 1 with ``--quick``) and the fastest run counts, since
the machine is shared. The process CPU time is reported beside the wall time.

* **The paper's Table**: rows = number of detected objects (1-9: seeded ``flat`` scenes of that
  many parts, ``--scenes`` of them per part, at most 5, and the 9-part scenes above for row 9),
  columns = workers (1, and 2 on a process pool with both cores allowed); values = median seconds
  from depth image to poses, with ratios against 1 worker. A 2-thread pool is measured too, as the
  control that Open3D's ICP holds the GIL.
* **Accuracy** (ground truth from the simulator's evaluation-only ``truth_poses``): translation
  and rotation error (modulo symmetry) of matched hypotheses, detections per scene (within
  10 mm / 10 degrees), and the under-segmented fraction of segments.
* **User meshes**: the four example shapes of :mod:`binpick.shapes` (a non-convex bracket, a
  triangular prism, a ring, a tall trapezoidal prism) and the four of issue 20 (``ISSUE_SHAPES``: a
  T-bracket, a gear blank, a hexagonal prism, a stepped pin) and its symmetric prisms
  (``binpick.shapes.PRISM_SHAPES``: a pentagonal prism on its end, a hexagonal and a triangular
  bar on a side face), or ``--shapes a,b``, ``--scenes``
  seeded scenes each, ``flat`` and ``pile`` (``--meshes-only``: these rows alone): detected, errors
  modulo symmetry and time, beside the built-ins' flat figures. Scenes are 9 parts as built by the
  simulator (a pile may hold fewer when parts fall out).
  Beside "found of all", the parts the segmentation got right (one segment holds 80 % of their
  points and is 80 % theirs) and how many of those were found, and found by visible fraction
  (how much of a part's image the rest of the true scene leaves: >= 90 %, 50-90 %, < 50 %).
* **Reuse**: after the first capture one detected part is removed (a pick) and the scene captured
  again; the second perception is timed with reuse against the same state without reuse.

Prints the figures and one JSON object as the last line (keys in the issue: ``table``,
``worst_9_s``, ``reuse_speedup``, ``median_t_err_mm``, ``p90_t_err_mm``, ``median_r_err_deg``,
``p90_r_err_deg``, ``detected_of_9``, ``min_detected_of_9``, ``undersegmented_fraction``, plus the
``tight`` figures and per-stage medians).

``--smoke``: one scene per part and layout of rect only, table rows 1 and 9 with 1 and 2 process
workers, the bracket alone among the user meshes.

    python benchmarks/pose_timing.py [--quick | --smoke] [--scenes N] [--shapes a,b] [--meshes-only]
"""

from __future__ import annotations

import copy
import os
import sys
import time
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from _bench import emit, parser, size


def _pin(cpus: set[int]) -> None:
    try:
        os.sched_setaffinity(0, cpus)
    except (AttributeError, OSError):  # pragma: no cover - not every OS allows it
        pass


def _best_observe(per: Any, frame: Any, runs: int) -> tuple[Any, float]:
    """``runs`` fresh observations of ``frame`` (``per`` reset each time): the result with the least
    wall time, and the least CPU seconds."""
    best, cpu_best = None, np.inf
    for _ in range(max(1, runs)):
        per.reset()
        c0 = time.process_time()
        res = per.observe(frame)
        cpu_best = min(cpu_best, time.process_time() - c0)
        if best is None or res.timings["total"] < best.timings["total"]:
            best = res
    assert best is not None
    return best, float(cpu_best)

def _capture(cfg, part, seed: int, layout: str, count: int | None = None):
    from binpick.sim.sensor import default_sensor_pose
    from binpick.sim.world import SimWorld

    world = SimWorld.build(cfg, part, seed, layout=layout, count=count)
    frame = world.sensor.capture(world.robot.move_sensor(default_sensor_pose(cfg)))  # placed by the right arm
    return world.cell, world.sensor, frame


_STATE = ("grid", "points", "labels", "seen_at", "frames", "executed_at", "hypotheses")


def _state(per):
    """The Perceiver's memory between frames (merged cloud with its labels and the frame that last
    saw each point, grid, frame counters, hypotheses), to observe one frame twice from it."""
    return tuple(getattr(per, k) for k in _STATE)


def _restore(per, st) -> None:
    for k, v in zip(_STATE, st, strict=True):
        setattr(per, k, v)


def _bin_occluders(cfg) -> list:
    """The bin's floor slab and four walls as world meshes ``(vertices, faces)``, for the visible
    fractions (inner floor at z = 0, as the simulator builds it)."""
    import trimesh

    lx, ly, lz = cfg.bin.inner_size
    t = cfg.bin.wall_thickness
    boxes = [((lx + 2 * t, ly + 2 * t, t), (0, 0, -t / 2)),
             ((t, ly + 2 * t, lz), (lx / 2 + t / 2, 0, lz / 2)),
             ((t, ly + 2 * t, lz), (-lx / 2 - t / 2, 0, lz / 2)),
             ((lx, t, lz), (0, ly / 2 + t / 2, lz / 2)), ((lx, t, lz), (0, -ly / 2 - t / 2, lz / 2))]
    out = []
    for ext, c in boxes:
        m = trimesh.creation.box(extents=ext)
        m.apply_translation(c)
        out.append((np.asarray(m.vertices), np.asarray(m.faces)))
    return out


#: the shapes new users tried in issue 20 (generated in code, binpick.shapes): a T-bracket, a gear
#: blank of 8 teeth, a symmetric (hexagonal) prism and a stepped pin
ISSUE_SHAPES = ("tee", "gear", "hexprism", "pin")

#: visible-fraction classes of the user-mesh breakdown (share of the part's image the scene leaves)
VISIBLE_CLASSES = (("visible >= 90%", 0.9, 1.01), ("50-90%", 0.5, 0.9), ("< 50%", 0.0, 0.5))


def _user_meshes(cfg, n_scenes: int, repeats: int, all_cpus, b_t, b_r, b_det, b_time, b_cpu,
                 shapes=None) -> dict:
    """The user-mesh section: the four example shapes (or ``shapes``; generated in code, loaded
    from STL like a user's file), ``n_scenes`` seeded scenes each, ``flat`` and ``pile``; the built-ins' flat
    figures from the same run beside them. Besides "found of all" (within 10 mm / 10 deg), the
    parts are split by whether the segmentation is right for them (one segment holds at least 80 %
    of their points and is at least 80 % theirs: ``perception.evaluate.segmented_right``) and by
    how much of them the camera sees (ray casting the true scene, bin included); the error
    statistics keep every matched part. Prints the table; returns its rows."""
    import tempfile

    from binpick.parts import get_part
    from binpick.perception.evaluate import (
        detection_counts,
        found_mask,
        match_poses,
        segmented_right,
        truth_labels,
        visible_fractions,
    )
    from binpick.perception.pipeline import Perceiver
    from binpick.shapes import EXAMPLE_SHAPES, PRISM_SHAPES, write_example

    def med(x):
        return round(float(np.median(x)), 3) if len(x) else None

    def p90(x):
        return round(float(np.percentile(x, 90)), 3) if len(x) else None

    occluders = _bin_occluders(cfg)
    rows = {}
    if b_det:  # the built-ins' figures of the same run (none with --meshes-only)
        rows["builtins flat"] = {"scenes": len(b_det), "median_t_err_mm": med(b_t), "p90_t_err_mm": p90(b_t),
                                 "median_r_err_deg": med(b_r), "p90_r_err_deg": p90(b_r),
                                 "median_detected": med(b_det), "min_detected": int(min(b_det)),
                                 "median_ms": round(float(np.median(b_time)) * 1e3, 1),
                                 "median_cpu_ms": round(float(np.median(b_cpu)) * 1e3, 1)}
    with tempfile.TemporaryDirectory() as d:
        for name in shapes or EXAMPLE_SHAPES + ISSUE_SHAPES + PRISM_SHAPES:
            part = get_part(write_example(name, d))
            for layout in ("flat", "pile"):
                te, re, det, tm, cpu, parts = [], [], [], [], [], []
                seg_found, seg_n, seg_missed = 0, 0, []
                vis_found = [0] * len(VISIBLE_CLASSES)
                vis_n = [0] * len(VISIBLE_CLASSES)
                with Perceiver(cfg, part) as per:
                    for s in range(n_scenes):
                        cell, sensor, frame = _capture(cfg, part, 3000 + s, layout)
                        truth = [cell.truth_poses()[i] for i in cell.present()]
                        sensor.close()
                        _pin({min(all_cpus)})
                        # the first run builds the part's caches
                        best, c_best = _best_observe(per, frame, repeats + 1)
                        _pin(all_cpus)
                        m = match_poses(part, best.hypotheses, truth)
                        det.append(detection_counts(m, len(best.hypotheses))["detected"])
                        parts.append(len(truth))
                        te += [x.t_err * 1e3 for x in m if x.hypothesis >= 0]
                        re += [float(np.degrees(x.r_err)) for x in m if x.hypothesis >= 0]
                        tm.append(best.timings["total"])
                        cpu.append(c_best)
                        found = found_mask(m)
                        ok = segmented_right(best.labels, truth_labels(part, best.points, truth), len(truth))
                        seg_found += int(found[ok].sum())
                        seg_n += int(ok.sum())
                        seg_missed.append(int(ok.sum() - found[ok].sum()))
                        vis = visible_fractions(part, truth, frame.K, frame.T_world_cam, frame.depth.shape,
                                                occluders)
                        for k, (_label, lo, hi) in enumerate(VISIBLE_CLASSES):
                            sel = (vis >= lo) & (vis < hi)
                            vis_found[k] += int(found[sel].sum())
                            vis_n[k] += int(sel.sum())
                rows[f"{name} {layout}"] = {
                    "scenes": n_scenes, "median_t_err_mm": med(te), "p90_t_err_mm": p90(te),
                    "median_r_err_deg": med(re), "p90_r_err_deg": p90(re), "median_detected": med(det),
                    "min_detected": int(min(det)), "median_ms": round(float(np.median(tm)) * 1e3, 1),
                    "median_cpu_ms": round(float(np.median(cpu)) * 1e3, 1),
                    "parts": int(sum(parts)), "found": int(sum(det)),
                    "segmented_right": seg_n, "found_segmented_right": seg_found,
                    "max_missed_segmented_right": int(max(seg_missed)),
                    "visible": {label: {"parts": n, "found": f} for (label, _lo, _hi), n, f
                                in zip(VISIBLE_CLASSES, vis_n, vis_found, strict=True)},
                    "symmetry": part.symmetry.describe()}
                print(f"user mesh {name} {layout}: {n_scenes} scenes done", file=sys.stderr)
    print("User meshes beside the built-ins (errors modulo symmetry; detected within 10 mm / 10 deg of 9;")
    print("found|seg right: found among the parts the segmentation got right, of them, and the most")
    print("missed of them in one scene):")
    print("part layout      | t med | t p90 | r med | r p90 | det med | det min | found|seg right "
          "| ms med | cpu ms med")
    for k, r in rows.items():
        seg = "-"
        if "segmented_right" in r:
            seg = f"{r['found_segmented_right']}/{r['segmented_right']} ({r['max_missed_segmented_right']})"
        print(f"{k:17s}| {r['median_t_err_mm']:5.2f} | {r['p90_t_err_mm']:5.2f} | "
              f"{r['median_r_err_deg']:5.2f} | "
              f"{r['p90_r_err_deg']:5.2f} | {r['median_detected']:7.1f} | {r['min_detected']:7d} | "
              f"{seg:15s} | {r['median_ms']:6.1f} | {r['median_cpu_ms']:6.1f}")
    print("Found by visible fraction (share of a part's image that the scene leaves it, ray-cast truth):")
    for k, r in rows.items():
        if "visible" in r:
            print(f"{k:17s}| " + " | ".join(f"{label}: {v['found']}/{v['parts']}"
                                            for label, v in r["visible"].items()))
    return rows


def _meshes_only(args: Any, shapes: tuple[str, ...] | None) -> None:
    """``--meshes-only``: the user-mesh rows alone (``--shapes``, ``--scenes``), JSON last."""
    from binpick.config import Config, replace

    cfg = replace(Config(), **{"perception.max_objects": 9})
    all_cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else {0}
    n_scenes = args.scenes or size(args, 10, 3, 1)
    users = _user_meshes(cfg, n_scenes, size(args, 3, 1, 1), all_cpus, [], [], [], [], [],
                         shapes=shapes or size(args, None, None, ("bracket",)))
    emit({"user_meshes": users, "scenes_per_part": n_scenes,
          "load_avg": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}, args)


def main() -> None:
    ap = parser(__doc__, quick="3 scenes per part and layout, 1 repeat",
                smoke="1 rect scene per layout, table rows 1 and 9, the bracket alone")
    ap.add_argument("--scenes", type=int, default=None, help="scenes per part and layout (default 10)")
    ap.add_argument("--shapes", default=None, help="comma-separated mesh shapes of binpick.shapes for the "
                    "user-mesh rows (default: the four examples, the issue's tee, gear, hexprism, pin and "
                    "the prisms pentprism, hexbar, tribar)")
    ap.add_argument("--meshes-only", action="store_true", help="only the user-mesh rows (no built-in "
                    "table, accuracy or reuse figures)")
    args = ap.parse_args()
    shapes = tuple(args.shapes.split(",")) if args.shapes else None
    if args.meshes_only:
        _meshes_only(args, shapes)
        return
    n_scenes = args.scenes or size(args, 10, 3, 1)
    repeats = size(args, 3, 1, 1)
    parts = size(args, ("rect", "cyl"), ("rect", "cyl"), ("rect",))

    from binpick.config import Config, replace
    from binpick.parts import get_part
    from binpick.perception.evaluate import detection_counts, match_poses, segmentation_errors, truth_labels
    from binpick.perception.pipeline import Perceiver

    cfg = replace(Config(), **{"perception.max_objects": 9})
    all_cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else {0}
    ncpu = len(all_cpus)
    t_err: list[float] = []
    r_err: list[float] = []
    detected: list[int] = []
    under: list[float] = []
    worst9: list[float] = []
    cpu9: list[float] = []
    stage: dict[str, list[float]] = {}
    tight: dict[str, list[float]] = {"t": [], "r": [], "det": [], "under": [], "time": []}
    table: dict[str, dict[int, list[float]]] = {"1": {}, "2": {}, "thread_2": {}}
    reuse_on: list[float] = []
    reuse_off: list[float] = []
    reuse_pose_on: list[float] = []
    reuse_pose_off: list[float] = []
    reused_counts: list[int] = []
    frames = []

    for name in parts:
        part = get_part(name)
        for layout in ("flat", "tight"):
            for s in range(n_scenes):
                cell, sensor, frame = _capture(cfg, part, 1000 * (layout == "tight") + s, layout)
                truth = [cell.truth_poses()[i] for i in cell.present()]
                if layout == "flat":
                    frames.append((part, frame))
                _pin({min(all_cpus)})
                with Perceiver(cfg, part) as per:
                    best, cpu_best = _best_observe(per, frame, repeats)
                    m = match_poses(part, best.hypotheses, truth)
                    det = detection_counts(m, len(best.hypotheses))["detected"]
                    te = [x.t_err * 1e3 for x in m if x.hypothesis >= 0]
                    re = [float(np.degrees(x.r_err)) for x in m if x.hypothesis >= 0]
                    seg = segmentation_errors(best.labels, truth_labels(part, best.points, truth))
                    if layout == "tight":
                        tight["t"] += te
                        tight["r"] += re
                        tight["det"].append(det)
                        tight["under"].append(seg["undersegmented_fraction"])
                        tight["time"].append(best.timings["total"])
                        sensor.close()
                        continue
                    t_err += te
                    r_err += re
                    detected.append(det)
                    under.append(seg["undersegmented_fraction"])
                    worst9.append(best.timings["total"])
                    cpu9.append(cpu_best)
                    for k, v in best.timings.items():
                        stage.setdefault(k, []).append(v)
                    # A pick: remove the part of the first hypothesis, capture again.
                    per.reset()
                    per.observe(frame)
                    first = [x for x in m if x.hypothesis == 0]
                    if first:
                        cell.remove_part(cell.present()[first[0].truth])
                        frame2 = sensor.capture(frame.T_world_cam)
                        st = copy.copy(_state(per))
                        on = []
                        off = []
                        for _ in range(repeats):
                            _restore(per, st)
                            r_on = per.observe(frame2, reuse=True)
                            on.append(r_on)
                            _restore(per, st)
                            off.append(per.observe(frame2, reuse=False))
                        b_on = min(on, key=lambda r: r.timings["total"])
                        b_off = min(off, key=lambda r: r.timings["total"])
                        reuse_on.append(b_on.timings["total"])
                        reuse_off.append(b_off.timings["total"])
                        reuse_pose_on.append(b_on.timings["pose"])
                        reuse_pose_off.append(b_off.timings["pose"])
                        reused_counts.append(sum(h.reused for h in b_on.hypotheses))
                sensor.close()
            print(f"{name} {layout}: {n_scenes} scenes done", file=sys.stderr)

    # The Table: flat scenes of n parts (n = 1..9); 1 worker (one core), 2 processes, 2 threads
    # (binpick.experiments.pose_timing, what binpick reproduce uses too).
    from binpick.experiments.pose_timing import table_frames, time_table

    table_scenes = min(n_scenes, 5)
    frames_by_n = table_frames(cfg, list(parts), size(args, range(1, 9), range(1, 9), [1]), table_scenes)
    frames_by_n[9] = frames
    print(f"table: flat scenes of {sorted(frames_by_n)} parts built ({table_scenes} per part and row)",
          file=sys.stderr)
    columns = (("1", 1, "process"), ("2", 2, "process"), ("thread_2", 2, "thread"))
    for wkey, workers, backend in size(args, columns, columns, columns[:2]):
        if workers > 1 and ncpu < 2:
            continue
        t = time_table(cfg, frames_by_n, [workers], repeats, backend)
        table[wkey] = {n: [row[0]] for n, row in zip(t["objects"], t["seconds"], strict=True)}

    def med(x):
        return float(np.median(x)) if len(x) else float("nan")

    def p90(x):
        return float(np.percentile(x, 90)) if len(x) else float("nan")

    tab = {w: {n: round(med(v), 5) for n, v in rows.items()} for w, rows in table.items() if rows}
    print("Perception time, depth image -> poses [s] (median over scenes; objects = parts in the scene)")
    cols = list(tab)
    print("objects | " + " | ".join(f"workers={c}" for c in cols) + " | ratio 2/1 | ratio thread_2/1")
    for n in sorted(frames_by_n):
        vals = [tab[c].get(n, float("nan")) for c in cols]
        r2 = tab["1"][n] / tab["2"][n] if "2" in tab else float("nan")
        rt = tab["1"][n] / tab["thread_2"][n] if "thread_2" in tab else float("nan")
        print(f"{n:7d} | " + " | ".join(f"{v:.4f}" for v in vals) + f" | {r2:.2f}x | {rt:.2f}x")
    print("stages (9 objects, one core, median ms): "
          + ", ".join(f"{k} {med(v) * 1e3:.1f}" for k, v in stage.items()))
    paper9 = 9.16
    print(f"9 objects: median {med(worst9) * 1e3:.1f} ms, worst {max(worst9) * 1e3:.1f} ms wall "
          f"(CPU time: median {med(cpu9) * 1e3:.1f} ms, worst {max(cpu9) * 1e3:.1f} ms; "
          f"paper 1 thread: {paper9} s -> {paper9 / med(worst9):.0f}x)")
    print(f"flat: t err median {med(t_err):.2f} mm, p90 {p90(t_err):.2f} mm; r err median "
          f"{med(r_err):.2f} deg, p90 {p90(r_err):.2f} deg; detected of 9: median {med(detected)}, "
          f"min {min(detected)}; "
          f"under-segmented fraction {med(under):.3f} (mean {np.mean(under):.3f})")
    print(f"tight: t err median {med(tight['t']):.2f} mm, p90 {p90(tight['t']):.2f}; r err median "
          f"{med(tight['r']):.2f} deg, p90 {p90(tight['r']):.2f}; detected median {med(tight['det'])}, "
          f"min {min(tight['det'])}; under-segmented {np.mean(tight['under']):.3f}; "
          f"time median {med(tight['time']) * 1e3:.1f} ms")
    speed = med(reuse_off) / med(reuse_on) if reuse_on else float("nan")
    pose_speed = med(reuse_pose_off) / med(reuse_pose_on) if reuse_on else float("nan")
    print(f"second capture after one pick: with reuse {med(reuse_on) * 1e3:.1f} ms, without "
          f"{med(reuse_off) * 1e3:.1f} ms -> {speed:.2f}x (pose stage {pose_speed:.2f}x); "
          f"poses reused: median {med(reused_counts)} of 8")
    users = _user_meshes(cfg, n_scenes, repeats, all_cpus, t_err, r_err, detected, worst9, cpu9,
                         shapes=shapes or size(args, None, None, ("bracket",)))
    out = {
        "user_meshes": users,
        "table": {w: {str(n): v for n, v in rows.items()} for w, rows in tab.items()},
        "worst_9_s": round(max(worst9), 5), "median_9_s": round(med(worst9), 5),
        "cpu_median_9_s": round(med(cpu9), 5), "cpu_worst_9_s": round(max(cpu9), 5),
        "reuse_speedup": round(speed, 3), "reuse_pose_speedup": round(pose_speed, 3),
        "median_t_err_mm": round(med(t_err), 3), "p90_t_err_mm": round(p90(t_err), 3),
        "median_r_err_deg": round(med(r_err), 3), "p90_r_err_deg": round(p90(r_err), 3),
        "detected_of_9": med(detected), "min_detected_of_9": int(min(detected)),
        "all9_fraction": round(float(np.mean(np.array(detected) == 9)), 3),
        "undersegmented_fraction": round(float(np.mean(under)), 4),
        "tight": {"median_t_err_mm": round(med(tight["t"]), 3), "p90_t_err_mm": round(p90(tight["t"]), 3),
                  "median_r_err_deg": round(med(tight["r"]), 3), "p90_r_err_deg": round(p90(tight["r"]), 3),
                  "detected_of_9": med(tight["det"]), "min_detected_of_9": int(min(tight["det"])),
                  "undersegmented_fraction": round(float(np.mean(tight["under"])), 4),
                  "median_s": round(med(tight["time"]), 5)},
        "stages_ms": {k: round(med(v) * 1e3, 2) for k, v in stage.items()},
        "scenes_per_part": n_scenes, "source": "simulated sensor (MuJoCo EGL + noise model)",
        "load_avg": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }
    emit(out, args)


if __name__ == "__main__":
    main()
