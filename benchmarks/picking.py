"""Demo targets of the Picker: seeded bins cleared with the learned policy, up to 3 views vs 1 view.

For each part and layout, a random forest is trained on ``--train-trials`` naive trials in other
seeded bins (the demo's procedure, cached), then ``--seeds`` bins of ``scene.count`` parts are
cleared pick by pick twice: with up to ``--views`` captures per pick (iterative recognition) and
with one capture (the baseline, same seeds, same forest). Physics decides every pick.

Printed per (part, layout, views): success rate of the attempts, bins cleared completely, attempts
per part, views per pick, picks rescued by more views (first predicted failure, finally predicted
success), and the median planning round. The ratio is views-K over views-1, measured in the same run.
Targets (issue): success >= 99 % of attempts, >= 9 of 10 bins cleared, <= 1.05 attempts per part.

    python benchmarks/picking.py              # both parts, flat and tight, 10 seeds (~30-60 min)
    python benchmarks/picking.py --quick      # rect, flat, 3 seeds
    python benchmarks/picking.py --smoke      # rect, flat, 1 bin of 3 parts, forest of 8 trials
"""

from __future__ import annotations

import os
import statistics
import time

from _bench import DEMO_TRIALS, emit, parser, size


def _pin_one_core() -> bool:
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        return True
    except (AttributeError, OSError):
        return False


def main() -> None:
    ap = parser(__doc__, quick="rect, flat, 3 seeds",
                smoke="rect, flat, 1 bin of 3 parts, a forest of 8 naive trials")
    ap.add_argument("--seeds", type=int, default=None, help="bins per part and layout (default 10)")
    ap.add_argument("--parts", default=None, help="comma-separated parts (default rect,cyl)")
    ap.add_argument("--layouts", default=None, help="comma-separated layouts (default flat,tight)")
    ap.add_argument("--views", type=int, default=3, help="captures per pick at most (default 3)")
    ap.add_argument("--train-trials", type=int, default=None, help="naive trials behind the forest "
                    "(default 40; 8 with --smoke)")
    ap.add_argument("--count", type=int, default=None, help="parts per cleared bin (default the "
                    "config's scene.count; 3 with --smoke); the forest is trained on the config's")
    ap.add_argument("--config", default=None, help="TOML config")
    args = ap.parse_args()
    pinned = _pin_one_core()
    os.environ.setdefault("MUJOCO_GL", "egl")

    from binpick.config import load_config, replace
    from binpick.experiments.demo import clear_bin, demo_model
    from binpick.grasping.discriminator import Discriminator
    from binpick.grasping.swept import FeatureParams
    from binpick.parts import get_part

    seeds = args.seeds or size(args, 10, 3, 1)
    parts = (args.parts or size(args, "rect,cyl", "rect", "rect")).split(",")
    layouts = (args.layouts or size(args, "flat,tight", "flat", "flat")).split(",")
    train_trials = args.train_trials or size(args, *DEMO_TRIALS)
    base = load_config(args.config)
    count = args.count or size(args, base.scene.count, base.scene.count, 3)
    out: dict[str, object] = {"benchmark": "picking", "quick": args.quick, "seeds": seeds, "count": count,
                              "pinned_one_core": pinned, "views": args.views, "results": {}}
    results: dict[str, dict[str, object]] = {}
    t_all = time.perf_counter()
    for name in parts:
        for layout in layouts:
            cfg = replace(base, **{"scene.layout": layout})
            model, info = demo_model(cfg, name, train_trials)
            forest = Discriminator.load(model, FeatureParams.from_config(cfg.grasping, cfg.hand),
                                        get_part(name).name)
            for k in (args.views, 1):
                runs = [clear_bin(replace(cfg, seed=s, **{"scene.count": count}), name, forest, views=k,
                                  keep_rounds=False)
                        for s in range(seeds)]
                recs = [r for run in runs for r in run.records]
                attempts = sum(r.attempted for r in recs)
                picked = sum(r.success for r in recs)
                n_parts = sum(run.parts for run in runs)
                plan_s = [s for r in recs for s in r.plan_s]
                res = {
                    "success_rate": round(picked / attempts, 4) if attempts else 0.0,
                    "bins_cleared": sum(run.left == 0 for run in runs), "bins": len(runs),
                    "attempts_per_part": round(attempts / max(picked, 1), 4),
                    "cleared_fraction": round(sum(run.parts - run.left for run in runs) / n_parts, 4),
                    "views_per_pick": round(statistics.mean(len(r.views) for r in recs), 3),
                    "rescued": sum(r.rescued for r in recs),
                    "predicted_failure_executed": sum(r.outcome is not None and not r.predicted_success
                                                      for r in recs),
                    "plan_s_median": round(statistics.median(plan_s), 4),
                    "forest_cv": info.get("cv_accuracy"),
                }
                key = f"{name}/{layout}/views{k}"
                results[key] = res
                print(f"{key:20s} success {res['success_rate']:.1%}, cleared {res['bins_cleared']}/{seeds}, "
                      f"{res['attempts_per_part']:.3f} attempts/part, "
                      f"{res['views_per_pick']:.2f} views/pick, {res['rescued']} rescued, "
                      f"plan {res['plan_s_median'] * 1e3:.0f} ms", flush=True)
            a, b = results[f"{name}/{layout}/views{args.views}"], results[f"{name}/{layout}/views1"]
            ratio = a["success_rate"] / b["success_rate"] if b["success_rate"] else float("nan")
            results[f"{name}/{layout}/ratio"] = {"success_rate_views_over_1": round(ratio, 4)}
            print(f"{name}/{layout}: success rate with up to {args.views} views / with 1 view = {ratio:.3f}")
    out["results"] = results
    out["seconds"] = round(time.perf_counter() - t_all, 1)
    emit(out, args)


if __name__ == "__main__":
    main()
