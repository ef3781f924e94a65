"""Scores of the reproduction: confusion counts, precision / recall / F, the accuracy curve.

Definitions (the paper's Tables 2 and 3): tp = predicted success and picked; fp = predicted
success, not picked; fn = predicted failure, picked; tn = predicted failure, not picked.
Precision = tp / (tp + fp), recall = tp / (tp + fn), F = their harmonic mean; an empty
denominator gives 0.0 (nothing predicted, nothing to be right about).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from binpick.config import DiscriminatorConfig
from binpick.errors import DataError


@dataclass(frozen=True)
class Confusion:
    """Confusion counts of predicted success (rows) against picked (columns)."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0

    @classmethod
    def of(cls, predicted: Iterable[bool], picked: Iterable[bool]) -> Confusion:
        """Counts from paired ``predicted`` and ``picked`` flags (same length)."""
        p = np.asarray(list(predicted), dtype=bool)
        y = np.asarray(list(picked), dtype=bool)
        if p.shape != y.shape:
            raise DataError(f"{p.size} predictions but {y.size} outcomes")
        return cls(int(np.sum(p & y)), int(np.sum(p & ~y)), int(np.sum(~p & y)), int(np.sum(~p & ~y)))

    @property
    def total(self) -> int:
        return self.tp + self.fp + self.fn + self.tn

    @property
    def precision(self) -> float:
        d = self.tp + self.fp
        return self.tp / d if d else 0.0

    @property
    def recall(self) -> float:
        d = self.tp + self.fn
        return self.tp / d if d else 0.0

    @property
    def f_value(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r > 0 else 0.0

    @property
    def success_rate(self) -> float:
        """Picked / all (every pick was executed)."""
        return (self.tp + self.fn) / self.total if self.total else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"tp": self.tp, "fp": self.fp, "fn": self.fn, "tn": self.tn,
                "precision": round(self.precision, 4), "recall": round(self.recall, 4),
                "f_value": round(self.f_value, 4)}


@dataclass(frozen=True)
class CurveJob:
    """One point of an accuracy curve: ``draws`` random draws of ``n`` training rows of ``X (m, F)``
    / ``y (m,)``, each scored on ``X_test (k, F)`` / ``y_test (k,)`` by a classifier of ``kind``.
    Picklable, so the points of every curve run on the reproduction's backend (any process)."""

    X: np.ndarray
    y: np.ndarray
    X_test: np.ndarray
    y_test: np.ndarray
    n: int
    draws: int
    dcfg: DiscriminatorConfig
    seed: int = 0
    kind: str | None = None


def curve_point(job: CurveJob) -> dict[str, Any]:
    """``{"n", "kind", "accuracy" (mean), "std", "draws"}`` of one :class:`CurveJob`.

    The draws derive from ``(seed, n)`` only, so a point is the same in any process. A draw that
    cannot train the classifier (one outcome only; for the SVM, whose probability calibration
    takes 2 folds, a single sample of one outcome) predicts its majority outcome, as any learner
    would."""
    from binpick.grasping.discriminator import fit_estimator

    X = np.asarray(job.X, dtype=np.float64)
    y = np.asarray(job.y).astype(np.int64)
    X_test = np.asarray(job.X_test, dtype=np.float64)
    y_test = np.asarray(job.y_test).astype(np.int64)
    rng = np.random.default_rng([int(job.seed), int(job.n)])
    accs = []
    for d in range(job.draws):
        idx = rng.choice(len(y), size=int(job.n), replace=False)
        yi = y[idx]
        with warnings.catch_warnings():  # "few bootstrap samples" at small n: that is the point
            warnings.simplefilter("ignore", UserWarning)
            est = fit_estimator(job.dcfg, X[idx], yi, seed=int(job.seed) * 1000 + d, kind=job.kind)
        if est is None:
            pred = np.full(len(y_test), int(np.mean(yi) >= 0.5))
        else:
            pred = est.predict(X_test)
        accs.append(float(np.mean(pred == y_test)))
    return {"n": int(job.n), "kind": job.kind or job.dcfg.classifier,
            "accuracy": round(float(np.mean(accs)), 4), "std": round(float(np.std(accs)), 4),
            "draws": job.draws}


