"""Mixed bins: which kind each segment is, and clearing a bin of several kinds.

Identification: seeded bins of ``--mix`` (default rect + cyl + the T-bracket of
``binpick.shapes``, 3 each, the mesh generated in code) in each layout, one capture from the
first-trial view, every segment posed (:func:`binpick.experiments.perceive.perceive_scene`). Per
layout: the share of the hypotheses matched to a true part whose kind is right (verification:
fitness less the visible-surface violation, :mod:`binpick.perception.identify`), against the
baseline measured on the same seeds: the kind whose pose has the higher fitness alone
(``IdentifyingPool.use_violation = False``); parts detected (pose within 1 cm and 10 deg, the
right kind), median errors and the perception time.

Demo (``--demo-seeds`` > 0): bins of ``--demo-mix`` (default 4 rect + 5 cyl, flat) cleared with
the demo's policy: one forest per kind (``binpick.experiments.demo.demo_models``, cached) or the
naive policy with ``--train-trials 0``; success rate of the attempts, bins cleared, the kind
identified for each executed pick against the simulator's target. Targets (issue 20): identity
>= 99 % right, >= 9 of 10 bins cleared with >= 95 % success.

Seeds start at ``--first-seed`` (default 2000: fresh, away from the test seeds and 900-909).

    python benchmarks/mixed.py              # flat + pile, 10 seeds; demo 10 bins (~40 min)
    python benchmarks/mixed.py --quick      # flat + pile, 3 seeds; demo 2 bins
    python benchmarks/mixed.py --smoke      # flat, 1 seed of rect + cyl (2 each); demo 1 naive bin of 2 + 2
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from _bench import DEMO_TRIALS, emit, parser, size


def _mix(spec: str, meshes: Path) -> list[dict[str, Any]]:
    """``"rect:3,cyl:3,tee:3"`` as ``scene.parts`` (a name of ``binpick.shapes`` written as STL)."""
    from binpick.parts import BUILTIN_PARTS
    from binpick.shapes import write_example

    out = []
    for item in spec.split(","):
        name, n = item.split(":")
        part = name if name in BUILTIN_PARTS or Path(name).suffix else str(write_example(name, meshes))
        out.append({"part": part, "count": int(n)})
    return out


def _identify(cfg: Any, seeds: list[int], layouts: list[str]) -> dict[str, Any]:
    from binpick.config import replace
    from binpick.experiments.perceive import perceive_scene
    from binpick.mix import bin_mix
    from binpick.perception.identify import IdentifyingPool

    mix = bin_mix(cfg)
    results: dict[str, Any] = {}
    for layout in layouts:
        row: dict[str, Any] = {}
        for name, violation in (("verified", True), ("fitness_only", False)):
            IdentifyingPool.use_violation = violation
            right = wrong = detected = parts = 0
            t_err: list[float] = []
            r_err: list[float] = []
            secs: list[float] = []
            for s in seeds:
                c = replace(cfg, seed=s, **{"scene.layout": layout})
                res = perceive_scene(c, mix, views=1)
                ident = res["identification"]
                right, wrong = right + ident["right"], wrong + ident["wrong"]
                detected, parts = detected + res["detected"], parts + res["parts"]
                if res["median_t_err_mm"] is not None:
                    t_err.append(res["median_t_err_mm"])
                    r_err.append(res["median_r_err_deg"])
                secs.append(res["seconds"])
            row[name] = {"right": right, "wrong": wrong,
                         "accuracy": round(right / (right + wrong), 4) if right + wrong else None,
                         "detected": detected, "parts": parts,
                         "median_t_err_mm": round(statistics.median(t_err), 3) if t_err else None,
                         "median_r_err_deg": round(statistics.median(r_err), 3) if r_err else None,
                         "perception_s_median": round(statistics.median(secs), 3)}
        IdentifyingPool.use_violation = True
        v, b = row["verified"], row["fitness_only"]
        row["errors_fitness_only_over_verified"] = (round(b["wrong"] / v["wrong"], 3) if v["wrong"] else None)
        results[layout] = row
        print(f"identify {layout:5s} ({mix.describe()}, {len(seeds)} seeds): kind right {v['right']} / "
              f"{v['right'] + v['wrong']} ({v['accuracy']}), fitness only {b['right']} / "
              f"{b['right'] + b['wrong']} "
              f"({b['accuracy']}); detected {v['detected']} / {v['parts']}, median {v['median_t_err_mm']} mm "
              f"{v['median_r_err_deg']} deg, perception {v['perception_s_median'] * 1e3:.0f} ms", flush=True)
    return results


def _demo(cfg: Any, seeds: list[int], trials: int) -> dict[str, Any]:
    from binpick.config import replace
    from binpick.errors import DataError
    from binpick.experiments.demo import clear_bin, demo_models, mix_summary
    from binpick.grasping.discriminator import Discriminator
    from binpick.grasping.swept import FeatureParams
    from binpick.mix import bin_mix

    mix = bin_mix(cfg)
    forest: dict[str, Any] | None = None
    note = "naive"
    if trials:
        try:
            files, infos = demo_models(cfg, trials)
            fp = FeatureParams.from_config(cfg.grasping, cfg.hand)
            forest = {k: Discriminator.load(f, fp, k) for k, f in files.items()}
            note = "learned: " + ", ".join(f"{k} cv {i['cv_accuracy']:.2f}" for k, i in infos.items())
        except DataError as exc:
            note = f"naive ({exc})"
    runs = [clear_bin(replace(cfg, seed=s), None, forest, keep_rounds=False) for s in seeds]
    rows = [r for run in runs for r in run.rows]
    recs = [r for run in runs for r in run.records]
    attempts = sum(r.attempted for r in recs)
    picked = sum(r.success for r in recs)
    ident = mix_summary(mix, rows)["identification"]
    out = {"mix": mix.describe(), "layout": cfg.scene.layout, "policy": note, "bins": len(runs),
           "bins_cleared": sum(run.left == 0 for run in runs),
           "success_rate": round(picked / attempts, 4) if attempts else None, "attempts": attempts,
           "picked": picked, "parts": sum(run.parts for run in runs), "identification": ident,
           "per_bin": [{"seed": s, "left": run.left, "attempts": sum(r.attempted for r in run.records),
                        "stop": run.stop} for s, run in zip(seeds, runs, strict=True)]}
    print(f"demo {mix.describe()} ({cfg.scene.layout}, {note}): {out['bins_cleared']} of {len(runs)} bins "
          f"cleared, success {picked} / {attempts} ({out['success_rate']}), kind right {ident['right']} / "
          f"{ident['right'] + ident['wrong']} executed picks", flush=True)
    return out


def main() -> None:
    ap = parser(__doc__, quick="flat + pile, 3 seeds; demo 2 bins",
                smoke="flat, 1 seed of rect + cyl (2 each); demo 1 naive bin of 2 + 2")
    ap.add_argument("--mix", default=None, help="kinds:counts of the identification bins (default "
                    "rect:3,cyl:3,tee:3; a name of binpick.shapes or a mesh path)")
    ap.add_argument("--layouts", default=None, help="comma-separated layouts (default flat,pile)")
    ap.add_argument("--seeds", type=int, default=None, help="identification bins per layout (default 10)")
    ap.add_argument("--demo-mix", default=None, help="kinds:counts of the demo bins (default rect:4,cyl:5)")
    ap.add_argument("--demo-layout", default="flat", help="layout of the demo bins (default flat)")
    ap.add_argument("--demo-seeds", type=int, default=None, help="demo bins (default 10; 0: no demo)")
    ap.add_argument("--train-trials", type=int, default=None, help="naive trials behind each kind's forest "
                    "(default 40; 0: the naive policy)")
    ap.add_argument("--first-seed", type=int, default=2000, help="first seed (default 2000)")
    ap.add_argument("--config", default=None, help="TOML config")
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from binpick.config import load_config, replace

    base = load_config(args.config)
    t0 = time.perf_counter()
    out: dict[str, Any] = {"benchmark": "mixed", "first_seed": args.first_seed}
    with tempfile.TemporaryDirectory() as tmp:
        meshes = Path(tmp)
        spec = args.mix or size(args, "rect:3,cyl:3,tee:3", "rect:3,cyl:3,tee:3", "rect:2,cyl:2")
        layouts = (args.layouts or size(args, "flat,pile", "flat,pile", "flat")).split(",")
        n = args.seeds if args.seeds is not None else size(args, 10, 3, 1)
        seeds = list(range(args.first_seed, args.first_seed + n))
        cfg = replace(base, **{"scene.parts": _mix(spec, meshes)})
        out["identification"] = _identify(cfg, seeds, layouts) if n else {}
        n_demo = args.demo_seeds if args.demo_seeds is not None else size(args, 10, 2, 1)
        if n_demo:
            demo_spec = args.demo_mix or size(args, "rect:4,cyl:5", "rect:4,cyl:5", "rect:2,cyl:2")
            trials = args.train_trials if args.train_trials is not None else size(args, DEMO_TRIALS[0],
                                                                                   DEMO_TRIALS[1], 0)
            dcfg = replace(base, **{"scene.parts": _mix(demo_spec, meshes), "scene.layout": args.demo_layout})
            out["demo"] = _demo(dcfg, list(range(args.first_seed, args.first_seed + n_demo)), trials)
    out["seconds"] = round(time.perf_counter() - t0, 1)
    emit(out, args)


if __name__ == "__main__":
    main()
