"""Robots and camera mounts: the HiroNX and the UR5e, wrist and fixed camera, clearing seeded bins.

    python benchmarks/robots.py [--quick | --smoke] [--policy naive|learned]

Four cells, each from its config: ``hironx-wrist`` (the defaults), ``hironx-fixed`` (a camera fixed
0.6 m above the bin's floor centre, in the HiroNX's base frame), ``ur5e-wrist``
(``configs/ur5e-wrist.toml``) and ``ur5e-fixed`` (``configs/ur5e-fixed.toml``). For each cell and
part (rect, cyl), ``--seeds`` seeded tray bins of ``scene.count`` parts are cleared by the same
Picker (physics decides every pick); the policy is the naive one by default (``--policy learned``:
the demo's forest, trained per cell, slow). Printed per cell and part: ``success_rate`` (of the
valid attempts), ``bins_cleared``, ``plan_s_median``; per cell: ``reachable_views`` (the view
planner's candidates: the reachable wrist poses, or the fixed cameras) and ``ik_speedup``: batch IK
(``RobotModel.ik_batch``) against a per-pose Pinocchio loop (``RobotModel.ik``) on the same
reachable targets (tool poses of seeded collision-free configurations of the picking arm), in the
same run. Targets (issue 22): the UR5e cells at the HiroNX's success (>= 97 % of attempts, >= 9 of 10
bins cleared), IK >= 5x the loop for both robots. The last line is one JSON object.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from _bench import DEMO_TRIALS, emit, parser, size  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# a camera 0.6 m above the bin's floor centre looking straight down, in the HiroNX's base frame
# (the bin's frame is 0.35 m in front of and 0.92 m above the HiroNX's base by default)
HIRONX_FIXED = {"sensor.mount": "fixed", "sensor.T_base_cam": [[0.35, 0.0, 1.52, 1.0, 0.0, 0.0, 0.0]]}


def cells() -> dict[str, tuple[Path | None, dict[str, object]]]:
    return {"hironx-wrist": (None, {}), "hironx-fixed": (None, HIRONX_FIXED),
            "ur5e-wrist": (ROOT / "configs" / "ur5e-wrist.toml", {}),
            "ur5e-fixed": (ROOT / "configs" / "ur5e-fixed.toml", {})}


def ik_speedup(robot, n_batch: int, n_loop: int) -> dict[str, float]:
    """Batch IK vs a per-pose Pinocchio loop of the picking arm on the same reachable targets."""
    rng = np.random.default_rng(2024)
    lo, hi = robot.arm_limits("left")
    q = rng.uniform(lo, hi, size=(3 * n_batch, 6))
    q = q[~robot.arm_in_collision("left", q)][:n_batch]
    T = robot.fk("left", q)
    t0 = time.perf_counter()
    _, ok = robot.ik_batch("left", T)
    t_batch = time.perf_counter() - t0
    t0 = time.perf_counter()
    sols = [robot.ik("left", t) for t in T[:n_loop]]
    t_loop = time.perf_counter() - t0
    batch_rate, loop_rate = len(T) / t_batch, n_loop / t_loop
    return {"ik_batch_per_s": round(batch_rate, 1), "ik_loop_per_s": round(loop_rate, 1),
            "ik_speedup": round(batch_rate / loop_rate, 2), "ik_batch_success": round(float(ok.mean()), 4),
            "ik_loop_success": round(float(np.mean([s is not None for s in sols])), 4)}


def main() -> None:
    ap = parser(__doc__, quick="1 bin of 5 parts per cell and part, 1000 IK targets",
                smoke="1 bin of 2 rect parts per cell, 100 IK targets")
    ap.add_argument("--seeds", type=int, default=None, help="bins per cell and part (default 10)")
    ap.add_argument("--parts", default=None, help="comma-separated parts (default rect,cyl)")
    ap.add_argument("--cells", default=None, help=f"comma-separated cells (default {','.join(cells())})")
    ap.add_argument("--count", type=int, default=None, help="parts per bin (default 9; 5 quick, 2 smoke)")
    ap.add_argument("--policy", default="naive", choices=["naive", "learned"])
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    from binpick.config import load_config, replace
    from binpick.experiments.demo import clear_bin, demo_model
    from binpick.grasping.discriminator import Discriminator
    from binpick.grasping.swept import FeatureParams
    from binpick.parts import get_part
    from binpick.picking.picker import shared_view_planner
    from binpick.robot import shared_robot_model

    seeds = args.seeds or size(args, 10, 1, 1)
    parts = (args.parts or size(args, "rect,cyl", "rect,cyl", "rect")).split(",")
    count = args.count or size(args, 9, 5, 2)
    n_batch, n_loop = size(args, (5000, 500), (1000, 200), (100, 20))
    chosen = (args.cells or ",".join(cells())).split(",")
    table = cells()
    results: dict[str, dict[str, object]] = {}
    t_all = time.perf_counter()
    for name in chosen:
        path, overrides = table[name]
        cfg = replace(load_config(path), **{"bin.preset": "tray", **overrides})
        robot = shared_robot_model(cfg)
        cell: dict[str, object] = {"reachable_views": len(shared_view_planner(cfg).candidates),
                                   **ik_speedup(robot, n_batch, n_loop)}
        for part in parts:
            forest = None
            if args.policy == "learned":
                model, _ = demo_model(cfg, part, size(args, *DEMO_TRIALS))
                forest = Discriminator.load(model, FeatureParams.from_config(cfg.grasping, cfg.hand),
                                            get_part(part).name)
            runs = [clear_bin(replace(cfg, seed=s, **{"scene.count": count}), part, forest, keep_rounds=False)
                    for s in range(seeds)]
            recs = [r for run in runs for r in run.records]
            attempts = sum(r.attempted for r in recs)
            picked = sum(r.success for r in recs)
            plan_s = [s for r in recs for s in r.plan_s]
            res = {"success_rate": round(picked / attempts, 4) if attempts else 0.0,
                   "bins_cleared": sum(run.left == 0 for run in runs), "bins": len(runs),
                   "attempts": attempts,
                   "plan_s_median": round(statistics.median(plan_s), 4) if plan_s else None}
            cell[part] = res
            print(f"{name:13s} {part:4s} success {res['success_rate']:.1%} of {attempts} attempts, cleared "
                  f"{res['bins_cleared']}/{len(runs)}, plan {res['plan_s_median']} s", flush=True)
        print(f"{name:13s} reachable views {cell['reachable_views']}, batch IK "
              f"{cell['ik_batch_per_s']:.0f}/s vs loop {cell['ik_loop_per_s']:.0f}/s: "
              f"{cell['ik_speedup']:.1f}x", flush=True)
        results[name] = cell
    emit({"benchmark": "robots", "policy": args.policy, "seeds": seeds, "count": count, "parts": parts,
          "results": results, "seconds": round(time.perf_counter() - t_all, 1)}, args)


if __name__ == "__main__":
    main()
