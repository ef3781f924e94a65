"""Depth sensor benchmark: one 640x480 capture (render + noise) on one core, with same-run ratios.

    python benchmarks/sensor.py [--quick | --smoke] [--cores N]

Figures (medians over repeats, seconds, on a seeded 9-part flat ``rect`` scene, default view):
  capture_s       one ``SimDepthSensor.capture`` (EGL depth render + noise model); target <= 0.03
  render_clean_s  the EGL depth render alone
  noise_s         ``add_depth_noise`` alone on that clean image
  raycast_s       the GL-free ``mj_multiRay`` backend's clean render (the same-run baseline)
Ratios: capture / clean render (the noise model's cost), ray cast / EGL. ``*_min_s``: the fastest
repeat, the least disturbed by other processes on a shared machine.
The machine is shared: absolute times are noisy, the ratios less so.
"""

from __future__ import annotations

import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from _bench import emit, parser, size


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = parser(__doc__, quick="fewer repeats", smoke="2 repeats")
    ap.add_argument("--cores", type=int, default=1, help="CPU cores to run on (default 1)")
    args = ap.parse_args()
    if args.cores >= 1 and hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))[: args.cores]
        os.sched_setaffinity(0, set(cpus))

    import mujoco
    import numpy as np

    from binpick.config import load_config, replace
    from binpick.parts import get_part
    from binpick.sim.piles import build_scene
    from binpick.sim.sensor import SimDepthSensor, add_depth_noise, default_sensor_pose

    reps = size(args, 30, 5, 2)
    cfg = load_config()
    cell = build_scene(cfg, get_part("rect"), np.random.default_rng(3), count=9)
    cell.park_hand()
    mujoco.mj_forward(cell.model, cell.data)
    T = default_sensor_pose(cfg)
    rng = np.random.default_rng(0)

    with SimDepthSensor(cell.model, cell.data, cfg, rng) as sensor:
        t = time.perf_counter()
        sensor.open()
        sensor.capture(T)  # first capture: GL context, shader compilation, uploads
        first_s = time.perf_counter() - t
        clean = sensor.render_clean(T)
        # interleaved, so that load from other processes hits all three alike
        cap_t, clean_t, noise_t = [], [], []
        for _ in range(reps):
            cap_t.append(_median_time(lambda: sensor.capture(T), 1))
            clean_t.append(_median_time(lambda: sensor.render_clean(T), 1))
            noise_t.append(_median_time(
                lambda: add_depth_noise(clean, sensor.intrinsics, cfg.sensor, rng), 1))
        capture_s, clean_s, noise_s = (statistics.median(x) for x in (cap_t, clean_t, noise_t))
    ray = SimDepthSensor(cell.model, cell.data, replace(cfg, **{"sensor.backend": "raycast"}), rng)
    raycast_s = _median_time(lambda: ray.render_clean(T), max(2, reps // 6))
    valid = float(np.mean(clean > 0))

    result = {
        "benchmark": "sensor",
        "cores": args.cores,
        "quick": args.quick,
        "image": [cfg.sensor.width, cfg.sensor.height],
        "first_capture_s": round(first_s, 4),
        "capture_s": round(capture_s, 5),
        "capture_min_s": round(min(cap_t), 5),
        "noise_min_s": round(min(noise_t), 5),
        "render_clean_min_s": round(min(clean_t), 5),
        "render_clean_s": round(clean_s, 5),
        "noise_s": round(noise_s, 5),
        "raycast_s": round(raycast_s, 5),
        "ratio_capture_vs_clean": round(capture_s / clean_s, 2),
        "ratio_raycast_vs_egl": round(raycast_s / clean_s, 2),
        "clean_valid_fraction": round(valid, 3),
        "target_capture_s": 0.030,
        "meets_target": capture_s <= 0.030,
    }
    print(f"one 640x480 capture (EGL render + noise), {args.cores} core(s), median of {reps}:")
    print(f"  capture       {1000 * capture_s:7.1f} ms   (target <= 30 ms; "
          f"first capture {1000 * first_s:.0f} ms)")
    print(f"  clean render  {1000 * clean_s:7.1f} ms")
    print(f"  noise model   {1000 * noise_s:7.1f} ms")
    print(f"  ray cast      {1000 * raycast_s:7.1f} ms   (GL-free baseline)")
    print(f"  fastest of the repeats (least disturbed by other processes): capture "
          f"{1000 * min(cap_t):.1f} ms, clean {1000 * min(clean_t):.1f} ms, "
          f"noise {1000 * min(noise_t):.1f} ms")
    print(f"  ratios: capture / clean = {result['ratio_capture_vs_clean']:.2f}, "
          f"ray cast / EGL = {result['ratio_raycast_vs_egl']:.2f}")
    emit(result, args, sort_keys=True)


if __name__ == "__main__":
    main()
