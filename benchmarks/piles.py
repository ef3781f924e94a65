"""Piles where looking again should pay (issue 18): the demo's loop in deep piles, up to 3 views vs 1.

For each part (rect, cyl) and bin row, the demo's forest is trained on ``--train-trials`` naive
trials in that row's bin, layout and count (``binpick.experiments.demo.demo_model``, cached), then
the same seeded bins are cleared pick by pick (``binpick.experiments.demo.clear_bin``, the demo's
loop) with up to ``--views`` captures per pick and with exactly one, on the same seeds and forest.
Physics decides every pick. Rows:

* ``tray-9``: the paper's 9 parts in a tray pile (the baseline of ``plan_ratio``);
* ``tray-cap``: a pile at the tray's capacity (``binpick.sim.piles.pile_capacity``: 29 rect, 19 cyl);
* ``deep-30``: 30 parts in a pile in the deep bin (``bin.preset = "deep"``).

Every pile settles until at rest (``scene.settle_until_rest``) before the first capture.

Keys per row and view count: ``success_rate`` (of the attempts), ``bins_cleared``,
``cleared_fraction`` (of the parts), ``views_per_pick``, ``rescued`` (first view predicted failure,
executed a predicted success that succeeded), ``predicted_failure_executed``, ``plan_s_median`` (one
planning round, frame to chosen grasp), ``sim_s_median`` (a bin's time outside planning: building
and settling it, the picks' physics, set-up); per row
``success_gain_views`` (K views minus 1 view, points) and ``plan_ratio`` (this row's plan_s median
over the 9-part tray's, same run, same part, K views). ``plan_cpu_s_median`` and
``plan_cpu_ratio``: the same from the process's CPU time of each round (wall time on a shared
machine counts the other processes' load too, which changes while a run goes on). ``failures``
counts why picks failed or bins stopped; ``pushes`` (with ``views.on_failure = "push"``) the pushes
made, not counted as attempts, and ``push_followed_by`` what the pushing picks did next (per bin:
``push_views``, the captures before pushes, not in ``views_per_pick``, and ``pushed``);
``failed_picks_truth`` how many failed picks had, in
truth before they ran, other parts' points inside the fingers' swept volume or a part resting on
the target (``binpick.sim.diagnose``). ``pose_by_visible``: at each bin's first round (the
whole pile), per visible-fraction class (share of a part's image the pile leaves it, ray-cast
truth), the parts, how many a posed hypothesis matched, and their median position / rotation
error.

Every bin is appended to ``--out``/bins.jsonl as it finishes; rerunning the same command skips
the stored bins (an interrupted run loses only the bin in flight). A progress bar goes to stderr;
the JSON summary is the last line of stdout.

    python benchmarks/piles.py            # 10 seeds (900-909) per row: hours on one core
    python benchmarks/piles.py --quick    # 3 seeds (900-902)
    python benchmarks/piles.py --smoke    # rect, 1 seed, 3- and 4-part piles, naive policy: seconds
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

# one BLAS thread: the run is pinned to one core, where more threads only fight over it
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _bench import emit, parser
from picking import _pin_one_core  # the same one-core pinning as the picking benchmark
from pose_timing import VISIBLE_CLASSES, _bin_occluders

SEED0 = 900  # fresh seeds, outside the 0-99 the tests and docs use


def _rows(smoke: bool, counts: dict[str, int]) -> list[tuple[str, str, int]]:
    """(row name, bin preset, part count) of each bin row; counts: the tray's capacity per part."""
    if smoke:
        return [("tray-3", "tray", 3), ("deep-4", "deep", 4)]
    return [("tray-9", "tray", 9), ("tray-cap", "tray", counts["tray"]), ("deep-30", "deep", 30)]


def _grasp_key(T: Any) -> bytes:
    """A planned grasp's TCP pose as a dictionary key (the executed grasp is a round's best)."""
    return np.round(np.asarray(T, dtype=np.float64), 7).tobytes()


