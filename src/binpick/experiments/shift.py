"""``binpick shift``: clear N seeded bins in a row with one Picker that learns as it goes.

The online Picker starts with no forest: ``learning.initial_trials`` naive picks, then the forest
refitted from its own picks (:mod:`binpick.learning`), exploring until it trusts itself. On the
same bins, in the same run, the offline procedure is measured for comparison: forests trained once
on 40 and 150 naive trials in other seeded bins of the same scene (the demo's procedure,
:func:`~binpick.experiments.demo.demo_model`, cached), each clearing the same bins. Physics decides
every pick; bin ``b`` of the shift is the scene of seed ``cfg.seed + b`` for every policy.

Written to ``OUT``: ``picks.jsonl`` (one line per pick and one per finished bin, per policy,
appended as they happen), ``store/`` (the learner's trial store and ``models/``),
``summary.json``, ``curve.png`` (the success rate in windows of 20 attempts against the offline
forests' rates, and the reliability curve of the online forest's last 50 predictions) and
``config.toml``. An interrupted shift resumes from ``picks.jsonl``: finished bins are kept, the
bin that was cut is run again (its lines and its rows in the store are dropped first), and the
learner refits on every stored row.

Refits run in a background process, so which pick gets the new model depends on timing: two runs of
one seed may differ after the first refit (the bins do not).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from binpick.cache import replacing
from binpick.config import Config, to_toml
from binpick.errors import BinPickError
from binpick.parts import get_part

WINDOW = 20  # attempts per point of the learning curve (the issue's)
EDGE = 50  # attempts of success_first_50 / success_last_50 / brier_last_50 (the issue's)
ONLINE = "online"


def offline_name(trials: int) -> str:
    return f"offline-{trials}"


@dataclass
class Tally:
    """One policy's picks so far in a shift (what the live table shows)."""

    policy: str
    picks: int = 0
    attempts: int = 0
    successes: int = 0
    bins: int = 0
    last: str = ""
    version: int | None = None
    mode: str = ""
    outcomes: list[int] | None = None  # 1/0 per attempt

    def add(self, line: dict[str, Any]) -> None:
        if line.get("done"):
            self.bins += 1
            return
        self.picks += 1
        self.last = line["outcome"]
        self.version, self.mode = line.get("model_version"), line.get("mode", "")
        if line["attempted"]:
            self.attempts += 1
            self.successes += int(line["success"])
            self.outcomes = [*(self.outcomes or []), int(line["success"])]

    @property
    def rate(self) -> float | None:
        return self.successes / self.attempts if self.attempts else None

    @property
    def last_window(self) -> float | None:
        o = (self.outcomes or [])[-WINDOW:]
        return float(np.mean(o)) if o else None


def _line(policy: str, b: int, row: Any, rec: Any, learner: Any, refitting: bool) -> dict[str, Any]:
    """The ``picks.jsonl`` line of one pick."""
    ex = rec.executed
    line: dict[str, Any] = {"policy": policy, "bin": b, "pick": row.pick, "outcome": row.outcome,
                            "attempted": bool(rec.attempted), "success": bool(rec.success),
                            "S": None if ex is None or np.isnan(ex.S) else round(float(ex.S), 4),
                            "views": row.views, "plan_s": row.plan_s, "seconds": row.seconds,
                            "reason": row.reason}
    if learner is not None:  # the version that chose the executed grasp (else the one in use now)
        row_of = learner.last if ex is not None and learner.last is not None else {}
        v = learner.current
        line.update({"model_version": row_of.get("model_version", v.version),
                     "mode": row_of.get("mode", learner.mode(v)), "S_mean": row_of.get("S_mean"),
                     "trusted": v.trusted, "refitting": refitting})
        learner.last = None
    return line


def read_lines(path: Path) -> list[dict[str, Any]]:
    """The lines of ``picks.jsonl`` (a line cut by a kill is left out)."""
    out = []
    if path.is_file():
        for raw in path.read_text().splitlines():
            try:
                out.append(json.loads(raw))
            except ValueError:
                continue
    return out


