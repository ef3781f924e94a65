"""``binpick reproduce``: every experiment of the paper, beside its numbers, in one resumable run.

Steps, per part (``--parts``), each on its own seeds derived from the run seed:

1. **training data**: ``train_trials`` naive trials (the paper's 150; the same trial function and
   store rows as ``binpick collect``), plus ``test_trials`` held-out naive trials for step 2;
2. **accuracy vs training-set size**: for n = 10, 20, ..., random draws of n training trials,
   for the forest and, beside it, gradient boosting and the SVM (points run on the backend),
   accuracy on the held-out trials; ``saturation_n`` (see :func:`~binpick.experiments.metrics.saturation_n`);
3. **picking experiment**: the full method (forest, penalty, up to 3 views) on fresh bins, one pick
   per bin, until ``picks`` picks were predicted success (predicted failures are executed too and
   kept); confusion table, precision / recall / F, rescued predictions, finger contacts;
4. **pose-detection table**: objects x pose workers (1, 2, 4, 8), with the machine's cores;
5. **ablations**: other planner configurations (:data:`~binpick.experiments.picking.ABLATIONS`) on
   the same bins as step 3;
6. **views curve**: exactly 1, 2 and 3 merged views before the pick (single_view, views_2,
   views_3: the Picker chooses the views, the best grasp after the last one is executed) on the
   same bins;
7. **first-view study** (beyond the paper): the full method with each reachable sensor-pose
   candidate as the first capture, with one view and with up to three, on the first
   ``first_view_bins`` bins: where the first view leaves the bin occluded, do more views rescue
   the pick?

``--regime pile`` runs the same experiments where looking again can pay: 30 parts in a settled
pile in the deep tote (:data:`PILE_REGIME`), training trials included, with the single view as the
only ablation (1 view against up to 3 on the same bins: rescues, predicted failures executed,
confusion table) and no first-view study.

Every trial is committed to ``OUT/trials.sqlite`` as it finishes (one table per experiment, the
store of ``binpick collect``); a rerun with the same ``OUT`` skips what is stored. The config and
the seed plan are saved beside it (``config.toml``, ``seeds.json``); the results go to
``summary.json``, ``report.md`` and ``figures/*.png``. Trials run on the chosen backend
(:mod:`binpick.experiments.runner`); the results do not depend on it or on the worker count.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from binpick.config import Config, config_hash, to_toml
from binpick.errors import BinPickError, DataError
from binpick.experiments.metrics import Confusion, curve_jobs, curve_point, majority_accuracy, saturation_n
from binpick.experiments.picking import ABLATIONS, FORCED_VIEWS, FULL, PlannerSpec, TrialJob, run_job
from binpick.experiments.runner import JobRunner, check_backend, default_workers
from binpick.experiments.store import TrialRecord, TrialStore

#: seed blocks of one part, offsets from ``seed * SEED_STRIDE`` (ours)
SEED_STRIDE = 1_000_000
TRAIN_OFFSET, TEST_OFFSET, PICK_OFFSET = 0, 100_000, 200_000
ONLINE_OFFSET = 300_000  # the online curve's bins: none of the other experiments' scenes

#: step 1 collects up to this many times ``train_trials`` while the training set cannot teach (ours)
TRAIN_EXTEND = 3

Progress = Callable[[str, int, int], None]
SINGLE_VIEW = next(a for a in ABLATIONS if a.name == "single_view")
#: the classifiers whose accuracy curves step 2 draws (the forest's is the paper's)
CURVE_CLASSIFIERS = ("rf", "gbdt", "svm")


@dataclass(frozen=True)
class Sizes:
    """How much of each experiment a run does (:meth:`full` = the paper's, :meth:`quick`)."""

    train_trials: int = 150
    test_trials: int = 50
    curve_sizes: tuple[int, ...] = tuple(range(10, 151, 10))
    curve_draws: int = 20
    picks: int = 50
    max_pick_trials: int = 200
    ablation_bins: int | None = None
    ablations: tuple[str, ...] = tuple(a.name for a in ABLATIONS)
    timing_objects: tuple[int, ...] = tuple(range(1, 10))
    timing_workers: tuple[int, ...] = (1, 2, 4, 8)
    timing_scenes: int = 3
    timing_repeats: int = 3
    first_view_bins: int = 10
    online_bins: int = 10

    @classmethod
    def full(cls) -> Sizes:
        return cls()

    @classmethod
    def quick(cls) -> Sizes:
        return cls(train_trials=40, test_trials=20, curve_sizes=(10, 20, 30, 40), curve_draws=5, picks=20,
                   max_pick_trials=60, ablation_bins=12, timing_objects=(1, 5, 9), timing_scenes=1,
                   timing_repeats=1, first_view_bins=3, online_bins=2)

    @classmethod
    def of(cls, regime: str, quick: bool) -> Sizes:
        """The sizes of ``regime`` ("paper": :meth:`full` or :meth:`quick`; "pile": the same, but of
        the ablations only the single view (1 view against up to 3 on the same bins), and no
        first-view study: each bin is a deep pile to build and settle)."""
        base = cls.quick() if quick else cls.full()
        if regime == "paper":
            return base
        if regime == "pile":
            from dataclasses import replace as dc_replace

            return dc_replace(base, ablations=("single_view",), first_view_bins=0)
        raise DataError(f"unknown regime {regime!r}: 'paper' or 'pile'")

    def check(self) -> None:
        if self.train_trials < 4 or self.test_trials < 2:
            raise DataError("reproduce needs at least 4 training and 2 held-out trials per part")
        if self.picks < 1 or self.max_pick_trials < self.picks:
            raise DataError(f"picks must be >= 1 and <= max_pick_trials (got {self.picks}, "
                            f"{self.max_pick_trials})")
        unknown = set(self.ablations) - {a.name for a in ABLATIONS}
        if unknown:
            raise DataError(f"unknown ablations {sorted(unknown)}")


@dataclass(frozen=True)
class RunOptions:
    """Where and how the trials run."""

    out: Path
    parts: tuple[str, ...] = ("rect", "cyl")
    backend: str = "local"
    workers: int = 0  # 0 = the cores this process may use
    ray_address: str | None = None
    quick: bool = False
    regime: str = "paper"

    @property
    def n_workers(self) -> int:
        return self.workers or default_workers()


class _Run:
    """One reproduction: the store, the seeds, the backend and the progress callback."""

    def __init__(self, cfg: Config, opts: RunOptions, sizes: Sizes, progress: Progress | None,
                 runner: JobRunner | None = None) -> None:
        self.cfg, self.opts, self.sizes = cfg, opts, sizes
        self.runner = runner or JobRunner(opts.backend, opts.n_workers, opts.ray_address)
        self.progress = progress or (lambda stage, done, total: None)
        self.cfg_json = cfg.model_dump_json()
        self.chash = config_hash(cfg)
        from binpick.parts import get_part

        self.names = {p: get_part(p).name for p in opts.parts}
        self.seeds: dict[str, list[int]] = {}
        self.new_trials = 0

    def __enter__(self) -> _Run:
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.runner.__exit__(exc_type, *exc)

    @property
    def base(self) -> int:
        """The run's first seed; every part uses the same seeds (its scenes differ by the part)."""
        return self.cfg.seed * SEED_STRIDE

    # -- running and storing trials ---------------------------------------------------------
    def run(self, experiment: str, part: str, seeds: Sequence[int], make_job: Callable[[int], TrialJob],
            stage: str, bind_extra: str = "") -> list[TrialRecord]:
        """Run the seeds not yet stored in ``experiment``, committing each; all its rows, by seed."""
        from binpick.grasping.swept import FeatureParams

        fp = FeatureParams.from_config(self.cfg.grasping, self.cfg.hand)
        with TrialStore(self.opts.out, experiment=experiment) as store:
            store.bind(part, self.chash + bind_extra, fp.as_dict())
            todo = store.pending(seeds)
            total = len(seeds)
            done = total - len(todo)
            self.progress(stage, done, total)
            for rec in self.runner.map(run_job, [make_job(s) for s in todo]):
                store.add(rec)
                done += 1
                self.new_trials += 1
                self.progress(stage, done, total)
            want = {int(s) for s in seeds}
            return [r for r in store.records() if r.seed in want]

    def accuracy_curves(self, part: str, X: np.ndarray, y: np.ndarray, Xt: np.ndarray,
                        yt: np.ndarray) -> dict[str, list[dict[str, Any]]]:
        """Step 2 for every classifier of :data:`CURVE_CLASSIFIERS`: its points run as jobs on the
        backend (each a pure function of its draws' seeds, so any order and worker count gives
        the same curve)."""
        sz = self.sizes
        jobs = [j for kind in CURVE_CLASSIFIERS
                for j in curve_jobs(X, y, Xt, yt, sz.curve_sizes, sz.curve_draws, self.cfg.discriminator,
                                    self.cfg.seed, kind)]
        stage = f"{part}: accuracy curves"
        self.progress(stage, 0, len(jobs))
        points: dict[str, list[dict[str, Any]]] = {k: [] for k in CURVE_CLASSIFIERS}
        for i, pt in enumerate(self.runner.map(curve_point, jobs)):
            points[pt["kind"]].append(pt)
            self.progress(stage, i + 1, len(jobs))
        return {k: sorted(v, key=lambda c: c["n"]) for k, v in points.items()}

    def first_views(self, part: str, model: Any, bins: Sequence[int], tag: str) -> list[dict[str, Any]]:
        """Step 7: the full method with each reachable view candidate as the bin's first capture,
        with one view and with up to ``views.max_views``, on ``bins``: does looking again rescue
        picks, and from which first view?"""
        from binpick.picking.picker import shared_view_planner

        cands = shared_view_planner(self.cfg).candidates
        out = []
        for i, T in enumerate(cands.T_reached):
            tilt = float(np.degrees(np.arccos(np.clip(-T[2, 2], -1, 1))))  # optical axis from straight down
            row: dict[str, Any] = {"view": i, "distance_m": round(float(cands.distance[i]), 3),
                                   "tilt_deg": round(tilt, 1)}
            for key, views in (("one_view", 1), ("iterative", self.cfg.views.max_views)):
                spec = PlannerSpec(f"first_view_{i}_v{views}", max_views=views, first_view=i)
                recs = self.picks(part, spec, model, bins, f"{part}: first view {i} ({views} view(s))", tag)
                row[key] = first_view_scores(recs)
            out.append(row)
        return out

    def online_curve(self, part: str, bins: int) -> dict[str, Any]:
        """A shift of ``bins`` seeded bins (:func:`~binpick.experiments.shift.run_shift`, seeds from
        :data:`ONLINE_OFFSET`; no offline forests: the picking experiment is the offline one) into
        ``OUT/online/<part>``, resumed like the rest; its learning curve, beside the accuracy-vs-
        samples one."""
        from binpick.experiments.shift import run_shift

        stage = f"{part}: online curve"
        self.progress(stage, 0, bins)

        def on_line(line: dict[str, Any], tallies: dict[str, Any]) -> None:
            if line.get("done"):
                self.progress(stage, int(line["bin"]) + 1, bins)

        from binpick.config import replace

        cfg = replace(self.cfg, seed=self.base + ONLINE_OFFSET)
        s = run_shift(cfg, part, bins, Path(self.opts.out) / "online" / self.names[part], offline=(),
                      on_line=on_line)
        keys = ("attempts", "success_rate", "success_first_50", "success_last_50", "windows", "refits",
                "brier_last_50", "initial_trials")
        return {k: s[k] for k in keys}

    def naive(self, part: str, offset: int, n: int, stage: str) -> list[TrialRecord]:
        seeds = [self.base + offset + k for k in range(n)]
        key = "train" if offset == TRAIN_OFFSET else "test"
        self.seeds[f"{key}/{part}"] = seeds
        return self.run(f"{key}/{part}", part, seeds,
                        lambda s: TrialJob("naive", self.cfg_json, part, s), stage)

    def training_trials(self, part: str) -> list[TrialRecord]:
        """Step 1's training trials: ``train_trials``, and while they cannot teach (one outcome too
        rare, :func:`~binpick.experiments.training.teachability`) ``train_trials`` more, up to
        ``TRAIN_EXTEND`` times as many (the paper's regime, naive success 40-65 %, never extends)."""
        from binpick.experiments.training import teachability

        n = self.sizes.train_trials
        while True:
            recs = self.naive(part, TRAIN_OFFSET, n, f"{part}: training trials")
            if teachability(_xy(recs)[1]).ok or n >= TRAIN_EXTEND * self.sizes.train_trials:
                return recs
            n = min(TRAIN_EXTEND * self.sizes.train_trials, n + self.sizes.train_trials)

    def picks(self, part: str, spec: PlannerSpec, model: Any, seeds: Sequence[int], stage: str,
              tag: str) -> list[TrialRecord]:
        exp = f"pick/{part}/{spec.name}/{tag}"
        self.seeds[exp] = list(seeds)
        return self.run(exp, part, seeds, lambda s: TrialJob("pick", self.cfg_json, part, s, spec, model),
                        stage, bind_extra="/" + json.dumps(spec.as_dict(), sort_keys=True) + tag)

    def picks_until(self, part: str, spec: PlannerSpec, model: Any, tag: str,
                    stage: str) -> list[TrialRecord]:
        """Bins ``PICK_OFFSET + 0, 1, ...`` until ``picks`` valid picks were predicted success.

        The bins are taken in seed order whatever order they finish in, so the set is the same for
        any backend and worker count; a batch is as large as the predicted successes still missing
        (at least the worker count) and the run stops at ``max_pick_trials`` bins.
        """
        first = self.base + PICK_OFFSET
        k, cap = self.sizes.picks, self.sizes.max_pick_trials
        n = 0
        recs: list[TrialRecord] = []
        while True:
            recs = self.picks(part, spec, model, [first + i for i in range(n)], stage, tag) if n else []
            cut = _prefix_until(recs, k)
            if cut is not None:
                recs = recs[:cut]
                break
            if n >= cap:
                break
            found = sum(_predicted(r) for r in recs)
            n = min(cap, n + max(self.opts.n_workers, k - found))
        seeds = [r.seed for r in recs]
        self.seeds[f"pick/{part}/{spec.name}/{tag}"] = seeds
        return recs


#: what ``--regime pile`` sets: the paper's picking experiment where looking again can pay, 30 parts
#: in a settled pile several layers deep in the deep tote (ours)
PILE_REGIME = {"bin.preset": "deep", "scene.layout": "pile", "scene.count": 30}


def regime_config(cfg: Config, regime: str) -> Config:
    """``cfg`` for ``regime``: unchanged for "paper", :data:`PILE_REGIME` applied for "pile"."""
    from binpick.config import replace

    if regime == "paper":
        return cfg
    if regime == "pile":
        return replace(cfg, **PILE_REGIME)
    raise DataError(f"unknown regime {regime!r}: 'paper' or 'pile'")


def _predicted(r: TrialRecord) -> bool:
    return bool(r.valid and r.extras.get("predicted_success"))


def _prefix_until(recs: Sequence[TrialRecord], k: int) -> int | None:
    """Length of the shortest seed-ordered prefix holding ``k`` predicted successes, or None."""
    found = 0
    for i, r in enumerate(sorted(recs, key=lambda r: r.seed)):
        found += _predicted(r)
        if found >= k:
            return i + 1
    return None


# -- scores -------------------------------------------------------------------------------------

def regime(recs: Sequence[TrialRecord]) -> dict[str, float]:
    """Naive success rate, share of trials where a finger touched a neighbour, and that share
    among the successes (valid trials with a grasp)."""
    v = [r for r in recs if r.valid]
    ok = [r for r in v if r.success]
    return {"naive_success_rate": round(len(ok) / len(v), 4) if v else 0.0,
            "contact_rate": round(sum(r.finger_contact for r in v) / len(v), 4) if v else 0.0,
            "contact_share_of_successes":
                round(sum(r.finger_contact for r in ok) / len(ok), 4) if ok else 0.0}


def confusion(recs: Sequence[TrialRecord]) -> Confusion:
    """Confusion counts of the valid executed picks."""
    v = [r for r in recs if r.valid]
    return Confusion.of([bool(r.extras.get("predicted_success")) for r in v], [r.success for r in v])


def picking_table(recs: Sequence[TrialRecord]) -> dict[str, Any]:
    """The paper's picking table and its companions (the summary's ``picking``)."""
    c = confusion(recs)
    v = [r for r in recs if r.valid]
    pred = [r for r in v if r.extras.get("predicted_success")]
    return {**c.as_dict(),
            "predicted_success_initially_failure": sum(bool(r.extras.get("initially_predicted_failure"))
                                                       for r in pred),
            "contacts_tp": sum(r.finger_contact for r in pred if r.success),
            "contacts_fp": sum(r.finger_contact for r in pred if not r.success),
            "bins": len(recs), "invalid": len(recs) - len(v)}


def ablation_scores(recs: Sequence[TrialRecord]) -> dict[str, float]:
    c = confusion(recs)
    return {"success_rate": round(c.success_rate, 4), "precision": round(c.precision, 4),
            "recall": round(c.recall, 4), "picks": c.total}


def first_view_scores(recs: Sequence[TrialRecord]) -> dict[str, Any]:
    """Of the picks of one first view: picked / bins (a pick that executed nothing counts as not
    picked), predicted success from the first view alone, rescued picks, poses detected first."""
    n = len(recs)
    first = [bool((r.extras.get("predicted_success_views") or [False])[0]) for r in recs]
    det = [(r.extras.get("detected_views") or [0])[0] for r in recs]
    return {"bins": n, "success_rate": round(sum(r.valid and r.success for r in recs) / n, 4) if n else 0.0,
            "predicted_success_first": round(sum(first) / n, 4) if n else 0.0,
            "rescued": sum(bool(r.extras.get("predicted_success")) and not f
                           for r, f in zip(recs, first, strict=True)),
            "detected_first": round(float(np.mean(det)), 2) if n else 0.0,
            "executed": sum(r.valid for r in recs)}


def views_point(views: int, recs: Sequence[TrialRecord]) -> dict[str, Any]:
    v = [r for r in recs if r.valid]
    errs = [r.extras["t_err_mm"] for r in recs if r.extras.get("t_err_mm") is not None]
    return {"views": views,
            "t_err_mm": round(float(np.mean(errs)), 4) if errs else float("nan"),
            "detected": round(float(np.mean([r.extras.get("detected", 0) for r in recs])), 4)
            if recs else 0.0,
            "n_b": round(float(np.mean([r.n_b for r in v if r.n_b is not None])), 4) if v else 0.0,
            "precision": round(confusion(recs).precision, 4)}


def _xy(recs: Sequence[TrialRecord]) -> tuple[np.ndarray, np.ndarray]:
    rs = [r for r in recs if r.valid and r.feature is not None]
    if not rs:
        return np.zeros((0, 0)), np.zeros(0, dtype=np.int64)
    return (np.asarray([r.feature for r in rs], dtype=np.float64),
            np.asarray([int(r.success) for r in rs], dtype=np.int64))


def train_model(cfg: Config, recs: Sequence[TrialRecord], part: str, kind: str) -> Any:
    """A discriminator of ``kind`` on the valid trials ``recs`` (seeded by the run seed)."""
    from binpick.experiments.training import check_teachable
    from binpick.grasping.discriminator import Discriminator
    from binpick.grasping.swept import FeatureParams

    X, y = _xy(recs)
    if len(y) == 0 or len(np.unique(y)) < 2:
        raise DataError(f"{part}: the training trials hold {int(y.sum())} successes of {len(y)}: "
                        "the discriminator needs both outcomes")
    check_teachable(y, f"{part}: the training trials", f"collected up to {TRAIN_EXTEND}x train_trials; "
                    "in piles set grasping.naive_target = \"top\" (the naive trials pick the top-most "
                    "part), or run another layout or count")
    return Discriminator.train(X, y, cfg.discriminator, FeatureParams.from_config(cfg.grasping, cfg.hand),
                               part, seed=cfg.seed, kind=kind)


# -- the run ------------------------------------------------------------------------------------

def reproduce(cfg: Config, opts: RunOptions, sizes: Sizes | None = None,
              progress: Progress | None = None) -> dict[str, Any]:
    """Run (or resume) the reproduction into ``opts.out``; return the summary (also written)."""
    from binpick.parts import get_part

    sizes = sizes or Sizes.of(opts.regime, opts.quick)
    sizes.check()
    check_backend(opts.backend, opts.n_workers, opts.ray_address)
    if not opts.parts:
        raise DataError("--parts is empty")
    names = {p: get_part(p).name for p in opts.parts}  # fail early on an unknown part
    if len(set(names.values())) != len(names):
        raise DataError(f"--parts names a part twice: {','.join(opts.parts)}")
    t0 = time.perf_counter()
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.toml").write_text(to_toml(cfg))
    with _Run(cfg, opts, sizes, progress) as run:
        summary = _reproduce(run, t0)
    from binpick.experiments.report import write_report

    write_report(summary, out)
    return summary


def _reproduce(run: _Run, t0: float) -> dict[str, Any]:
    cfg, opts, sizes, out = run.cfg, run.opts, run.sizes, Path(run.opts.out)
    names = {p: run.names[p] for p in opts.parts}

    # step 1: training and held-out trials of every part (the cross-part models need them all)
    train: dict[str, list[TrialRecord]] = {}
    test: dict[str, list[TrialRecord]] = {}
    for p in opts.parts:
        train[p] = run.training_trials(p)
        test[p] = run.naive(p, TEST_OFFSET, sizes.test_trials, f"{p}: held-out trials")

    parts_out: dict[str, Any] = {}
    tag = f"n{sizes.train_trials}"
    for p in opts.parts:
        res: dict[str, Any] = {}
        X, y = _xy(train[p])
        Xt, yt = _xy(test[p])
        res["regime"] = regime(train[p])
        res["training"] = {"trials": len(train[p]),
                           "successes": int(sum(r.valid and r.success for r in train[p]))}
        # step 2: the forest's curve (the paper's) and, beside it, the other classifiers'
        curves = run.accuracy_curves(p, X, y, Xt, yt)
        curve = curves["rf"]
        res["accuracy_curve"] = [{"n": c["n"], "accuracy": c["accuracy"]} for c in curve]
        res["accuracy_std"] = [c["std"] for c in curve]
        res["majority_accuracy"] = round(majority_accuracy(y, yt), 4)
        res["saturation_n"] = saturation_n(curve)
        res["accuracy_curves"] = {k: [{"n": c["n"], "accuracy": c["accuracy"], "std": c["std"]} for c in cv]
                                  for k, cv in curves.items()}
        res["saturation_by_classifier"] = {k: saturation_n(cv) for k, cv in curves.items()}
        # step 3: the full method until K predicted successes
        models = {"rf": train_model(cfg, train[p], names[p], "rf")}
        full = run.picks_until(p, FULL, models["rf"], tag, f"{p}: picking (full method)")
        res["picking"] = picking_table(full)
        bins = [r.seed for r in full]
        abl_bins = bins if sizes.ablation_bins is None else bins[: sizes.ablation_bins]
        # step 5: ablations on the same bins
        others = [q for q in opts.parts if q != p]
        ablations: dict[str, Any] = {"full": ablation_scores([r for r in full if r.seed in set(abl_bins)])}
        by_spec: dict[str, list[TrialRecord]] = {"full": [r for r in full if r.seed in set(abl_bins)]}
        for spec in ABLATIONS:
            if spec.name not in sizes.ablations:
                continue
            model: Any = None
            src: list[str] = [p]
            if spec.train_on != "self":
                if not others:
                    continue  # one part only: nothing to cross from
                src = others[:1] if spec.train_on == "other" else others
            if spec.policy == "learned" and spec.train_on == "self":
                if spec.classifier not in models:
                    models[spec.classifier] = train_model(cfg, train[p], names[p], spec.classifier)
                model = models[spec.classifier]
            elif spec.policy == "learned":
                model = train_model(cfg, [r for q in src for r in train[q]], names[p], spec.classifier)
            # a cross-part model depends on which parts it learnt from: they name its experiment
            exp_tag = tag if spec.train_on == "self" else tag + "-" + "_".join(names[q] for q in src)
            recs = run.picks(p, spec, model, abl_bins, f"{p}: ablation {spec.name}", exp_tag)
            by_spec[spec.name] = recs
            ablations[spec.name] = ablation_scores(recs)
            if spec.train_on != "self":
                ablations[spec.name]["trained_on"] = [names[q] for q in src]
        res["ablations"] = ablations
        # step 6: views curve, exactly 1, 2, 3 merged views on the same bins
        curve_recs = [by_spec.get("single_view") or run.picks(p, SINGLE_VIEW, models["rf"], abl_bins,
                                                              f"{p}: views curve (1 view)", tag)]
        for spec in FORCED_VIEWS:
            curve_recs.append(run.picks(p, spec, models["rf"], abl_bins,
                                        f"{p}: views curve ({spec.max_views} views)", tag))
        res["views_curve"] = [views_point(v + 1, recs) for v, recs in enumerate(curve_recs)]
        # step 7: the first-view study (beyond the paper): every reachable first view, 1 or up to 3 views
        if sizes.first_view_bins:
            res["first_views"] = run.first_views(p, models["rf"], bins[: sizes.first_view_bins], tag)
        # step 8 (beyond the paper): the online curve, a shift that learns from its own picks
        if sizes.online_bins:
            res["online_curve"] = run.online_curve(p, sizes.online_bins)
        parts_out[names[p]] = res

    # step 4: the pose-detection table
    from binpick.experiments.pose_timing import table_frames, time_table

    run.progress("pose-detection table", 0, 1)
    frames = table_frames(cfg, list(opts.parts), sizes.timing_objects, sizes.timing_scenes)
    timing = time_table(cfg, frames, sizes.timing_workers, sizes.timing_repeats)
    timing["cores"] = default_workers()
    timing["machine_cores"] = os.cpu_count() or 1
    run.progress("pose-detection table", 1, 1)

    summary: dict[str, Any] = {"parts": parts_out, "pose_timing": timing, "backend": opts.backend,
                               "seed": cfg.seed, "quick": opts.quick, "regime": opts.regime,
                               "wall_seconds": round(time.perf_counter() - t0, 2),
                               "workers": opts.n_workers, "new_trials": run.new_trials,
                               "sizes": asdict(sizes)}
    (out / "seeds.json").write_text(json.dumps({"seed": cfg.seed, "config_hash": run.chash,
                                                "experiments": run.seeds}, indent=1) + "\n")
    check_summary(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def parse_parts(text: str) -> tuple[str, ...]:
    """``"rect,cyl"`` -> ``("rect", "cyl")`` (comma separated, no empty names)."""
    names = tuple(s.strip() for s in text.split(","))
    if not names or any(not n for n in names):
        raise BinPickError(f"--parts must be comma-separated part names (got {text!r})")
    return names


# -- the summary's schema (the issue's) ---------------------------------------------------------

_PART_SCHEMA: dict[str, Any] = {
    "regime": {"naive_success_rate": float, "contact_rate": float, "contact_share_of_successes": float},
    "training": {"trials": int, "successes": int},
    "accuracy_curve": [{"n": int, "accuracy": float}],
    "saturation_n": int,
    "picking": {"tp": int, "fp": int, "fn": int, "tn": int, "precision": float, "recall": float,
                "f_value": float, "predicted_success_initially_failure": int, "contacts_tp": int,
                "contacts_fp": int},
    "views_curve": [{"views": int, "t_err_mm": float, "detected": float, "n_b": float, "precision": float}],
    "ablations": {"*": {"success_rate": float, "precision": float, "recall": float}},
}
SUMMARY_SCHEMA: dict[str, Any] = {
    "parts": {"*": _PART_SCHEMA},
    "pose_timing": {"workers": [int], "objects": [int], "seconds": [[float]], "cores": int},
    "backend": str, "seed": int, "quick": bool, "wall_seconds": float,
}


def check_summary(summary: Any, schema: Any = None, where: str = "summary") -> None:
    """Raise DataError naming the first key of ``summary`` that does not follow the schema of the
    issue (:data:`SUMMARY_SCHEMA`; extra keys are allowed, ``"*"`` is any key)."""
    schema = SUMMARY_SCHEMA if schema is None else schema
    if isinstance(schema, dict):
        if not isinstance(summary, dict):
            raise DataError(f"{where}: expected an object, got {type(summary).__name__}")
        if set(schema) == {"*"}:
            if not summary:
                raise DataError(f"{where}: expected at least one entry")
            for k, v in summary.items():
                check_summary(v, schema["*"], f"{where}.{k}")
            return
        for k, sub in schema.items():
            if k not in summary:
                raise DataError(f"{where}: missing key {k!r}")
            check_summary(summary[k], sub, f"{where}.{k}")
    elif isinstance(schema, list):
        if not isinstance(summary, list):
            raise DataError(f"{where}: expected a list, got {type(summary).__name__}")
        for i, v in enumerate(summary):
            check_summary(v, schema[0], f"{where}[{i}]")
    elif schema is float:
        if isinstance(summary, bool) or not isinstance(summary, int | float):
            raise DataError(f"{where}: expected a number, got {summary!r}")
    elif schema is int:
        if isinstance(summary, bool) or not isinstance(summary, int):
            raise DataError(f"{where}: expected an integer, got {summary!r}")
    elif not isinstance(summary, schema):
        raise DataError(f"{where}: expected {schema.__name__}, got {summary!r}")