def _bin_entry(run: Any, sim_s: float, plan_cpu: list[float],
               around: dict[bytes, Any] | None = None) -> dict[str, Any]:
    """What one cleared bin contributes to a row (JSON-able); ``plan_cpu``: each round's CPU
    seconds; ``around``: each round's best grasp's :class:`~binpick.sim.diagnose.GraspSurroundings`
    (evaluation only) by :func:`_grasp_key`."""
    recs = run.records
    around = around or {}

    def truth(r: Any) -> list[Any]:
        s = around.get(_grasp_key(r.executed.candidate.T_world_tcp))
        return [None, None] if s is None else [s.in_volume[0], len(s.resting_on)]

    why = Counter(re.sub(r"\d+(\.\d+)?", "#", r.reason.split(" (")[0])  # "stalled # mm short ..."
                  for r in run.rows if r.outcome != "success")
    pushes = [p for r in recs for p in r.pushes]
    return {
        "parts": run.parts, "left": run.left, "stop": run.stop,
        "stop_reason": run.rows[-1].reason if run.rows and run.left else "",
        "attempts": sum(r.attempted for r in recs), "picked": sum(r.success for r in recs),
        "views": [len(r.views) for r in recs], "rescued": sum(r.rescued for r in recs),
        "predicted_failure_executed": sum(r.outcome is not None and not r.predicted_success for r in recs),
        "plan_s": [round(s, 4) for r in recs for s in r.plan_s], "sim_s": round(sim_s, 3),
        "plan_cpu_s": [round(s, 4) for s in plan_cpu],
        "failures": dict(why),
        # views.on_failure "push": pushes made (not attempts), captures before them, and per pick that
        # pushed: [pushes, trigger of the first, then: "predicted success" / "predicted failure" /
        # the stop reason, the grasp's success (None: nothing executed), how far each push moved
        # its target in truth (mm, evaluation only)]
        "pushes": len(pushes), "push_views": sum(len(p.views) for p in pushes),
        "pushed": [[len(r.pushes), r.pushes[0].trigger,
                    r.stop or ("predicted success" if r.predicted_success else "predicted failure"),
                    r.success if r.attempted else None,
                    [_moved_mm(p) for p in r.pushes]] for r in recs if r.pushes],
        # each executed pick: captures, S, blue cells, revealable blue cells, score, success (the
        # data of the alpha sweep in docs/piles.md), then from the truth before it ran: other parts'
        # surface points inside the fingers' swept volume (2 mm margin, of 2000 per part) and parts
        # resting on the target (the failure table of docs/piles.md)
        "picks": [[len(r.views), round(r.executed.S, 4), r.executed.n_b, r.executed.n_r,
                   round(r.executed.score, 4), r.success, *truth(r)] for r in recs
                  if r.executed is not None and r.attempted],
    }


def _modes(args: argparse.Namespace) -> tuple[int, ...]:
    """The view limits each row runs: ``--views`` and 1, or ``--views`` alone (``--no-single``)."""
    return (args.views,) if args.no_single or args.views == 1 else (args.views, 1)


def _moved_mm(push: Any) -> float | None:
    """How far a push moved its target in truth (mm; the simulator's evaluation-only extras), None
    when nothing was pushed."""
    x = push.outcome.extras.get("truth_target_moved")
    return round(1e3 * x, 1) if push.outcome.valid and x is not None else None


def _cpu_timed(picker: Any, into: list[float]) -> Any:
    """``picker`` with each planning round's CPU seconds (this process) appended to ``into``."""
    plan = picker.plan

    def timed(frame: Any) -> Any:
        c0 = time.process_time()
        rnd = plan(frame)
        into.append(time.process_time() - c0)
        return rnd

    picker.plan = timed
    return picker


def _pose_by_visible(world: Any, rnd: Any, part: Any, cfg: Any) -> list[list[Any]]:
    """At a bin's first planning round (the whole pile, evaluation only): per part in the bin,
    ``[visible fraction, position error mm, rotation error deg]`` of the hypothesis matched to it
    (within 30 mm; errors None when no posed hypothesis matched it: hidden, unsegmented, or not
    posed yet because perception poses the top layer first)."""
    from binpick.perception.evaluate import match_poses, visible_fractions

    truth = list(world.truth.poses())
    if not truth:
        return [[]]
    frame = rnd.frame
    vis = visible_fractions(part, truth, frame.K, frame.T_world_cam, frame.depth.shape,
                            _bin_occluders(cfg))
    by_truth = {m.truth: m for m in match_poses(part, rnd.perception.hypotheses, truth)}
    out = []
    for i, v in enumerate(vis):
        m = by_truth.get(i)
        ok = m is not None and m.hypothesis >= 0
        out.append([round(float(v), 3), round(1e3 * m.t_err, 2) if ok else None,
                    round(float(np.degrees(m.r_err)), 2) if ok else None])
    return out


