"""The discriminator (paper Sec. 3): features -> predicted success rate ``S``.

Default: a scikit-learn random forest of ``N = 200`` trees of depth ``t_k = 5``, each grown on a
random 70% of the training samples (``max_samples=0.7``, bootstrap), split by Gini; ``S`` is the
mean over the trees of their success probability (what ``RandomForestClassifier.predict_proba``
computes). Ablations: ``gbdt`` (HistGradientBoosting) and ``svm`` (an RBF SVC whose scores are
calibrated to probabilities).

Models are saved with **skops** (never pickle). Loading refuses files that are not skops files,
hold types outside a short allowlist, or whose metadata is missing or does not match the
current feature parameters (a model is only valid for the feature it was trained on).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from binpick.cache import replacing
from binpick.config import DiscriminatorConfig
from binpick.errors import DataError, ModelFileError
from binpick.geometry import FloatArray
from binpick.grasping.swept import FeatureParams

MODEL_FORMAT = 1
#: the only non-default types a binpick model file may contain (skops' own trust list covers
#: the scikit-learn estimators and numpy arrays)
ALLOWED_TYPES = frozenset(
    {
        "sklearn.tree._tree.Tree",
        "sklearn.ensemble._hist_gradient_boosting.predictor.TreePredictor",
        "sklearn.calibration._CalibratedClassifier",
        "sklearn.calibration._SigmoidCalibration",
    }
)
_ESTIMATORS = {
    "rf": "RandomForestClassifier",
    "gbdt": "HistGradientBoostingClassifier",
    "svm": "CalibratedClassifierCV",
}


#: folds of the SVM's probability calibration (sklearn's CalibratedClassifierCV), at most
SVM_CALIBRATION_FOLDS = 3


def make_estimator(dcfg: DiscriminatorConfig, seed: int = 0, kind: str | None = None,
                   calibration_folds: int = SVM_CALIBRATION_FOLDS) -> Any:
    """A fresh, unfitted classifier of ``kind`` (default ``dcfg.classifier``), seeded.

    calibration_folds: the SVM's probability-calibration folds (each needs a sample of each
    outcome; :func:`fit_estimator` lowers it for small training sets)."""
    kind = kind or dcfg.classifier
    if kind == "rf":
        from sklearn.ensemble import RandomForestClassifier

        return RandomForestClassifier(
            n_estimators=dcfg.n_estimators,
            max_depth=dcfg.max_depth,
            max_samples=dcfg.max_samples,
            criterion=dcfg.criterion,
            bootstrap=True,
            n_jobs=1,
            random_state=seed,
        )
    if kind == "gbdt":
        from sklearn.ensemble import HistGradientBoostingClassifier

        return HistGradientBoostingClassifier(max_depth=dcfg.max_depth, random_state=seed)
    if kind == "svm":
        from sklearn.calibration import CalibratedClassifierCV
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import FunctionTransformer, StandardScaler
        from sklearn.svm import SVC

        # counts span orders of magnitude: log1p, then standardise, then an RBF SVM
        svc = make_pipeline(
            FunctionTransformer(np.log1p), StandardScaler(), SVC(kernel="rbf", random_state=seed)
        )
        return CalibratedClassifierCV(svc, ensemble=False, cv=int(calibration_folds))
    raise ValueError(f"unknown classifier {kind!r}: use rf, gbdt or svm")


def fit_estimator(dcfg: DiscriminatorConfig, X: ArrayLike, y: ArrayLike, seed: int = 0,
                  kind: str | None = None) -> Any | None:
    """A classifier of ``kind`` fitted on ``X (n, F)`` / ``y (n,)``; None when ``y`` cannot train
    one: a single outcome, or (SVM) a single sample of one outcome (its calibration folds are
    lowered to the rarer outcome's count, from 3 down to 2)."""
    y = np.asarray(y).astype(np.int64)
    counts = np.bincount(y, minlength=2)
    rare = int(counts.min())
    kind = kind or dcfg.classifier
    if rare == 0 or (kind == "svm" and rare < 2):
        return None
    est = make_estimator(dcfg, seed, kind, calibration_folds=min(SVM_CALIBRATION_FOLDS, rare))
    est.fit(np.asarray(X, dtype=np.float64), y)
    return est


def _check_xy(X: ArrayLike, y: ArrayLike, n_features: int) -> tuple[FloatArray, np.ndarray]:
    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y).astype(np.int64).reshape(-1)
    if X.ndim != 2 or X.shape[1] != n_features:
        raise DataError(f"features must be (n, {n_features}) (got shape {X.shape})")
    if len(X) != len(y):
        raise DataError(f"{len(X)} feature rows but {len(y)} labels")
    classes = np.unique(y)
    if len(classes) < 2:
        what = "successes" if len(classes) and classes[0] == 1 else "failures"
        raise DataError(f"cannot train on {len(y)} samples that are all {what}: need both outcomes")
    return X, y


