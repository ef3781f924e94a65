"""Online learning (issue 21): a shift that starts from 10 naive picks against the offline forests.

For each part and bin row, ``binpick shift`` (:func:`binpick.experiments.shift.run_shift`) clears
enough seeded bins for about ``--picks`` picks with one Picker that learns from every pick
(``learning.initial_trials`` naive picks, then the forest refitted every ``learning.refit_every``
picks in the background, Thompson exploration until its out-of-bag error trusts it), and the same
bins with the offline forests of 40 and 150 naive trials (the demo's procedure, cached). Then the
refit delay: the policy walk of one captured bin timed with the shift's forest, without a refit
and with one running in the background, paused during the walk (the default) and not (same
state, same run, interleaved).

Printed per (part, row): the issue's summary keys (``picks``, ``attempts``, ``success_rate``,
``success_first_50``, ``success_last_50``, ``refits``, ``model_versions``, ``brier_last_50``),
the offline forests' success and failures (training included), and the targets: ``success_last_50``
>= the offline-150 forest's success on the same bins (and >= 99 % in the tray); fewer failed
attempts in the whole shift (naive picks included) than the offline-40 procedure's training plus
picking failures; a refit delays a planning round by at most 5 ms at the median.

    python benchmarks/online.py            # rect and cyl, tray-9 and pile-30, ~200 picks each (hours)
    python benchmarks/online.py --quick    # rect, tray-9, 4 bins, offline-40 only
    python benchmarks/online.py --smoke    # rect, 1 bin of 3 parts, tiny forests
"""

from __future__ import annotations

import math
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from _bench import DEMO_TRIALS, emit, parser, size

DELAY_TARGET_S = 0.005  # the issue's: a refit delays a planning round by at most 5 ms at the median


def _rows(args: Any) -> list[tuple[str, dict[str, Any]]]:
    """(row name, config overrides) of the bin rows."""
    tray = ("tray-9", {"bin.preset": "tray", "scene.layout": "flat", "scene.count": 9})
    pile = ("pile-30", {"bin.preset": "deep", "scene.layout": "pile", "scene.count": 30,
                        "scene.settle_until_rest": True})
    smoke = ("tray-3", {"bin.preset": "tray", "scene.layout": "flat", "scene.count": 3})
    return size(args, [tray, pile], [tray], [smoke])


def refit_delay(cfg: Any, part_name: str, sources: list[tuple[Path, str | None]],
                rounds: int) -> dict[str, Any]:
    """Median policy walk (s) on one captured bin with a forest refitted on the rows of ``sources``
    (store folder, experiment: the shift's online rows and the offline forest's naive trials,
    copied into a temporary store): with no refit, with a refit of those rows running in the
    background paused during the walk (``learning.pause_refit``, the default) and not paused
    (interleaved, same state, same run)."""
    from binpick.config import replace
    from binpick.experiments.store import TrialStore
    from binpick.grasping.candidates import robot_feasibility
    from binpick.grasping.database import load_or_build
    from binpick.grasping.policy import PlanningState
    from binpick.learning import EXPERIMENT, OnlineLearner
    from binpick.parts import get_part
    from binpick.picking import Picker
    from binpick.robot import shared_robot_model
    from binpick.sim.world import SimWorld

    part = get_part(part_name)
    store = Path(tempfile.mkdtemp(prefix="binpick-refit-"))
    with TrialStore(store, experiment=EXPERIMENT) as dst:
        for folder, experiment in sources:
            if (folder / "trials.sqlite").is_file():
                with TrialStore(folder, experiment=experiment) as src:
                    for rec in src.records(valid_only=True):
                        dst.append(rec)
    db = load_or_build(part, cfg.hand, cfg.grasping)
    feasible = robot_feasibility(shared_robot_model(cfg), cfg.hand.approach_distance)
    learners = {pause: OnlineLearner(replace(cfg, **{"learning.pause_refit": pause}), part, store, db,
                                     feasible) for pause in (True, False)}
    learner = learners[True]
    if learner.current.model is None:
        return {"skipped": "the rows hold one outcome: no forest"}
    with SimWorld.build(cfg, part, cfg.seed) as world, Picker.from_config(cfg, part, None) as picker:
        world.robot.park()
        choice = picker.views.first_view()
        T = world.robot.move_sensor(choice.T_world_cam)
        seen = picker.plan(world.sensor.capture(T)).perception
    state = PlanningState(seen.hypotheses, seen.points, seen.grid)
    times: dict[str, list[float]] = {"idle": [], "paused": [], "unpaused": []}
    overlapped = 0
    learner.plan(state)  # warm: the caches, and the worker process started
    learner.refit()
    learner.wait()

    def timed(lr: Any, key: str) -> None:
        t0 = time.perf_counter()
        lr.plan(state)
        times[key].append(time.perf_counter() - t0)

    for _ in range(rounds):
        timed(learner, "idle")
        for pause, lr in learners.items():
            lr.refit()
            timed(lr, "paused" if pause else "unpaused")
            overlapped += lr.refitting  # still running when the round ended: it overlapped it all
            lr.wait()
    for lr in learners.values():
        lr.close()
    m_idle, m_busy, m_free = (statistics.median(times[k]) for k in ("idle", "paused", "unpaused"))
    return {"rounds": rounds, "plan_s_median_no_refit": round(m_idle, 4),
            "plan_s_median_refit_running": round(m_busy, 4), "delay_s_median": round(m_busy - m_idle, 4),
            "ratio_refit_over_none": round(m_busy / m_idle, 3) if m_idle else None,
            "plan_s_median_refit_unpaused": round(m_free, 4),
            "delay_s_median_unpaused": round(m_free - m_idle, 4),
            "rounds_overlapped_whole": overlapped, "refit_s": learner.log.versions[-1]["fit_s"],
            "samples": learner.current.samples, "target_delay_s": DELAY_TARGET_S,
            "load_average_1min": round(os.getloadavg()[0], 2), "cores": os.cpu_count(),
            "meets_delay_target": m_busy - m_idle <= DELAY_TARGET_S}