def _pose_summary(bins: list[dict[str, Any]]) -> dict[str, Any]:
    """Per visible-fraction class: parts, posed-and-matched, median position / rotation error."""
    rows = [r for b in bins for r in b.get("pose_by_visible", [[]]) if r]
    out = {}
    for label, lo, hi in VISIBLE_CLASSES:
        sel = [r for r in rows if lo <= r[0] < hi]
        got = [r for r in sel if r[1] is not None]
        out[label] = {"parts": len(sel), "posed": len(got),
                      "median_t_err_mm": round(statistics.median(r[1] for r in got), 2) if got else None,
                      "median_r_err_deg": round(statistics.median(r[2] for r in got), 2) if got else None}
    return out


def _failed_truth(bins: list[dict[str, Any]]) -> dict[str, int]:
    """Of the failed executed picks (evaluation only): how many had other parts' points inside the
    fingers' swept volume, how many a part resting on the target (bins stored before this log
    carry neither and are not counted)."""
    failed = [p for b in bins for p in b.get("picks", []) if not p[5] and len(p) > 7 and p[6] is not None]
    return {"failed": len(failed), "neighbour_in_path": sum(p[6] > 0 for p in failed),
            "resting_on_target": sum(p[7] > 0 for p in failed)}


def _push_followups(bins: list[dict[str, Any]]) -> dict[str, int]:
    """What the picks that pushed did next: "<after the push>: <outcome>" counts, e.g.
    "predicted success: success", "predicted failure: failure", "no feasible grasp: none"."""
    c: Counter[str] = Counter()
    for b in bins:
        for p in b.get("pushed", []):
            c[f"{p[2]}: {'none' if p[3] is None else 'success' if p[3] else 'failure'}"] += 1
    return dict(c.most_common())


def _summarise(entries: list[dict[str, Any]]) -> dict[str, Any]:
    """A row's figures over its bins; a seed whose pile spilled while it settled (no bin to clear,
    the same in both view modes) is counted in ``bins_spilled`` and left out of the rest."""
    bins = [b for b in entries if "spilled" not in b]
    attempts = sum(b["attempts"] for b in bins)
    picked = sum(b["picked"] for b in bins)
    views = [v for b in bins for v in b["views"]]
    plan_s = [s for b in bins for s in b["plan_s"]]
    plan_cpu = [s for b in bins for s in b.get("plan_cpu_s", [])]  # bins stored before it: none
    why: Counter[str] = Counter()
    for b in bins:
        why.update(b["failures"])
    return {
        "success_rate": round(picked / attempts, 4) if attempts else 0.0,
        "bins_cleared": sum(b["left"] == 0 for b in bins), "bins": len(bins),
        "bins_spilled": len(entries) - len(bins),
        "cleared_fraction": round(sum(b["parts"] - b["left"] for b in bins)
                                  / max(sum(b["parts"] for b in bins), 1), 4),
        "views_per_pick": round(statistics.mean(views), 3) if views else 0.0,
        "rescued": sum(b["rescued"] for b in bins),
        "predicted_failure_executed": sum(b["predicted_failure_executed"] for b in bins),
        "picks": len(views),
        "plan_s_median": round(statistics.median(plan_s), 4) if plan_s else None,
        "plan_s_max": round(max(plan_s), 4) if plan_s else None,
        "plan_cpu_s_median": round(statistics.median(plan_cpu), 4) if plan_cpu else None,
        "plan_cpu_s_max": round(max(plan_cpu), 4) if plan_cpu else None,
        "sim_s_median": round(statistics.median(b["sim_s"] for b in bins), 3) if bins else None,
        "failures": dict(why.most_common()),
        "pushes": sum(b.get("pushes", 0) for b in bins),  # bins stored before pushes existed: none
        "push_followed_by": _push_followups(bins),
        "failed_picks_truth": _failed_truth(bins),
        "pose_by_visible": _pose_summary(bins),
    }