def _resume(out: Path, policies: list[str]) -> tuple[list[dict[str, Any]], dict[str, set[int]]]:
    """The lines of the finished bins of ``out/picks.jsonl`` (the file rewritten with them only)
    and per policy its finished bins; the online store loses the rows of a bin that was cut."""
    from binpick.experiments.store import TrialStore
    from binpick.learning import EXPERIMENT

    lines = read_lines(out / "picks.jsonl")
    done = {p: {int(ln["bin"]) for ln in lines if ln.get("policy") == p and ln.get("done")} for p in policies}
    kept = [ln for ln in lines if int(ln["bin"]) in done.get(ln["policy"], set())]
    with replacing(out / "picks.jsonl") as tmp:
        tmp.write_text("".join(json.dumps(ln, sort_keys=True) + "\n" for ln in kept))
    if (out / "store" / "trials.sqlite").is_file():
        with TrialStore(out / "store", experiment=EXPERIMENT) as st:
            st.remove(r.seed for r in st.records() if int(r.extras.get("bin", -1)) not in done[ONLINE])
    return kept, done


def windows(outcomes: list[int], size: int = WINDOW) -> list[float]:
    """Success rate of each run of ``size`` consecutive attempts (the last one may be shorter)."""
    return [round(float(np.mean(outcomes[i:i + size])), 4) for i in range(0, len(outcomes), size)]


