"""``OUT/report.md`` and ``OUT/figures/*.png`` of ``binpick reproduce``, the paper's numbers beside ours.

The paper's figures (Harada et al., Sec. 7) are the constants below: object 1 is the
rectangular part (``rect``), object 2 the cylindrical one (``cyl``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from binpick.experiments.metrics import wilson_interval

#: the paper's numbers, by our built-in part names
PAPER: dict[str, dict[str, Any]] = {
    "rect": {"naive": (71, 150), "confusion": {"tp": 40, "fp": 10, "fn": 1, "tn": 5},
             "precision": 0.80, "recall": 0.98, "f_value": 0.88, "rescued": 27, "contacts_tp": 13,
             "contacts_fp": 7, "contact_share": 13 / 40},
    "cyl": {"naive": (88, 150), "confusion": {"tp": 46, "fp": 4, "fn": 0, "tn": 1},
            "precision": 0.92, "recall": 1.0, "f_value": 0.96, "rescued": 25, "contacts_tp": 17,
            "contacts_fp": 2, "contact_share": 17 / 46},
}
PAPER_SATURATION = 50
#: Table 1 of the paper: seconds to detect poses, rows = objects 1..9, columns = threads 1, 2, 4, 8
PAPER_POSE_TABLE = {
    1: (2.49, 1.54, 1.10, 0.84), 2: (3.46, 2.08, 1.46, 1.06), 3: (4.78, 2.83, 1.88, 1.31),
    4: (5.73, 3.11, 2.07, 1.44), 5: (6.24, 3.66, 2.40, 1.63), 6: (7.34, 4.16, 2.69, 1.85),
    7: (7.98, 4.57, 2.94, 2.01), 8: (8.53, 4.83, 3.13, 2.10), 9: (9.16, 5.14, 3.33, 2.22),
}
PAPER_THREADS = (1, 2, 4, 8)


def _f(x: Any, nd: int = 2) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return "nan" if x != x else f"{x:.{nd}f}"
    return str(x)


def _save(fig: Any, path: Path) -> Path:
    """Lay out, write (110 dpi) and close ``fig``; returns ``path``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(summary: dict[str, Any], out: Path) -> list[Path]:
    """The accuracy curve (Fig. 8-like), the views curve, the ablations and the pose table."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    parts = summary["parts"]

    fig, ax = plt.subplots(figsize=(5, 3.5))
    styles = {"rf": "-", "gbdt": "--", "svm": ":"}
    for i, (name, res) in enumerate(parts.items()):
        curves = res.get("accuracy_curves") or {"rf": res["accuracy_curve"]}
        sat = res.get("saturation_by_classifier") or {"rf": res["saturation_n"]}
        for kind, cv in curves.items():
            n = [c["n"] for c in cv]
            a = [c["accuracy"] for c in cv]
            ax.plot(n, a, marker="o" if kind == "rf" else None, ms=3, color=f"C{i}", ls=styles.get(kind, "-"),
                    label=f"{name} {kind} (saturation n={sat.get(kind, '-')})")
    ax.axvline(PAPER_SATURATION, color="grey", ls="--", lw=0.8, label="paper: saturates at ~50")
    ax.set_xlabel("training samples")
    ax.set_ylabel("held-out accuracy")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    ax.set_title("Estimation accuracy (cf. the paper's Fig. 8)")
    paths.append(_save(fig, fig_dir / "accuracy_curve.png"))

    fig, axes = plt.subplots(1, 4, figsize=(12, 3))
    for key, ax, label in zip(("t_err_mm", "detected", "n_b", "precision"), axes,
                              ("pose error [mm]", "parts detected", "n_b (executed grasp)",
                               "discriminator precision"), strict=True):
        for name, res in parts.items():
            ax.plot([v["views"] for v in res["views_curve"]], [v[key] for v in res["views_curve"]],
                    marker="o", label=name)
        ax.set_xlabel("merged views")
        ax.set_title(label, fontsize=9)
        ax.set_xticks([1, 2, 3])
    axes[0].legend(fontsize=7)
    paths.append(_save(fig, fig_dir / "views_curve.png"))

    fig, ax = plt.subplots(figsize=(8, 3.5))
    width = 0.8 / max(1, len(parts))
    for i, (name, res) in enumerate(parts.items()):
        names = list(res["ablations"])
        ax.bar([j + i * width for j in range(len(names))],
               [res["ablations"][k]["success_rate"] for k in names], width, label=name)
        ax.set_xticks([j + width * (len(parts) - 1) / 2 for j in range(len(names))], names, rotation=30,
                      fontsize=8)
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    ax.set_title("Ablations (same bins)")
    paths.append(_save(fig, fig_dir / "ablations.png"))

    t = summary["pose_timing"]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for j, w in enumerate(t["workers"]):
        ax.plot(t["objects"], [row[j] for row in t["seconds"]], marker="o", label=f"ours, {w} workers")
    ax.plot(list(PAPER_POSE_TABLE), [v[0] for v in PAPER_POSE_TABLE.values()], "k--", lw=0.8,
            label="paper, 1 thread")
    ax.set_yscale("log")
    ax.set_xlabel("objects")
    ax.set_ylabel("seconds, depth image -> poses")
    ax.legend(fontsize=7)
    ax.set_title(f"Pose detection time ({t['cores']} cores)")
    paths.append(_save(fig, fig_dir / "pose_timing.png"))
    return paths


def render(summary: dict[str, Any]) -> str:
    """The report's Markdown."""
    q = " (--quick: reduced sizes)" if summary["quick"] else ""
    lines = [f"# binpick reproduce{q}", "",
             f"Seed {summary['seed']}, backend {summary['backend']}, {summary.get('workers', '?')} workers, "
             f"{summary['wall_seconds']:.0f} s wall time ({summary.get('new_trials', 0)} trials run now, "
             "the rest resumed from trials.sqlite). Every pick outcome was decided by MuJoCo physics; "
             "the planner saw only noisy depth images.", ""]
    parts = summary["parts"]
    lines += ["## Training data (naive policy)", "",
              "| part | trials | successes | naive success | paper | finger touched a neighbour | "
              "share of successes that touched | paper |", "|---|---|---|---|---|---|---|---|"]
    for name, r in parts.items():
        pp = PAPER.get(name)
        g = r["regime"]
        p_naive = "{}/{}".format(*pp["naive"]) if pp else "-"
        p_share = "{:.0%}".format(pp["contact_share"]) if pp else "-"
        lines.append(f"| {name} | {r['training']['trials']} | {r['training']['successes']} | "
                     f"{g['naive_success_rate']:.0%} | {p_naive} | "
                     f"{g['contact_rate']:.0%} | {g['contact_share_of_successes']:.0%} | {p_share} |")
    lines += ["", "## Accuracy against training-set size", "",
              "Held-out accuracy of the random forest (the paper's), and beside it gradient boosting "
              "and an RBF SVM, trained on random draws of n naive trials (mean over the draws). "
              "Paper: saturates at about 50 samples.", "",
              "| part | " + " | ".join(f"n={c['n']}" for c in next(iter(parts.values()))["accuracy_curve"])
              + " | saturation n | always-majority |",
              "|---|" + "---|" * (len(next(iter(parts.values()))["accuracy_curve"]) + 2)]
    for name, r in parts.items():
        lines.append(f"| {name} | " + " | ".join(f"{c['accuracy']:.3f}" for c in r["accuracy_curve"])
                     + f" | {r['saturation_n']} (paper ~{PAPER_SATURATION}) | "
                     f"{r.get('majority_accuracy', 0):.3f} |")
        for kind, cv in r.get("accuracy_curves", {}).items():
            if kind == "rf":
                continue
            lines.append(f"| {name}, {kind} | " + " | ".join(f"{c['accuracy']:.3f}" for c in cv)
                         + f" | {r['saturation_by_classifier'][kind]} | |")
    lines += ["", "![accuracy](figures/accuracy_curve.png)", ""]
    online = {n: r["online_curve"] for n, r in parts.items() if r.get("online_curve")}
    if online:
        lines += ["### Online curve (beyond the paper)", "",
                  "Instead of a training set, a cell that learns from its own picks (`binpick shift`): "
                  "a few naive picks, then the forest refitted from every executed pick. Success rate "
                  "in windows of 20 attempts, in order.", "",
                  "| part | initial naive picks | attempts | windows | last 50 | refits | Brier (last 50) |",
                  "|---|---|---|---|---|---|---|"]
        for name, o in online.items():
            b = "-" if o["brier_last_50"] is None else f"{o['brier_last_50']:.3f}"
            last = "-" if o["success_last_50"] is None else f"{o['success_last_50']:.0%}"
            lines.append(f"| {name} | {o['initial_trials']} | {o['attempts']} | "
                         + ", ".join(f"{w:.0%}" for w in o["windows"]) + f" | {last} | {o['refits']} | {b} |")
        lines += [""] + [f"![online {name}](online/{name}/curve.png)" for name in online] + [""]
    lines += ["## Picking experiment (full method)", "",
              "Forest with the occlusion penalty and up to 3 views, one pick per fresh bin, until the "
              "planned number of picks was predicted success; predicted failures were executed too.", ""]
    for name, r in parts.items():
        k = r["picking"]
        pp = PAPER.get(name)
        pc = pp["confusion"] if pp else {}
        lines += [f"### {name}", "", "| | picked | not picked |", "|---|---|---|",
                  f"| predicted success | {k['tp']} (paper {pc.get('tp', '-')}) | "
                  f"{k['fp']} (paper {pc.get('fp', '-')}) |",
                  f"| predicted failure | {k['fn']} (paper {pc.get('fn', '-')}) | "
                  f"{k['tn']} (paper {pc.get('tn', '-')}) |",
                  "", "| | ours | paper |", "|---|---|---|"]
        for key, label in (("precision", "precision"), ("recall", "recall"), ("f_value", "F")):
            lines.append(f"| {label} | {k[key]:.2f} | {_f(pp[key]) if pp else '-'} |")
        p_tp = "{} of {}".format(pp["contacts_tp"], pc["tp"]) if pp else "-"
        p_fp = "{} of {}".format(pp["contacts_fp"], pc["fp"]) if pp else "-"
        p_rescued = pp["rescued"] if pp else "-"
        lines += ["| predicted successes first predicted failure | "
                  f"{k['predicted_success_initially_failure']} | {p_rescued} |",
                  f"| finger touched a neighbour, true positives | {k['contacts_tp']} of {k['tp']} | "
                  f"{p_tp} |",
                  f"| finger touched a neighbour, false positives | {k['contacts_fp']} of {k['fp']} | "
                  f"{p_fp} |",
                  ""]
    lines += ["## Ablations", "",
              "Each a different planner configuration on the same bins (the first bins of "
              "the picking experiment); every grasp executed. Success rate = picked / picks.", "",
              "| part | configuration | picks | success rate [95 % interval] | precision | recall |",
              "|---|---|---|---|---|---|"]
    for name, r in parts.items():
        for a, s in r["ablations"].items():
            extra = f" (trained on {', '.join(s['trained_on'])})" if s.get("trained_on") else ""
            n = int(s.get("picks", 0) or 0)
            lo, hi = wilson_interval(round(s["success_rate"] * n), n)
            lines.append(f"| {name} | {a}{extra} | {n or '-'} | {s['success_rate']:.2f} "
                         f"[{lo:.2f}, {hi:.2f}] | {s['precision']:.2f} | {s['recall']:.2f} |")
    if all(r["picking"]["predicted_success_initially_failure"] == 0
           and r["picking"]["fn"] + r["picking"]["tn"] == 0 for r in parts.values()):
        lines += ["", "No pick of the picking experiment was first predicted failure, so no pick took a "
                  "second view: the single-view ablation chose the same grasps as the full method. Where "
                  "the first view leaves the bin occluded, more views do rescue picks: see the first-view "
                  "study below."]
    lines += ["", "![ablations](figures/ablations.png)", "", "## Views curve (beyond the paper)", "",
              "Exactly v merged views before each pick, on the same bins: median pose error of the matched "
              "parts (mm), parts "
              "detected within 10 mm / 10 deg, n_b of the executed grasp, discriminator precision.", "",
              "| part | views | pose error [mm] | detected | n_b | precision |", "|---|---|---|---|---|---|"]
    for name, r in parts.items():
        for v in r["views_curve"]:
            lines.append(f"| {name} | {v['views']} | {_f(v['t_err_mm'])} | {_f(v['detected'])} | "
                         f"{_f(v['n_b'])} | {_f(v['precision'])} |")
    lines += ["", "![views](figures/views_curve.png)", ""]
    if any("first_views" in r for r in parts.values()):
        lines += ["## First-view study (beyond the paper)", "",
                  "The full method with each reachable sensor pose as the bin's first capture (instead of "
                  "the first-trial rule's, straight down), with one view and with up to three, on the first "
                  "bins of the picking experiment. Paper: 27 / 25 of 50 predicted successes were rescued "
                  "by more views.", "",
                  "| part | first view | tilt [deg] | distance [m] | detected | predicted success | "
                  "success, 1 view | success, up to 3 | rescued |", "|---|---|---|---|---|---|---|---|---|"]
        for name, r in parts.items():
            for v in r.get("first_views", []):
                one, it = v["one_view"], v["iterative"]
                lines.append(f"| {name} | {v['view']} | {v['tilt_deg']:.0f} | {v['distance_m']:.2f} | "
                             f"{one['detected_first']:.1f} | {one['predicted_success_first']:.0%} | "
                             f"{one['success_rate']:.0%} | {it['success_rate']:.0%} | "
                             f"{it['rescued']} of {it['bins']} |")
        lines.append("")
    t = summary["pose_timing"]
    lines += ["## Pose detection time", "",
              f"Seconds from depth image to poses (median over scenes), objects x pose workers, on "
              f"{t['cores']} cores (more workers than cores only oversubscribe). The paper's values "
              "(dual Xeon 3.33 GHz, threads) in brackets.", "",
              "| objects | " + " | ".join(f"{w} workers" for w in t["workers"]) + " |",
              "|---|" + "---|" * len(t["workers"])]
    for i, n in enumerate(t["objects"]):
        paper = PAPER_POSE_TABLE.get(n)
        cells = []
        for j, w in enumerate(t["workers"]):
            ref = f" ({paper[PAPER_THREADS.index(w)]})" if paper and w in PAPER_THREADS else ""
            cells.append(f"{t['seconds'][i][j]:.3f}{ref}")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines += ["", "![pose timing](figures/pose_timing.png)", ""]
    return "\n".join(lines)


def write_report(summary: dict[str, Any], out: Path) -> Path:
    """Write ``out/report.md`` and ``out/figures/*.png``."""
    write_figures(summary, out)
    path = out / "report.md"
    path.write_text(render(summary))
    return path
