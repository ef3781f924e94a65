"""The physical regime of the simulated cell: a sweep of its physical levers under the naive policy.

For each setting (a set of config overrides) and each built-in part, ``--trials`` naive-policy
trials on fresh seeded scenes are run through :func:`binpick.experiments.collect.collect` (the
same code and store as ``binpick collect``; success is decided by MuJoCo in
``binpick.sim.execute``, which this script never touches), then from the stored rows:

* ``naive_success``: successes / valid trials;
* ``contact_rate``: share of valid trials in which a finger touched another part (``touched``);
* ``contact_share_of_successes``: among the successes, the share in which a finger touched a
  neighbour (the paper: 13/40 = 0.33 boxes, 17/46 = 0.37 cylinders);
* ``success_when_touched``: successes among the contact trials;
* ``cv_accuracy``: the discriminator's stratified 5-fold CV accuracy on the trials (config
  defaults: 200 trees, depth 5), against ``majority``, the accuracy of always predicting the
  more frequent outcome; ``cv_margin`` = cv_accuracy - majority.

Ratios are against the ``as_landed`` setting (the first wave's cell) measured in the same run
on the same seeds: ``success_ratio`` and ``share_ratio`` (setting / as landed) and
``cv_margin_gain`` (setting - as landed, points of accuracy).

Targets (issue 10, step 0), for both parts: naive success 0.40-0.65, contact share of
successes 0.20-0.45, cv_margin >= 0.05.

    python benchmarks/regime.py [--quick | --smoke] [--trials N] [--seed S] [--settings a,b]
        [--parts rect,cyl] [--workers W] [--keep DIR]

``--quick``: 12 trials per part of the as-landed and calibrated settings only (a smoke run of
about a minute; the figures are then noise). ``--smoke``: 6 trials of rect, as landed only. The full
sweep of docs/regime.md used ``--trials 80`` (about 12 minutes on one core).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from _bench import emit, parser, size

#: the first wave's cell: square fingertips, a bare (0.4) bin, aluminium, gaps 0-15 mm
AS_LANDED: dict[str, Any] = {
    "hand.tip_chamfer_width": 0.0,
    "hand.tip_chamfer_height": 0.0,
    "physics.bin_friction": 0.4,
    "physics.part_density": 2700.0,
    "scene.gap_range": (0.0, 0.015),
}
#: settings of the sweep: overrides applied to the config defaults (the calibrated regime)
SETTINGS: dict[str, dict[str, Any]] = {
    "as_landed": AS_LANDED,
    "gaps_0_5mm": {**AS_LANDED, "scene.gap_range": (0.0, 0.005)},
    "chamfer_gaps_steel": {**AS_LANDED, "hand.tip_chamfer_width": 0.005, "hand.tip_chamfer_height": 0.010,
                           "scene.gap_range": (0.0, 0.005), "physics.part_density": 7800.0},
    "square_tip_calibrated": {"hand.tip_chamfer_width": 0.0, "hand.tip_chamfer_height": 0.0},
    "aluminium_calibrated": {"physics.part_density": 2700.0},
    # levers tried for cylinders on top of the calibrated cell (docs/regime.md)
    "part_friction_0_6": {"physics.part_friction": 0.6},
    "gaps_0_8mm": {"scene.gap_range": (0.0, 0.008)},
    "bin_friction_0_9": {"physics.bin_friction": 0.9},
    "bin_friction_1_0": {"physics.bin_friction": 1.0},
    "calibrated": {},
}
#: the default sweep (the others are the cylinder levers, run with --settings)
MAIN_SWEEP = ("as_landed", "gaps_0_5mm", "chamfer_gaps_steel", "square_tip_calibrated",
              "aluminium_calibrated", "calibrated")
TARGETS = {"naive_success": (0.40, 0.65), "contact_share_of_successes": (0.20, 0.45), "cv_margin": 0.05}


def measure(recs: list[Any], cfg: Any) -> dict[str, Any]:
    """Regime figures of one run's trial records (see the module docstring)."""
    from binpick.errors import DataError
    from binpick.grasping.discriminator import cross_val_accuracy

    valid = [r for r in recs if r.valid and r.feature is not None]
    n = len(valid)
    succ = [r for r in valid if r.success]
    touched = [r for r in valid if r.finger_contact]
    out: dict[str, Any] = {
        "trials": len(recs), "valid": n, "successes": len(succ),
        "naive_success": len(succ) / n if n else 0.0,
        "contact_rate": len(touched) / n if n else 0.0,
        "contact_share_of_successes": sum(r.finger_contact for r in succ) / len(succ) if succ else 0.0,
        "success_when_touched": sum(r.success for r in touched) / len(touched) if touched else 0.0,
    }
    X = np.array([r.feature for r in valid], dtype=np.float64)
    y = np.array([int(r.success) for r in valid], dtype=np.int64)
    p = float(y.mean()) if n else 0.0
    out["majority"] = max(p, 1.0 - p)
    try:
        out["cv_accuracy"] = cross_val_accuracy(X, y, cfg.discriminator, X.shape[1], seed=cfg.seed, folds=5)
    except DataError:
        out["cv_accuracy"] = float("nan")
    out["cv_margin"] = out["cv_accuracy"] - out["majority"]
    return out


