"""Sensor-pose planning benchmark: occluded cells revealed by the planned next view vs a random one.

    python benchmarks/views.py [--quick | --smoke] [--scenes N] [--layout L] [--cores N] [--config FILE]

For each built-in part, ``--scenes`` seeded scenes (9 parts, ``cfg.scene.layout`` unless
``--layout``) are built with ``binpick.sim.piles.build_scene``. In each, the right arm places the
camera at the planner's first view (``ViewPlanner.first_view``; ``SimCell.move_sensor``), the
simulated sensor captures (noise on) and the ``Perceiver`` updates its occupancy grid. Then every
other valid candidate is captured in turn from that same state, and the occluded cells it reveals
are counted: UNKNOWN in the grid after the first view, observed (FREE or OCCUPIED) by the grid
update of the new frame (``update_grid`` on the frame's segmentation, as ``Perceiver.observe``).

Figures:
  revealed_ratio         revealed by the planned next view (``next_view``, first view excluded) /
                         revealed by a random valid candidate (seeded, first view excluded), summed
                         over the same scenes; target >= 1.2
  revealed_ratio_vs_mean the same against the mean over all other candidates (the expectation of
                         a random choice, less noisy)
  planned_is_best        fraction of scenes where the planned view revealed the most of all
  predicted_rank_corr    Spearman correlation of predicted (``scores``) and revealed counts
  view_planning_s        median time of ``next_view`` on those grids (one core); target <= 0.02
  scores_baseline_s      median time of the reference prediction (``predict_visible`` per
                         candidate, the same-run baseline): ``view_planning_speedup`` = it / ours
  plan_cycle_s           median of one Picker planning round for 9 parts (capture to chosen grasp,
                         physics excluded); target <= 0.1; ``plan_cycle_over_perception`` = it /
                         perception alone on the same frames (same-run baseline)
Prints the figures and one JSON object as the last line.
"""

from __future__ import annotations

import os
import statistics
import time
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from _bench import DEMO_TRIALS, emit, parser, size


def plan_cycle_seconds(cfg: Any, args: Any) -> tuple[float, float]:
    """Median seconds of one Picker planning round for 9 parts on one core (capture to chosen grasp,
    physics excluded; target <= 0.1 s), and of perception alone on the same frames (the same-run
    baseline). The forest is the demo's (trained once on 40 naive trials, cached; 8 with --smoke)."""
    from binpick.config import replace
    from binpick.experiments.demo import demo_model
    from binpick.grasping.discriminator import Discriminator
    from binpick.grasping.swept import FeatureParams
    from binpick.parts import get_part
    from binpick.perception.pipeline import Perceiver
    from binpick.picking import Picker
    from binpick.sim.world import SimWorld

    cfg = replace(cfg, **{"scene.count": 9})
    part = get_part("rect")
    model, _ = demo_model(cfg, "rect", size(args, *DEMO_TRIALS))
    forest = Discriminator.load(model, FeatureParams.from_config(cfg.grasping, cfg.hand), part.name)
    rounds, percept = [], []
    for seed in range(size(args, 8, 3, 1)):
        with SimWorld.build(cfg, part, seed) as world, Picker.from_config(cfg, part, forest) as picker:
            world.robot.park()
            looked = picker.look(world.sensor, world.robot)
            assert looked is not None
            frame = looked[1]
            for _ in range(size(args, 3, 3, 1)):
                picker.reset()
                rounds.append(picker.plan(frame).plan_s)
                with Perceiver(cfg, part) as per:
                    t = time.perf_counter()
                    per.observe(frame)
                    percept.append(time.perf_counter() - t)
    return statistics.median(rounds), statistics.median(percept)