def run_shift(cfg: Config, part_spec: str, bins: int, out: Path, *, offline: tuple[int, ...] = (40, 150),
              workers: int = 1, on_line: Callable[[dict[str, Any], dict[str, Tally]], None] | None = None,
              on_stage: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Clear ``bins`` seeded bins (seeds ``cfg.seed ..``) with the online Picker and with the
    offline forests of ``offline`` naive trials each (module doc); write ``out`` and return the
    summary. on_line(line, tallies) runs after each pick and each finished bin; on_stage(text)
    when a stage starts (training an offline forest). ``workers``: processes for the naive
    trials of the offline forests."""
    from binpick.config import replace
    from binpick.experiments.demo import clear_bin, demo_model
    from binpick.grasping.discriminator import Discriminator
    from binpick.grasping.swept import FeatureParams
    from binpick.learning import OnlineLearner
    from binpick.learning.online import bind_store
    from binpick.picking import Picker

    if bins < 1:
        raise BinPickError(f"--bins must be >= 1 (got {bins})")
    if any(n < 1 for n in offline):
        raise BinPickError(f"offline forests need at least 1 naive trial each (got {list(offline)})")
    t0 = time.perf_counter()
    part = get_part(part_spec)
    fp = FeatureParams.from_config(cfg.grasping, cfg.hand)
    # a rerun on another part (an edited mesh of the same name too) or config stops here, before
    # anything of the run is rewritten or an offline forest trained
    bind_store(out / "store", cfg, part, fp)
    (out / "config.toml").write_text(to_toml(cfg))
    policies = [ONLINE, *(offline_name(n) for n in offline)]
    lines, done = _resume(out, policies)
    tallies = {p: Tally(p) for p in policies}
    for ln in lines:
        tallies[ln["policy"]].add(ln)
    training: dict[str, dict[str, Any]] = {}
    forests: dict[str, Any] = {}
    for n in offline:
        if on_stage is not None:
            on_stage(f"the offline-{n} forest: {n} naive trials in other seeded bins (cached)")
        model, info = demo_model(cfg, part_spec, n, workers)
        forests[offline_name(n)] = Discriminator.load(model, fp, part.name)
        training[offline_name(n)] = {"trials": int(info["samples"]), "successes": int(info["successes"]),
                                     "failures": int(info["samples"]) - int(info["successes"]),
                                     "cv_accuracy": info.get("cv_accuracy")}
    if on_stage is not None:
        on_stage(f"clearing {bins} bins of {cfg.scene.count} x {part.name} ({cfg.scene.layout})")
    refit_plan: list[tuple[float, bool]] = []  # (plan_s, a refit ran) per online pick

    def append(line: dict[str, Any]) -> None:
        with (out / "picks.jsonl").open("a") as f:
            f.write(json.dumps(line, sort_keys=True) + "\n")
        lines.append(line)
        tallies[line["policy"]].add(line)
        if on_line is not None:
            on_line(line, tallies)

    def clear(policy: str, b: int, picker: Any, learner: Any) -> None:
        """Bin ``b`` with ``policy``: the online Picker (going on from the last bin) or a fresh
        Picker with the offline forest."""
        online = policy == ONLINE
        busy = [False]  # a refit was running when this pick began

        def each(row: Any, records: list[Any], rows: list[Any]) -> None:
            append(_line(policy, b, row, records[-1], learner if online else None, busy[0]))
            if online:
                refit_plan.append((row.plan_s, busy[0]))
                learner.context = {"bin": b, "pick": row.pick + 1}
                busy[0] = learner.refitting

        if online:
            learner.context = {"bin": b, "pick": 1}
            busy[0] = learner.refitting
            run = clear_bin(cfg, part, None, seed=cfg.seed + b, on_pick=each, keep_rounds=False,
                            picker=picker)
        else:
            run = clear_bin(replace(cfg, seed=cfg.seed + b), part, forests[policy], on_pick=each,
                            keep_rounds=False)
        append({"policy": policy, "bin": b, "done": True, "parts": run.parts, "left": run.left,
                "stop": run.stop})

    with Picker.from_config(cfg, part, None) as picker:
        learner = OnlineLearner.attach(picker, out / "store")
        try:
            for b in range(bins):
                for policy in policies:
                    if b not in done[policy]:
                        clear(policy, b, picker, learner)
        finally:
            learner.close()
    summary = shift_summary(cfg, part.name, bins, lines, training, learner.summary(), refit_plan,
                            time.perf_counter() - t0)
    summary["out"] = str(out)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    plot_shift(summary, out / "curve.png")
    return summary


def _rate(o: list[int]) -> float | None:
    return round(float(np.mean(o)), 4) if o else None


def shift_summary(cfg: Config, part: str, bins: int, lines: list[dict[str, Any]],
                  training: dict[str, dict[str, Any]], learner: dict[str, Any],
                  refit_plan: list[tuple[float, bool]], seconds: float) -> dict[str, Any]:
    """The summary of a shift from its ``picks.jsonl`` lines (the issue's keys for the online
    Picker at the top level, the offline forests under ``offline``)."""
    from binpick.learning import calibration

    def of(policy: str) -> dict[str, Any]:
        picks = [ln for ln in lines if ln["policy"] == policy and not ln.get("done")]
        att = [ln for ln in picks if ln["attempted"]]
        o = [int(ln["success"]) for ln in att]
        ends = [ln for ln in lines if ln["policy"] == policy and ln.get("done")]
        parts = sum(int(ln["parts"]) for ln in ends)
        return {"picks": len(picks), "attempts": len(att), "successes": sum(o), "failures": len(o) - sum(o),
                "success_rate": _rate(o), "success_first_50": _rate(o[:EDGE]),
                "success_last_50": _rate(o[-EDGE:]), "windows": windows(o), "bins": len(ends),
                "cleared_fraction": round((parts - sum(int(ln["left"]) for ln in ends)) / parts, 4)
                if parts else None,
                "plan_seconds_median": round(float(np.median([ln["plan_s"] for ln in picks])), 4)
                if picks else None}

    s: dict[str, Any] = {"part": part, "layout": cfg.scene.layout, "count": cfg.scene.count, "bins": bins,
                         "seed": cfg.seed, "initial_trials": cfg.learning.initial_trials,
                         "refit_every": cfg.learning.refit_every, "exploration": cfg.learning.exploration,
                         **of(ONLINE)}
    online = [ln for ln in lines if ln["policy"] == ONLINE and not ln.get("done") and ln["attempted"]]
    scored = [ln for ln in online if ln.get("S_mean") is not None]
    last = scored[-EDGE:]
    cal = calibration([ln["S_mean"] for ln in last], [int(ln["success"]) for ln in last])
    # versions are numbered by the refits that made one, over every session of the store
    s.update({"refits": learner["model_version"], "refits_failed": learner["refits_failed"],
              "model_versions": len({ln.get("model_version") for ln in online}),
              "final_model_version": learner["model_version"], "final_mode": learner["mode"],
              "brier_last_50": cal["brier"], "reliability_last_50": cal["curve"],
              "naive_picks": sum(ln.get("mode") == "naive" for ln in online),
              "explore_picks": sum(ln.get("mode") == "explore" for ln in online),
              "versions": learner["versions"]})
    busy = [p for p, r in refit_plan if r]
    idle = [p for p, r in refit_plan if not r]
    s["plan_seconds_median_refitting"] = round(float(np.median(busy)), 4) if busy else None
    s["plan_seconds_median_idle"] = round(float(np.median(idle)), 4) if idle else None
    s["picks_planned_during_a_refit"] = len(busy)
    off: dict[str, Any] = {}
    for name, train in training.items():
        o = of(name)
        o["training"] = train
        o["failures_with_training"] = o["failures"] + train["failures"]
        off[name] = o
    s["offline"] = off
    targets: dict[str, Any] = {}
    best = off.get("offline-150", {}).get("success_rate")
    if best is not None and s["success_last_50"] is not None:
        targets["last_50_vs_offline_150"] = s["success_last_50"] >= best
    if "offline-40" in off:
        targets["fewer_failures_than_offline_40_with_training"] = \
            s["failures"] < off["offline-40"]["failures_with_training"]
    if cfg.bin.preset == "tray" and cfg.scene.layout != "pile" and s["success_last_50"] is not None:
        targets["last_50_at_least_99_percent"] = s["success_last_50"] >= 0.99
    s["targets"] = targets
    s["seconds"] = round(seconds, 1)
    return s


def plot_shift(summary: dict[str, Any], path: Path) -> Path:
    """The learning curve (success per window of 20 attempts, online against the offline forests'
    rates on the same bins) and the online forest's reliability curve over its last 50 picks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = summary
    fig, (ax, rel) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=90, gridspec_kw={"width_ratios": [2, 1]})
    w = s["windows"]
    x = [min((i + 1) * WINDOW, s["attempts"]) for i in range(len(w))]
    ax.plot(x, w, "o-", color="C0",
            label=f"online ({s['initial_trials']} naive, refit every {s['refit_every']})")
    for k, (name, o) in enumerate(s["offline"].items()):
        if o["success_rate"] is not None:
            ax.axhline(o["success_rate"], color=f"C{k + 1}", ls="--",
                       label=f"{name} forest: {o['success_rate']:.1%} (+{o['training']['failures']} failures "
                             "in training)")
    ax.set_xlabel(f"attempts (window of {WINDOW})")
    ax.set_ylabel("success rate")
    ax.set_ylim(min([0.5, *w]) - 0.02, 1.01)
    ax.set_title(f"{s['part']}, {s['layout']} x {s['count']}: {s['bins']} bins, {s['refits']} refits",
                 fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    curve = s["reliability_last_50"]
    rel.plot([0, 1], [0, 1], "k:", lw=1)
    if curve:
        rel.plot([c["predicted"] for c in curve], [c["observed"] for c in curve], "o-", color="C0")
        for c in curve:
            rel.annotate(str(c["n"]), (c["predicted"], c["observed"]), fontsize=7, xytext=(3, -8),
                         textcoords="offset points")
    b = s["brier_last_50"]
    rel.set_title("online forest, last 50 predictions" + ("" if b is None else f" (Brier {b:.3f})"),
                  fontsize=9)
    rel.set_xlabel("predicted S")
    rel.set_ylabel("observed success")
    rel.set_xlim(0, 1.02)
    rel.set_ylim(-0.02, 1.02)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path

