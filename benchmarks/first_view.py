"""Does iterative recognition rescue picks, and from which first view? (the paper's Sec. 7.4 claim)

    python benchmarks/first_view.py [--quick | --smoke] [--bins N] [--parts rect,cyl] [--config FILE]

The paper reports that 27 of 50 (object 1) and 25 of 50 (object 2) predicted successes were
first predicted failure and rescued by merging more views. In this cell the first-view rule
(fewest bin-floor cells unseen) chooses straight down at 0.45 m, which leaves almost nothing
of the bin occluded, so the Picker never looks twice (``binpick reproduce``: 0 rescues). This
benchmark measures the claim from every reachable first view instead of the rule's one:

for each built-in part, ``--bins`` fresh seeded bins (9 parts, ``cfg.scene.layout``), and for each
sensor-pose candidate that survives the view planner's filters as the *first* capture, one pick
by the Picker with the demo's forest (40 naive trials, cached), the occlusion penalty, and
either one view or up to ``views.max_views`` (3). Later views follow the Picker's own rule (the
most UNKNOWN cells). The pick is executed and judged by MuJoCo physics. This is step 7 of
``binpick reproduce`` (the same trial function), on its own and without the 150 training trials.

Figures per part and first view: tilt from straight down (deg), poses detected, predicted
success from that view alone, picks rescued (first predicted failure, then predicted success),
success rate with one view and with up to three; ``success_ratio`` = up to three / one view
(the same-run baseline). Prints the table and one JSON object as the last line.
"""

from __future__ import annotations

import os
import time
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from _bench import DEMO_TRIALS, emit, parser, size


def run(cfg: Any, parts: list[str], bins: int, progress: Any = None, trials: int = 40,
        first_views: int | None = None) -> dict[str, Any]:
    """The reproduction's first-view study (``PlannerSpec.first_view``, ``run_pick_trial``) on
    ``bins`` fresh bins per part and first view, with the demo's forest (``trials`` naive trials)
    instead of 150 trials; ``first_views``: only the first that many first views (None: all)."""
    import numpy as np

    from binpick.experiments.demo import demo_model
    from binpick.experiments.picking import PlannerSpec, run_pick_trial
    from binpick.experiments.reproduce import first_view_scores
    from binpick.grasping.discriminator import Discriminator
    from binpick.grasping.swept import FeatureParams
    from binpick.parts import get_part
    from binpick.picking.picker import shared_view_planner

    cands = shared_view_planner(cfg).candidates
    tilt = [float(np.degrees(np.arccos(np.clip(-T[2, 2], -1, 1)))) for T in cands.T_reached]
    out: dict[str, Any] = {"tilt_deg": [round(t, 1) for t in tilt],
                           "distance_m": [round(float(d), 3) for d in cands.distance], "parts": {}}
    for name in parts:
        model_path, _ = demo_model(cfg, name, trials)
        forest = Discriminator.load(model_path, FeatureParams.from_config(cfg.grasping, cfg.hand),
                                    get_part(name).name)
        rows = []
        for i in range(len(cands.T_reached))[:first_views]:
            row: dict[str, Any] = {"view": i, "tilt_deg": round(tilt[i], 1)}
            for key, views in (("one_view", 1), ("iterative", cfg.views.max_views)):
                spec = PlannerSpec(f"first_view_{i}_v{views}", max_views=views, first_view=i)
                recs = []
                for b in range(bins):
                    recs.append(run_pick_trial(cfg, name, 900_000 + b, spec, forest))
                    if progress:
                        progress()
                row[key] = first_view_scores(recs)
            one = row["one_view"]["success_rate"]
            row["success_ratio"] = round(row["iterative"]["success_rate"] / one, 3) if one else None
            rows.append(row)
        out["parts"][name] = rows
    return out


def main() -> None:
    from binpick.config import load_config, replace
    from binpick.picking.picker import shared_view_planner

    ap = parser(__doc__, quick="rect only, 2 bins",
                smoke="rect only, 1 bin, the first 2 first views, a forest of 8 naive trials")
    ap.add_argument("--bins", type=int, default=None, help="fresh bins per part and first view (default 10)")
    ap.add_argument("--parts", default=None, help="comma-separated parts (default rect,cyl)")
    ap.add_argument("--config", default=None, help="TOML config")
    a = ap.parse_args()
    cfg = replace(load_config(a.config), **{"scene.count": 9})
    parts = a.parts.split(",") if a.parts else size(a, ["rect", "cyl"], ["rect"], ["rect"])
    bins = a.bins or size(a, 10, 2, 1)
    first_views = size(a, None, None, 2)
    n = len(shared_view_planner(cfg).candidates.T_reached[:first_views])
    total = len(parts) * n * 2 * bins
    from rich.progress import Progress

    t0 = time.perf_counter()
    with Progress(transient=True) as bar:
        task = bar.add_task("picks", total=total)
        res = run(cfg, parts, bins, progress=lambda: bar.advance(task), trials=size(a, *DEMO_TRIALS),
                  first_views=first_views)
    res["bins"] = bins
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    for name, rows in res["parts"].items():
        print(f"\n{name}: {bins} fresh bins per first view, forest + penalty")
        print("view  tilt  dist  detected  pred.success  1 view  <=3 views  rescued  ratio")
        for r in rows:
            it, one = r["iterative"], r["one_view"]
            print(f"{r['view']:>4}  {r['tilt_deg']:>4.0f}  {res['distance_m'][r['view']]:.2f}  "
                  f"{one['detected_first']:>8.1f}  "
                  f"{one['predicted_success_first']:>12.0%}  {one['success_rate']:>6.0%}  "
                  f"{it['success_rate']:>9.0%}  {it['rescued']:>7}  "
                  f"{r['success_ratio'] or float('nan'):>5.2f}")
    emit(res, a)


if __name__ == "__main__":
    main()