def _median_time(fn: Any, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = parser(__doc__, quick="2 scenes per part, fewer timing repeats",
                smoke="1 rect scene, 3 timing repeats, 1 planning round")
    ap.add_argument("--scenes", type=int, default=None,
                    help="scenes per part (default 5; 2 with --quick, 1 with --smoke)")
    ap.add_argument("--layout", choices=("flat", "pile", "tight"), default=None,
                    help="scene layout (default: the config's scene.layout)")
    ap.add_argument("--cores", type=int, default=1, help="CPU cores to run on (default 1)")
    ap.add_argument("--config", default=None, help="a TOML config file (default: the built-in defaults)")
    args = ap.parse_args()
    if args.cores >= 1 and hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))[: args.cores]
        os.sched_setaffinity(0, set(cpus))
    n_scenes = args.scenes if args.scenes is not None else size(args, 5, 2, 1)
    if n_scenes < 1:
        ap.error("--scenes must be at least 1")
    reps = size(args, 100, 20, 3)

    import numpy as np
    from scipy.stats import spearmanr

    from binpick.config import load_config
    from binpick.parts import BUILTIN_PARTS, get_part
    from binpick.perception.occupancy import predict_visible, update_grid
    from binpick.perception.pipeline import Perceiver
    from binpick.perception.segment import segment_frame
    from binpick.robot import RobotModel
    from binpick.sim.piles import build_scene
    from binpick.sim.sensor import SimDepthSensor
    from binpick.types import UNKNOWN
    from binpick.views import ViewPlanner

    cfg = load_config(args.config)
    layout = args.layout or cfg.scene.layout
    t = time.perf_counter()
    planner = ViewPlanner(cfg, RobotModel.from_config(cfg))
    init_s = time.perf_counter() - t
    cands = planner.candidates
    m = len(cands)
    print(f"candidates: {m} kept of {len(cands.tried_status)}, dropped {cands.rejected}; "
          f"planner built in {init_s:.3f} s")
    first = planner.first_view()
    print(f"first view: candidate {first.index} at {np.round(first.T_world_cam[:3, 3], 3)}, "
          f"{first.score} bottom cells unseen")
    sc = cfg.sensor
    K = planner.intrinsics.K

    planned_rev, random_rev, mean_rev, best_hits, corr = [], [], [], [], []
    plan_t, base_t = [], []
    for part_name in size(args, BUILTIN_PARTS, BUILTIN_PARTS, BUILTIN_PARTS[:1]):
        part = get_part(part_name)
        for seed in range(n_scenes):
            scene_seq, sensor_seq, pick_seq = np.random.SeedSequence([seed, 17]).spawn(3)
            cell = build_scene(cfg, part, np.random.default_rng(scene_seq), layout=layout)
            T = cell.move_sensor(first.T_world_cam)
            if T is None:
                raise SystemExit("the first view is not reachable in the simulated cell")
            cell.park_hand()
            seqs = sensor_seq.spawn(m + 1)
            with SimDepthSensor(cell.model, cell.data, cfg, np.random.default_rng(seqs[m])) as sensor:
                frame = sensor.capture(T)
            with Perceiver(cfg, part) as perceiver:
                grid0 = perceiver.observe(frame).grid
            unknown0 = grid0.states == UNKNOWN
            plan_t.append(_median_time(lambda g=grid0: planner.next_view(g, exclude=[first.index]), reps))
            base_t.append(_median_time(lambda g=grid0, u=unknown0: [
                (predict_visible(g, Tc, K, sc.width, sc.height, sc.max_range) & u).sum()
                for Tc in cands.T_reached], max(3, reps // 10)))
            choice = planner.next_view(grid0, exclude=[first.index])
            assert choice is not None
            others = [i for i in range(m) if i != first.index]
            rand = int(np.random.default_rng(pick_seq).choice(others))
            revealed = {}
            for i in others:
                cell.park_hand()
                Ti = cell.move_sensor(cands.T_reached[i])
                if Ti is None:
                    raise SystemExit(f"candidate {i} is not reachable in the simulated cell")
                # each candidate's capture has its own noise stream, the same whoever chooses it
                with SimDepthSensor(cell.model, cell.data, cfg, np.random.default_rng(seqs[i])) as sensor:
                    fi = sensor.capture(Ti)
                seg = segment_frame(fi, cfg.bin, cfg.perception, part)
                _, observed = update_grid(grid0, seg.grid_points, fi.T_world_cam[:3, 3])
                revealed[i] = int((observed & unknown0).sum())
            pred = planner.scores(grid0)[others]
            rev = np.array([revealed[i] for i in others])
            planned_rev.append(revealed[choice.index])
            random_rev.append(revealed[rand])
            mean_rev.append(float(rev.mean()))
            best_hits.append(revealed[choice.index] == rev.max())
            rho = spearmanr(pred, rev).statistic if len(others) > 2 else float("nan")
            corr.append(float(rho))
            print(f"{part_name} seed {seed}: unknown after first view {int(unknown0.sum())}; revealed by "
                  f"planned (cand {choice.index}, predicted {choice.score}) {revealed[choice.index]}, "
                  f"random (cand {rand}) {revealed[rand]}, mean {rev.mean():.1f}, best {rev.max()}; "
                  f"rank corr {rho:.2f}; next_view {plan_t[-1] * 1e3:.2f} ms")

    ratio = sum(planned_rev) / max(sum(random_rev), 1)
    ratio_mean = sum(planned_rev) / max(sum(mean_rev), 1e-9)
    view_s = statistics.median(plan_t)
    base_s = statistics.median(base_t)
    cycle, percept = plan_cycle_seconds(cfg, args)
    print(f"revealed_ratio {ratio:.2f} (target >= 1.2; vs the mean of all other candidates "
          f"{ratio_mean:.2f}); planned view revealed the most in {np.mean(best_hits):.0%} of scenes; "
          f"predicted/revealed rank correlation median {np.nanmedian(corr):.2f}")
    print(f"view_planning_s {view_s * 1e3:.2f} ms (target <= 20 ms) for {m} candidates; "
          f"predict_visible per candidate {base_s * 1e3:.1f} ms -> {base_s / view_s:.0f}x")
    print(f"plan_cycle_s {cycle * 1e3:.1f} ms (target <= 100 ms) for 9 parts; perception alone "
          f"{percept * 1e3:.1f} ms -> x{cycle / percept:.2f}")
    out = {
        "benchmark": "views",
        "layout": layout,
        "scenes": len(planned_rev),
        "candidates": m,
        "rejected": cands.rejected,
        "planner_init_s": round(init_s, 4),
        "revealed_planned": int(sum(planned_rev)),
        "revealed_random": int(sum(random_rev)),
        "revealed_ratio": round(ratio, 3),
        "revealed_ratio_vs_mean": round(ratio_mean, 3),
        "planned_is_best": round(float(np.mean(best_hits)), 3),
        "predicted_rank_corr": round(float(np.nanmedian(corr)), 3),
        "view_planning_s": round(view_s, 6),
        "scores_baseline_s": round(base_s, 6),
        "view_planning_speedup": round(base_s / view_s, 2),
        "plan_cycle_s": round(cycle, 4),
        "perception_s": round(percept, 4),
        "plan_cycle_over_perception": round(cycle / percept, 3),
        "cores": args.cores,
        "load_avg": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }
    emit(out, args)


if __name__ == "__main__":
    main()