def cross_val_accuracy(
    X: ArrayLike,
    y: ArrayLike,
    dcfg: DiscriminatorConfig,
    n_features: int,
    seed: int = 0,
    folds: int = 5,
    kind: str | None = None,
) -> float:
    """Stratified k-fold accuracy (k = ``folds``, fewer if a class has fewer samples)."""
    from sklearn.model_selection import StratifiedKFold, cross_val_score

    X, y = _check_xy(X, y, n_features)
    k = min(folds, int(np.bincount(y).min()))
    if k < 2:
        raise DataError(
            f"cross-validation needs at least 2 samples of each outcome "
            f"(got {int((y == 1).sum())} successes, {int((y == 0).sum())} failures)"
        )
    cv = StratifiedKFold(n_splits=k, shuffle=True, random_state=seed)
    # each training fold holds at least (k - 1) / k of the rarer outcome: the SVM calibrates on that
    rare = int(np.bincount(y).min()) * (k - 1) // k
    est = make_estimator(dcfg, seed, kind, calibration_folds=max(2, min(SVM_CALIBRATION_FOLDS, rare)))
    return float(np.mean(cross_val_score(est, X, y, cv=cv, scoring="accuracy")))


@dataclass(frozen=True)
class Discriminator:
    """A trained classifier and its metadata (kind, part, samples, feature parameters, versions).

    trees: for a random forest, the indices of the trees whose mean vote is ``S`` (None: all of
    them); :meth:`sample` draws such a subset, a Thompson-style sample of the forest (the online
    learner's exploration, :mod:`binpick.learning`). Not saved: a file always holds the whole forest.
    """

    estimator: Any
    metadata: dict[str, Any]
    trees: tuple[int, ...] | None = None

    @property
    def feature_params(self) -> FeatureParams:
        return FeatureParams(**self.metadata["feature_params"])

    @classmethod
    def train(
        cls,
        X: ArrayLike,
        y: ArrayLike,
        dcfg: DiscriminatorConfig,
        fp: FeatureParams,
        part: str,
        seed: int = 0,
        kind: str | None = None,
        extra: dict[str, Any] | None = None,
    ) -> Discriminator:
        """Fit on features ``X (n, b_y*b_z)`` and outcomes ``y (n,)`` (1 = success)."""
        import sklearn

        import binpick

        X, y = _check_xy(X, y, fp.size)
        kind = kind or dcfg.classifier
        est = fit_estimator(dcfg, X, y, seed, kind)
        if est is None:
            raise DataError(f"a {kind} discriminator needs both outcomes (the SVM: two of each); got "
                            f"{int((y == 1).sum())} successes and {int((y == 0).sum())} failures")
        meta = {
            "format": MODEL_FORMAT,
            "kind": kind,
            "part": part,
            "samples": len(y),
            "successes": int(y.sum()),
            "feature_params": fp.as_dict(),
            "binpick_version": getattr(binpick, "__version__", "0"),
            "sklearn_version": sklearn.__version__,
            **(extra or {}),
        }
        return cls(est, meta)

    def success_probability(self, X: ArrayLike) -> FloatArray:
        """``S (N,)``: predicted success rate of each feature row ``X (N, b_y*b_z)`` (for a forest
        the mean of :meth:`tree_probabilities` over :attr:`trees`)."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[0] == 0:
            return np.zeros(X.shape[0] if X.ndim == 2 else 0)
        est = self.estimator
        if self.metadata.get("kind") == "rf":
            # the mean over the trees of each tree's success probability: the same number as
            # est.predict_proba, without its per-call parallel-dispatch overhead (~20 ms)
            return self.tree_probabilities(X, self.trees).mean(axis=0)
        col = int(np.flatnonzero(est.classes_ == 1)[0])
        return est.predict_proba(X)[:, col].astype(np.float64)

    def tree_probabilities(self, X: ArrayLike, trees: tuple[int, ...] | None = None) -> FloatArray:
        """``(T, N)``: each tree's success probability for the rows ``X (N, b_y*b_z)`` (a random
        forest only; ``trees``: the indices of the T trees, None for all)."""
        est = self.estimator
        if self.metadata.get("kind") != "rf":
            raise DataError(f"tree votes need a random forest (this is a {self.metadata.get('kind')} model)")
        col = int(np.flatnonzero(est.classes_ == 1)[0])
        Xa = np.asarray(X, dtype=np.float64)
        X32 = np.ascontiguousarray(Xa.reshape(len(Xa), -1), dtype=np.float32)
        chosen = est.estimators_ if trees is None else [est.estimators_[i] for i in trees]
        out = np.zeros((len(chosen), len(X32)))
        for k, tree in enumerate(chosen):
            v = tree.tree_.predict(X32)[:, : len(est.classes_)]
            out[k] = v[:, col] / np.maximum(v.sum(axis=1), 1e-300)
        return out

    def sample(self, rng: np.random.Generator, n_trees: int) -> Discriminator:
        """A Thompson-style draw of this forest: the same model scoring with the mean vote of
        ``n_trees`` of its trees drawn without replacement (all of them when it has fewer). Each
        tree grew on its own bootstrap sample, so a few trees' vote is a sample of what the data
        allow, and it spreads most where the trees disagree."""
        total = len(self.estimator.estimators_)
        k = min(int(n_trees), total)
        return replace(self, trees=tuple(int(i) for i in np.sort(rng.choice(total, size=k, replace=False))))

    def save(self, path: str | Path) -> Path:
        """Write the model as a skops file (``.skops``)."""
        import skops.io as sio

        p = Path(path)
        with replacing(p) as tmp:  # the demo's cached model may be written by two processes at once
            meta = json.dumps(self.metadata, sort_keys=True)
            sio.dump({"estimator": self.estimator, "metadata": meta}, tmp)
        return p

    @classmethod
    def load(
        cls, path: str | Path, fp: FeatureParams | None = None, part: str | None = None
    ) -> Discriminator:
        """Read a model saved by :meth:`save`, refusing foreign, tampered or incompatible files.

        fp: the current feature parameters; a model trained with different ones is refused.
        part: the part it will be used for; a model trained for another part is refused.
        """
        import sklearn
        import skops.io as sio

        p = Path(path)
        if not p.is_file():
            raise ModelFileError(f"model file not found: {p}")
        try:
            untrusted = sio.get_untrusted_types(file=p)
        except Exception as exc:  # not a zip / not a skops schema
            raise ModelFileError(f"{p} is not a skops model file: {exc}") from None
        foreign = sorted(set(untrusted) - ALLOWED_TYPES)
        if foreign:
            raise ModelFileError(f"{p} contains unexpected types {foreign}: refusing to load it")
        try:
            obj = sio.load(p, trusted=list(untrusted))
        except Exception as exc:
            raise ModelFileError(f"{p} could not be loaded: {exc}") from None
        if not isinstance(obj, dict) or set(obj) != {"estimator", "metadata"}:
            raise ModelFileError(
                f"{p} is a skops file but not a binpick model (keys: "
                f"{sorted(obj) if isinstance(obj, dict) else type(obj).__name__})"
            )
        try:
            meta = json.loads(obj["metadata"])
        except (TypeError, ValueError):
            raise ModelFileError(f"{p}: model metadata is not valid JSON") from None
        if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT:
            raise ModelFileError(
                f"{p}: model format {meta.get('format') if isinstance(meta, dict) else meta!r}, "
                f"expected {MODEL_FORMAT}"
            )
        est = obj["estimator"]
        expected = _ESTIMATORS.get(meta.get("kind", ""))
        if expected is None or type(est).__name__ != expected:
            raise ModelFileError(
                f"{p}: metadata says {meta.get('kind')!r} but the file holds {type(est).__name__}"
            )
        if meta.get("sklearn_version", "").split(".")[:2] != sklearn.__version__.split(".")[:2]:
            raise ModelFileError(
                f"{p} was trained with scikit-learn {meta.get('sklearn_version')}, this is "
                f"{sklearn.__version__}: retrain it (binpick train)"
            )
        try:
            model_fp = FeatureParams(**meta["feature_params"])
        except (KeyError, TypeError):
            raise ModelFileError(f"{p}: model metadata has no valid feature_params") from None
        if fp is not None and model_fp != fp:
            diff = {k: (v, fp.as_dict()[k]) for k, v in model_fp.as_dict().items() if fp.as_dict()[k] != v}
            raise ModelFileError(
                f"{p} was trained with other feature parameters (model, config): {diff}; "
                "retrain it or use the config it was trained with"
            )
        if part is not None and meta.get("part") != part:
            raise ModelFileError(f"{p} was trained for part {meta.get('part')!r}, not {part!r}")
        return cls(est, meta)
