"""Benchmark of the simulated cell: scene build + settle, one depth capture, one pick execution.

Runs on one core (the process is pinned to CPU 0 where the OS allows it). Prints the figures,
ratios measured in the same run, and one JSON object as the last line:

* ``scene_s``: median wall time of ``build_scene`` (layout + compile + settle), 9 parts;
  ``scene_rt`` = scene_s / simulated settle time.
* ``pick_s``: median wall time of one ``SimCell.execute`` (approach, close, lift, hold with shake,
  release); ``pick_rt`` = pick_s / simulated trial time; ``pick_overhead`` = pick_s / the wall time
  of bare ``mj_step`` calls for the same number of steps on the same scene (our control and
  contact monitoring on top of physics).
* ``capture_s``: median wall time of one 640x480 ``SimDepthSensor.capture`` (EGL depth render +
  noise model); ``capture_vs_clean`` = capture_s / the clean render alone (``capture_clean_s``).

Targets (issue 2): scene <= 0.1 s, capture <= 30 ms, pick <= 0.3 s on one core.

    python benchmarks/cell.py [--quick | --smoke]
"""

from __future__ import annotations

import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from _bench import emit, parser, size


def _grasp(T_part: np.ndarray, opening: float):
    from scipy.spatial.transform import Rotation

    from binpick.sim.cell import R_REST
    from binpick.types import GraspCommand

    yaw = np.arctan2(T_part[1, 0], T_part[0, 0])
    G = np.eye(4)
    G[:3, :3] = Rotation.from_euler("z", yaw).as_matrix() @ R_REST
    G[:3, 3] = T_part[:3, 3]
    return GraspCommand(G, opening)


def main() -> None:
    ap = parser(__doc__, quick="fewer repeats", smoke="1 scene per part, 2 captures")
    args = ap.parse_args()
    try:
        os.sched_setaffinity(0, {0})
        pinned = True
    except (AttributeError, OSError):
        pinned = False

    import mujoco

    from binpick.config import Config
    from binpick.parts import get_part
    from binpick.sim.execute import execute
    from binpick.sim.piles import build_scene

    cfg = Config()
    reps = size(args, 10, 3, 1)
    out: dict[str, object] = {"benchmark": "cell", "quick": args.quick, "pinned_one_core": pinned,
                              "repeats": reps}
    for name in ("rect", "cyl"):
        part = get_part(name)
        build_scene(cfg, part, np.random.default_rng(999))  # warm-up (imports, first compile)
        scene_t, pick_t, raw_t, sim_t, succ = [], [], [], [], []
        for seed in range(reps):
            t0 = time.perf_counter()
            cell = build_scene(cfg, part, np.random.default_rng(seed))
            scene_t.append(time.perf_counter() - t0)
            # bare physics baseline: as many steps as a trial, on a copy of the same state
            data = mujoco.MjData(cell.model)
            mujoco.mj_copyData(data, cell.model, cell.data)
            T = cell.truth_poses()[int(np.random.default_rng(seed).integers(9))]
            t0 = time.perf_counter()
            o = execute(cell, _grasp(T, 0.04))
            pick_t.append(time.perf_counter() - t0)
            sim_t.append(o.sim_time)
            succ.append(o.success)
            nsteps = round(o.sim_time / cell.model.opt.timestep)
            t0 = time.perf_counter()
            mujoco.mj_step(cell.model, data, nstep=nsteps)
            raw_t.append(time.perf_counter() - t0)
        scene_s = statistics.median(scene_t)
        pick_s = statistics.median(pick_t)
        raw_s = statistics.median(raw_t)
        out[name] = {
            "scene_s": round(scene_s, 4), "scene_rt": round(scene_s / cfg.scene.settle_time, 4),
            "pick_s": round(pick_s, 4), "pick_sim_s": round(statistics.median(sim_t), 3),
            "pick_rt": round(pick_s / statistics.median(sim_t), 4),
            "raw_steps_s": round(raw_s, 4), "pick_overhead": round(pick_s / raw_s, 2),
            "naive_success": round(float(np.mean(succ)), 2),
        }
        print(f"{name}: scene {scene_s * 1000:.1f} ms (target <= 100), pick {pick_s * 1000:.1f} ms "
              f"(target <= 300) for {statistics.median(sim_t):.2f} s simulated "
              f"(x{pick_s / statistics.median(sim_t):.3f} real time; x{pick_s / raw_s:.2f} bare mj_step)")
    out["scene_s"] = max(out["rect"]["scene_s"], out["cyl"]["scene_s"])  # type: ignore[index]
    out["pick_s"] = max(out["rect"]["pick_s"], out["cyl"]["pick_s"])  # type: ignore[index]
    # one depth capture: EGL render + noise model, 640x480, default view of a settled 9-part scene
    from binpick.sim.sensor import SimDepthSensor, default_sensor_pose

    cell = build_scene(cfg, get_part("rect"), np.random.default_rng(0))
    cell.park_hand()
    mujoco.mj_forward(cell.model, cell.data)
    T_cam = default_sensor_pose(cfg)
    with SimDepthSensor(cell.model, cell.data, cfg, np.random.default_rng(0)) as sensor:
        sensor.capture(T_cam)  # first capture: GL context, shader compilation, uploads
        cap_t, clean_t = [], []
        for _ in range(size(args, 20, 5, 2)):
            t0 = time.perf_counter()
            sensor.capture(T_cam)
            cap_t.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            sensor.render_clean(T_cam)
            clean_t.append(time.perf_counter() - t0)
    capture_s, clean_s = statistics.median(cap_t), statistics.median(clean_t)
    out["capture_s"] = round(capture_s, 4)
    out["capture_clean_s"] = round(clean_s, 4)
    out["capture_vs_clean"] = round(capture_s / clean_s, 2)
    print(f"capture: {capture_s * 1000:.1f} ms (target <= 30) for 640x480 incl. noise; clean render "
          f"{clean_s * 1000:.1f} ms (x{capture_s / clean_s:.2f} with the noise model)")
    out["targets"] = {"scene_s": 0.1, "capture_s": 0.03, "pick_s": 0.3}
    print("timings are noisy on this shared machine; the ratios are measured in the same run")
    emit(out, args)


if __name__ == "__main__":
    main()