MapFn = Callable[[Callable[[CurveJob], dict[str, Any]], Sequence[CurveJob]], Iterable[dict[str, Any]]]


def curve_jobs(
    X: np.ndarray, y: np.ndarray, X_test: np.ndarray, y_test: np.ndarray, sizes: Sequence[int], draws: int,
    dcfg: DiscriminatorConfig, seed: int = 0, kind: str | None = None,
) -> list[CurveJob]:
    """The :class:`CurveJob` of each ``n`` in ``sizes`` (``2 <= n <= len(y)``)."""
    if len(y_test) == 0:
        raise DataError("the accuracy curve needs held-out trials")
    if draws < 1:
        raise DataError(f"draws must be >= 1 (got {draws})")
    X, X_test = np.asarray(X, dtype=np.float64), np.asarray(X_test, dtype=np.float64)
    y, y_test = np.asarray(y).astype(np.int64), np.asarray(y_test).astype(np.int64)
    return [CurveJob(X, y, X_test, y_test, int(n), draws, dcfg, int(seed), kind)
            for n in sizes if 2 <= n <= len(y)]


def accuracy_curve(
    X: np.ndarray,
    y: np.ndarray,
    X_test: np.ndarray,
    y_test: np.ndarray,
    sizes: Sequence[int],
    draws: int,
    dcfg: DiscriminatorConfig,
    seed: int = 0,
    kind: str | None = None,
    map_fn: MapFn | None = None,
) -> list[dict[str, Any]]:
    """The paper's "test sample estimation": held-out accuracy against training-set size.

    For each ``n`` in ``sizes`` (at most ``len(y)``), ``draws`` random subsets of ``n`` rows of
    ``X (m, F)`` / ``y (m,)`` are drawn without replacement; a classifier of ``kind`` is trained on
    each and scored on ``X_test (k, F)`` / ``y_test (k,)`` (:func:`curve_point`). ``map_fn(fn, jobs)``
    runs the points (default: here, one after the other; the reproduction passes its backend's
    map, in any order). Returns ``[{"n", "kind", "accuracy" (mean), "std", "draws"}]`` by ``n``.
    """
    jobs = curve_jobs(X, y, X_test, y_test, sizes, draws, dcfg, seed, kind)
    run = map_fn if map_fn is not None else map
    return sorted(run(curve_point, jobs), key=lambda c: c["n"])


def saturation_n(curve: Sequence[dict[str, Any]], tolerance: float = 0.02, plateau_points: int = 3) -> int:
    """The smallest ``n`` from which the accuracy stays within ``tolerance`` of its plateau.

    The plateau is the mean accuracy of the ``plateau_points`` largest ``n`` (ours: the paper
    reads it off its Fig. 8). An empty curve gives 0.
    """
    if not curve:
        return 0
    pts = sorted(curve, key=lambda c: c["n"])
    acc = np.array([c["accuracy"] for c in pts], dtype=float)
    plateau = float(np.mean(acc[-min(plateau_points, len(acc)):]))
    ok = acc >= plateau - tolerance - 1e-12
    for i in range(len(pts)):
        if ok[i:].all():
            return int(pts[i]["n"])
    return int(pts[-1]["n"])  # pragma: no cover - the last point is always within


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial rate (95 % for ``z = 1.96``); ``(0, 1)`` when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return float(max(0.0, c - h)), float(min(1.0, c + h))


def majority_accuracy(y_train: np.ndarray, y_test: np.ndarray) -> float:
    """Accuracy on ``y_test`` of always predicting the majority outcome of ``y_train``."""
    y_train = np.asarray(y_train).astype(np.int64)
    y_test = np.asarray(y_test).astype(np.int64)
    if len(y_test) == 0:
        return 0.0
    maj = int(np.mean(y_train) >= 0.5) if len(y_train) else 1
    return float(np.mean(y_test == maj))