def main() -> None:
    ap = parser(__doc__, quick="3 seeds per row", smoke="rect, 1 seed, 3- and 4-part piles, naive policy")
    ap.add_argument("--seeds", type=int, default=None, help="bins per row (default 10; --quick 3)")
    ap.add_argument("--parts", default=None, help="comma-separated parts (default rect,cyl)")
    ap.add_argument("--rows", default=None, help="comma-separated rows (default tray-9,tray-cap,deep-30)")
    ap.add_argument("--views", type=int, default=3, help="captures per pick at most (default 3)")
    ap.add_argument("--no-single", action="store_true", help="skip the 1-view runs (a sweep of planner "
                    "settings on tuning seeds; no success_gain_views)")
    ap.add_argument("--train-trials", type=int, default=None, help="naive trials for the forest (default 40; "
                    "--smoke 0: the naive policy)")
    ap.add_argument("--config", default=None, help="TOML config the rows start from")
    ap.add_argument("--forests", default=None, help="folder of frozen forests, one per part and row: read "
                    "when present, else trained and stored there (a sweep over planner settings then "
                    "keeps its forests while the code or config changes)")
    ap.add_argument("--seed0", type=int, default=SEED0, help=f"first seed (default {SEED0})")
    ap.add_argument("--out", default=None, help="folder of bins.jsonl (default runs/bench-piles-<mode>)")
    args = ap.parse_args()
    pinned = _pin_one_core()
    os.environ.setdefault("MUJOCO_GL", "egl")

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from binpick.config import load_config, replace
    from binpick.errors import SceneSeedError
    from binpick.experiments.demo import clear_bin, demo_model
    from binpick.grasping.discriminator import Discriminator
    from binpick.grasping.swept import FeatureParams
    from binpick.parts import get_part
    from binpick.picking import Picker
    from binpick.sim.diagnose import grasp_surroundings
    from binpick.sim.piles import pile_capacity

    mode = "smoke" if args.smoke else ("quick" if args.quick else "full")
    seeds = args.seeds or (1 if args.smoke else 3 if args.quick else 10)
    parts = (args.parts or ("rect" if args.smoke else "rect,cyl")).split(",")
    trials = args.train_trials if args.train_trials is not None else (0 if args.smoke else 40)
    base = replace(load_config(args.config), **{"scene.layout": "pile", "scene.settle_until_rest": True})
    out_dir = Path(args.out or f"runs/bench-piles-{mode}")
    out_dir.mkdir(parents=True, exist_ok=True)
    store = out_dir / "bins.jsonl"
    done: dict[str, dict[str, Any]] = {}
    if store.is_file():
        for line in store.read_text().splitlines():
            if line.strip():
                e = json.loads(line)
                done[e["key"]] = e
    plan: list[tuple[str, str, Any]] = []  # (part, row, cfg)
    for name in parts:
        tray_cap = pile_capacity(replace(base, **{"bin.preset": "tray"}), get_part(name))
        for row, preset, count in _rows(args.smoke, {"tray": tray_cap}):
            if args.rows and row not in args.rows.split(","):
                continue
            plan.append((name, row, replace(base, **{"bin.preset": preset, "scene.count": count})))
    total = len(plan) * seeds * 2
    results: dict[str, Any] = {}
    t_all = time.perf_counter()
    with Progress(TextColumn("[bold]piles[/] {task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeRemainingColumn(), console=Console(stderr=True)) as bar, store.open("a") as fh:
        task = bar.add_task("", total=total)
        for name, row, cfg in plan:
            forest, info = None, {}
            if trials > 0:
                frozen = Path(args.forests) / f"{name}-{row}-{trials}" if args.forests else None
                if frozen is not None and (frozen / "info.json").is_file():
                    model, info = frozen / "model.skops", json.loads((frozen / "info.json").read_text())
                else:
                    bar.update(task, description=f"{name}/{row}: training on {trials} naive trials")
                    model, info = demo_model(cfg, name, trials)
                    if frozen is not None:
                        frozen.mkdir(parents=True, exist_ok=True)
                        shutil.copy2(model, frozen / "model.skops")
                        (frozen / "info.json").write_text(json.dumps(info, default=str))
                forest = Discriminator.load(model, FeatureParams.from_config(cfg.grasping, cfg.hand),
                                            get_part(name).name)
            row_out: dict[str, Any] = {"bin": cfg.bin.preset, "count": cfg.scene.count,
                                       "forest_cv": info.get("cv_accuracy"),
                                       "forest_successes": info.get("successes")}
            for k in _modes(args):
                bins = []
                for s in range(args.seed0, args.seed0 + seeds):
                    key = f"{mode}/{name}/{row}/views{k}/seed{s}/train{trials}"
                    if key not in done:
                        bar.update(task, description=f"{name}/{row}/views{k} seed {s}")
                        t0 = time.perf_counter()
                        first: list[list[Any]] = []
                        around: dict[bytes, Any] = {}

                        def at_first_round(w: Any, _picker: Any, rnd: Any, first: list = first,
                                           part: Any = get_part(name), cfg: Any = cfg,
                                           around: dict = around) -> None:
                            if not first:
                                first.extend(_pose_by_visible(w, rnd, part, cfg))
                            if rnd.best is not None:  # the truth around it, before it may run
                                around[_grasp_key(rnd.best.candidate.T_world_tcp)] = grasp_surroundings(
                                    w.cell, rnd.best.command(cfg.hand.approach_distance),
                                    FeatureParams.from_config(cfg.grasping, cfg.hand))

                        plan_cpu: list[float] = []
                        try:
                            with _cpu_timed(Picker.from_config(replace(cfg, seed=s), get_part(name), forest,
                                                               max_views=k), plan_cpu) as picker:
                                run = clear_bin(replace(cfg, seed=s), name, None, keep_rounds=False,
                                                on_round=at_first_round, picker=picker)
                        except SceneSeedError as e:  # this seed's pile spilled: no bin, the run goes on
                            entry = {"key": key, "spilled": str(e)}
                        else:
                            total_s = time.perf_counter() - t0
                            entry = _bin_entry(run, total_s - sum(sum(r.plan_s) for r in run.records),
                                               plan_cpu, around)
                            entry["pose_by_visible"] = first or [[]]
                            entry.update(key=key, seconds=round(total_s, 2))
                        fh.write(json.dumps(entry) + "\n")
                        fh.flush()
                        done[key] = entry
                    bins.append(done[key])
                    bar.advance(task)
                row_out[f"views{k}"] = _summarise(bins)
            if "views1" in row_out:
                a, b = row_out[f"views{args.views}"], row_out["views1"]
                row_out["success_gain_views"] = round(100 * (a["success_rate"] - b["success_rate"]), 2)
                row_out["bins_cleared_gain_views"] = a["bins_cleared"] - b["bins_cleared"]
            results[f"{name}/{row}"] = row_out
    for name in parts:
        rows = {r: results[f"{name}/{r}"] for r in (row for row, _, _ in _rows(args.smoke, {"tray": 0}))
                if f"{name}/{r}" in results}
        baseline = next(iter(rows.values()), None)
        for res in rows.values():
            for key, fig in (("plan_ratio", "plan_s_median"), ("plan_cpu_ratio", "plan_cpu_s_median")):
                b0 = None if baseline is None else baseline[f"views{args.views}"][fig]
                p = res[f"views{args.views}"][fig]
                res[key] = round(p / b0, 3) if p and b0 else None
    print(f"{'row':22s} {'views':>5} {'success':>8} {'cleared':>8} {'parts':>6} {'v/pick':>6} {'rescued':>7} "
          f"{'pf exec':>7} {'plan ms':>7} {'ratio':>5} {'cpu ms':>6} {'ratio':>5}  failures")
    for key, res in results.items():
        for k in _modes(args):
            r = res[f"views{k}"]
            ratio = res["plan_ratio"] if k == args.views and res.get("plan_ratio") is not None else ""
            plan_ms = f"{1e3 * r['plan_s_median']:.0f}" if r["plan_s_median"] else "-"
            cpu_ms = f"{1e3 * r['plan_cpu_s_median']:.0f}" if r["plan_cpu_s_median"] else "-"
            cpu_ratio = res.get("plan_cpu_ratio") if k == args.views else ""
            print(f"{key:22s} {k:5d} {r['success_rate']:8.1%} {r['bins_cleared']:4d}/{r['bins']:<3d} "
                  f"{r['cleared_fraction']:6.1%} {r['views_per_pick']:6.2f} {r['rescued']:7d} "
                  f"{r['predicted_failure_executed']:7d} {plan_ms:>7} {ratio!s:>5} {cpu_ms:>6} "
                  f"{cpu_ratio if cpu_ratio is not None else ''!s:>5}  {r['failures']}")
        pv = res[f"views{args.views}"]["pose_by_visible"]
        print(f"{key:22s} pose by visible fraction: " + "; ".join(
            f"{label} {v['posed']}/{v['parts']} posed, {v['median_t_err_mm']} mm {v['median_r_err_deg']} deg"
            for label, v in pv.items()))
        if "success_gain_views" in res:
            print(f"{key:22s} success_gain_views {res['success_gain_views']:+.1f} points, "
                  f"bins cleared {res['bins_cleared_gain_views']:+d}")
        for k in _modes(args):
            r = res[f"views{k}"]
            if r["pushes"]:
                print(f"{key:22s} {k} view(s): {r['pushes']} pushes, then {r['push_followed_by']}")
    emit({"benchmark": "piles", "mode": mode, "seeds": list(range(args.seed0, args.seed0 + seeds)),
          "views": args.views, "train_trials": trials, "pinned_one_core": pinned,
          "results": results, "seconds": round(time.perf_counter() - t_all, 1)}, args)


if __name__ == "__main__":
    main()
