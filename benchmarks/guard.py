"""The frame guard's cost per frame, against the planning round it protects (same run).

    python benchmarks/guard.py [--quick | --smoke]

Seeded simulated bins (flat 9 parts, pile 20; ``--quick``: flat only; ``--smoke``: one flat bin
of 3 parts, two views) are captured from every view candidate the ViewPlanner can choose (640x480);
each frame is checked ``--repeats`` times. Figures (medians):
  guard_ms     check_frame on a legitimate frame (what every planning round pays)
  refuse_ms    check_frame on the same frame with the pose 5 cm too high (the cause search runs)
  plan_ms      one Picker planning round on the first frame (the same-run baseline)
Ratio: guard_ms / plan_ms. The last line is one JSON object.
"""

from __future__ import annotations

import os
import statistics
import time

from _bench import emit, parser

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    ap = parser(__doc__, quick="the flat bin only", smoke="one 3-part bin, two views")
    ap.add_argument("--repeats", type=int, default=None, help="checks per frame (default 20, smoke 3)")
    args = ap.parse_args()
    reps = args.repeats or (3 if args.smoke else 20)

    from binpick.config import Config, replace
    from binpick.parts import get_part
    from binpick.perception.guard import FrameGuardError, check_frame
    from binpick.picking import Picker
    from binpick.picking.picker import shared_view_planner
    from binpick.sim.world import SimWorld
    from binpick.types import DepthFrame

    cfg = Config()
    scenes = [("flat", 3, 0)] if args.smoke else [("flat", 9, 0)] if args.quick else [("flat", 9, 0),
                                                                                   ("pile", 20, 4)]
    Ts = shared_view_planner(cfg).candidates.T_reached
    if args.smoke:
        Ts = Ts[:2]
    frames = []
    for layout, count, seed in scenes:
        with SimWorld.build(replace(cfg, seed=seed), "rect", layout=layout, count=count) as world:
            world.robot.park()
            for T in Ts:
                reached = world.robot.move_sensor(T)
                if reached is not None:
                    frames.append(world.sensor.capture(reached))
    guard, refuse = [], []
    for f in frames:
        check_frame(f, cfg)  # warm
        for _ in range(reps):
            t = time.perf_counter()
            check_frame(f, cfg)
            guard.append(time.perf_counter() - t)
    high = frames[0].T_world_cam.copy()
    high[2, 3] += 0.05
    bad = DepthFrame(frames[0].depth, frames[0].K, high)
    for _ in range(max(1, reps // 5)):
        t = time.perf_counter()
        try:
            check_frame(bad, cfg)
        except FrameGuardError:
            pass
        refuse.append(time.perf_counter() - t)
    with Picker.from_config(cfg, get_part("rect")) as picker:
        picker.plan(frames[0])  # warm (grasp database, view planner)
        plans = []
        for _ in range(1 if args.smoke else 3):
            picker.reset()
            t = time.perf_counter()
            picker.plan(frames[0])
            plans.append(time.perf_counter() - t)
    out = {"frames": len(frames), "guard_ms": round(1e3 * statistics.median(guard), 2),
           "guard_p90_ms": round(1e3 * sorted(guard)[int(0.9 * (len(guard) - 1))], 2),
           "refuse_ms": round(1e3 * statistics.median(refuse), 1),
           "plan_ms": round(1e3 * statistics.median(plans), 1)}
    out["ratio_guard_to_plan"] = round(out["guard_ms"] / out["plan_ms"], 4)
    print(f"frame guard: {out['guard_ms']} ms median ({out['guard_p90_ms']} ms p90) over {len(frames)} "
          f"frames x {reps}; refusal with cause search {out['refuse_ms']} ms; planning round "
          f"{out['plan_ms']} ms; guard / plan = {out['ratio_guard_to_plan']}")
    emit(out, args, sort_keys=True)


if __name__ == "__main__":
    main()