def main() -> None:
    ap = parser(__doc__, quick="rect, tray-9, 4 bins, offline-40 only",
                smoke="rect, 1 bin of 3 parts, 2 naive picks, forests of 20 trees")
    ap.add_argument("--picks", type=int, default=None, help="picks per shift, about (default 200)")
    ap.add_argument("--parts", default=None, help="comma-separated parts (default rect,cyl)")
    ap.add_argument("--config", default=None, help="TOML config")
    ap.add_argument("--out", default=None, help="folder for the shifts (default: a temporary one)")
    args = ap.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    from binpick.config import load_config, replace
    from binpick.experiments.demo import demo_model_dir
    from binpick.experiments.shift import run_shift
    from binpick.learning import EXPERIMENT

    base = load_config(args.config)
    parts = (args.parts or size(args, "rect,cyl", "rect", "rect")).split(",")
    picks = args.picks or size(args, 200, 36, 3)
    offline = size(args, (40, 150), (DEMO_TRIALS[1],), (DEMO_TRIALS[2],))
    learning = size(args, {}, {}, {"learning.initial_trials": 2, "learning.refit_every": 2,
                                   "discriminator.n_estimators": 20, "learning.thompson_trees": 5})
    delay_rounds = size(args, 15, 8, 2)
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="binpick-online-"))
    results: dict[str, Any] = {}
    t_all = time.perf_counter()
    for name in parts:
        for row, over in _rows(args):
            cfg = replace(base, **over, **learning)
            bins = max(1, math.ceil(picks / (cfg.scene.count * 1.05)))
            t0 = time.perf_counter()
            s = run_shift(cfg, name, bins, root / f"{name}-{row}", offline=offline)
            keys = ("picks", "attempts", "success_rate", "success_first_50", "success_last_50", "refits",
                    "model_versions", "brier_last_50", "failures", "naive_picks", "explore_picks",
                    "final_mode", "plan_seconds_median_refitting", "plan_seconds_median_idle",
                    "picks_planned_during_a_refit", "windows", "targets")
            r: dict[str, Any] = {"bins": bins, **{k: s[k] for k in keys},
                                 "offline": {k: {"success_rate": o["success_rate"], "attempts": o["attempts"],
                                                 "failures": o["failures"],
                                                 "training_failures": o["training"]["failures"],
                                                 "failures_with_training": o["failures_with_training"],
                                                 "success_last_50": o["success_last_50"]}
                                             for k, o in s["offline"].items()},
                                 "seconds": round(time.perf_counter() - t0, 1)}
            naive = [(demo_model_dir(cfg, name, offline[0]) / run, None) for run in ("run", "run-top")]
            rows = [(root / f"{name}-{row}" / "store", EXPERIMENT), *naive]
            r["refit_delay"] = refit_delay(cfg, name, rows, delay_rounds)
            results[f"{name}/{row}"] = r
            off = ", ".join(f"{k} {o['success_rate']} ({o['failures_with_training']} failures with training)"
                            for k, o in r["offline"].items())
            d = r["refit_delay"]
            print(f"{name:4} {row:8} bins {bins:2}: online {r['success_rate']} of {r['attempts']} attempts, "
                  f"first 50 {r['success_first_50']}, last 50 {r['success_last_50']}, {r['failures']} "
                  f"failures, {r['refits']} refits, Brier(last 50) {r['brier_last_50']}; {off}; refit delay "
                  f"{d.get('delay_s_median')} s (ratio {d.get('ratio_refit_over_none')}); "
                  f"targets {r['targets']}", flush=True)
    emit({"benchmark": "online", "picks": picks, "offline": list(offline), "results": results,
          "out": str(root), "seconds": round(time.perf_counter() - t_all, 1)}, args)


if __name__ == "__main__":
    main()