def in_targets(row: dict[str, Any]) -> bool:
    lo, hi = TARGETS["naive_success"]
    slo, shi = TARGETS["contact_share_of_successes"]
    return (lo <= row["naive_success"] <= hi and slo <= row["contact_share_of_successes"] <= shi
            and row["cv_margin"] >= TARGETS["cv_margin"])


def main() -> int:
    ap = parser(__doc__, quick="12 trials per part and setting",
                smoke="6 trials of rect, as landed only")
    ap.add_argument("--trials", type=int, default=None, help="trials per part and setting (default 80)")
    ap.add_argument("--seed", type=int, default=20000, help="first trial seed (default 20000)")
    ap.add_argument("--settings", default=None, help=f"comma list of {', '.join(SETTINGS)} (default: "
                    f"{','.join(MAIN_SWEEP)}; with --quick as_landed,calibrated; with --smoke as_landed)")
    ap.add_argument("--parts", default=None, help="comma list of built-in parts (default rect,cyl; "
                    "rect with --smoke)")
    ap.add_argument("--workers", type=int, default=1, help="trial processes (default 1)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the run folders here (default: temporary)")
    args = ap.parse_args()

    from binpick.config import Config, replace
    from binpick.errors import BinPickError
    from binpick.experiments.collect import collect
    from binpick.experiments.store import TrialStore

    trials = args.trials if args.trials is not None else size(args, 80, 12, 6)
    chosen = args.settings or size(args, ",".join(MAIN_SWEEP), "as_landed,calibrated", "as_landed")
    names = [s for s in chosen.split(",") if s]
    parts = [p for p in (args.parts or size(args, "rect,cyl", "rect,cyl", "rect")).split(",") if p]
    unknown = [s for s in names if s not in SETTINGS]
    if unknown or trials < 2 or args.workers < 1:
        print(f"error: unknown settings {unknown}" if unknown else "error: --trials must be >= 2 and "
              "--workers >= 1", file=sys.stderr)
        return 2
    if "as_landed" not in names:
        names.insert(0, "as_landed")  # the same-run baseline of every ratio
    t0 = time.perf_counter()
    tmp = None
    root = args.keep
    if root is None:
        tmp = tempfile.TemporaryDirectory(prefix="binpick-regime-")
        root = Path(tmp.name)
    results: dict[str, dict[str, Any]] = {}
    try:
        for name in names:
            cfg = replace(Config(seed=0), **SETTINGS[name])
            results[name] = {"overrides": {k: list(v) if isinstance(v, tuple) else v
                                           for k, v in SETTINGS[name].items()}}
            for part in parts:
                run = root / f"{name}-{part}"
                ts = time.perf_counter()
                collect(cfg, part, trials, args.seed, run, workers=args.workers)
                with TrialStore(run, create=False) as st:
                    recs = st.records()
                row = measure(recs, cfg)
                row["seconds"] = round(time.perf_counter() - ts, 1)
                results[name][part] = row
                print(f"{name:>22} {part:>4}: naive {row['successes']}/{row['valid']} "
                      f"({row['naive_success']:.0%}), contact {row['contact_rate']:.0%}, "
                      f"share of successes {row['contact_share_of_successes']:.0%}, success when "
                      f"touched {row['success_when_touched']:.0%}, CV {row['cv_accuracy']:.3f} vs "
                      f"majority {row['majority']:.3f} ({row['seconds']} s)", flush=True)
    except BinPickError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if tmp is not None:
            tmp.cleanup()
    base = results["as_landed"]
    print()
    print("| setting | part | naive success | contact | share of successes | success when touched "
          "| CV vs majority | success ratio | share ratio | targets |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        for part in parts:
            r, b = results[name][part], base[part]
            b_succ = b["naive_success"]
            r["success_ratio"] = r["naive_success"] / b_succ if b_succ else float("nan")
            b_share = b["contact_share_of_successes"]
            r["share_ratio"] = r["contact_share_of_successes"] / b_share if b_share else float("nan")
            r["cv_margin_gain"] = r["cv_margin"] - b["cv_margin"]
            r["in_targets"] = in_targets(r)
            print(f"| {name} | {part} | {r['successes']}/{r['valid']} ({r['naive_success']:.0%}) "
                  f"| {r['contact_rate']:.0%} | {r['contact_share_of_successes']:.0%} "
                  f"| {r['success_when_touched']:.0%} | {r['cv_accuracy']:.3f} vs {r['majority']:.3f} "
                  f"| {r['success_ratio']:.2f} | {r['share_ratio']:.2f} "
                  f"| {'yes' if r['in_targets'] else 'no'} |")
    summary = {"benchmark": "regime", "quick": args.quick, "trials": trials, "seed": args.seed,
               "parts": parts, "targets": TARGETS, "settings": results,
               "wall_seconds": round(time.perf_counter() - t0, 1)}
    emit(summary, args)  # NaN (CV impossible with one outcome) as null
    return 0


if __name__ == "__main__":
    sys.exit(main())
