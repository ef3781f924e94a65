"""``binpick train``: fit the discriminator on collected trials and cross-validate it.

A training set *teaches* only when both outcomes are present in numbers (:func:`teachability`):
with 2 successes in 40 trials (naive picks in 29-part piles) a forest predicts failure
everywhere and its cross-validated accuracy is the majority share (0.95), which looks good and
means nothing. Such a set is refused (``allow_degenerate`` trains on it anyway, with a warning).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from binpick.config import Config
from binpick.errors import DataError
from binpick.experiments.store import load_training_data
from binpick.grasping.discriminator import Discriminator, cross_val_accuracy
from binpick.grasping.swept import FeatureParams

#: the rarer outcome must hold at least this many trials ... (ours: the smallest count that gives
#: 5-fold cross-validation one trial of it per fold)
MIN_MINORITY = 5
#: ... and at least this share of the trials (ours: 2 successes in 40 naive trials made a forest that
#: predicted failure on all 157 first views of five 29-part piles; the paper's regime is 40-65 %)
MIN_MINORITY_SHARE = 0.15


class DegenerateTrainingSetError(DataError):
    """A training set whose rarer outcome is too rare to learn from (see :func:`teachability`)."""


@dataclass(frozen=True)
class Teachability:
    """Outcome counts of a training set and whether the rarer one is frequent enough.

    needed: the rarer outcome's count a set of ``samples`` needs,
    ``max(MIN_MINORITY, ceil(MIN_MINORITY_SHARE * samples))``.
    """

    samples: int
    successes: int

    @property
    def failures(self) -> int:
        return self.samples - self.successes

    @property
    def minority(self) -> int:
        return min(self.successes, self.failures)

    @property
    def needed(self) -> int:
        return max(MIN_MINORITY, math.ceil(MIN_MINORITY_SHARE * self.samples - 1e-9))

    @property
    def ok(self) -> bool:
        return self.minority >= self.needed

    def describe(self) -> str:
        """``"2 successes and 38 failures in 40 trials (the rarer outcome needs >= 6: max(5, 15 %))"``."""
        return (f"{self.successes} successes and {self.failures} failures in {self.samples} trials "
                f"(the rarer outcome needs >= {self.needed}: max({MIN_MINORITY}, "
                f"{MIN_MINORITY_SHARE:.0%}))")

    def as_dict(self) -> dict[str, Any]:
        return {"samples": self.samples, "successes": self.successes, "failures": self.failures,
                "needed": self.needed, "teachable": self.ok}


def teachability(y: ArrayLike) -> Teachability:
    """:class:`Teachability` of the outcomes ``y (n,)`` (1 = success)."""
    y = np.asarray(y).astype(np.int64).reshape(-1)
    return Teachability(len(y), int(y.sum()))


def check_teachable(y: ArrayLike, what: str, advice: str) -> Teachability:
    """Raise :class:`DegenerateTrainingSetError` ("<what> cannot teach: <counts>; <advice>") unless the
    outcomes ``y`` teach; return their :class:`Teachability`."""
    t = teachability(y)
    if not t.ok:
        raise DegenerateTrainingSetError(f"{what} cannot teach a discriminator: {t.describe()}; {advice}")
    return t


TRAIN_ADVICE = ("collect more trials into the same run (binpick collect --trials N resumes), or trials "
                "where the outcome is less lopsided (another layout or count, or "
                "grasping.naive_target = \"top\" in piles); --allow-degenerate trains anyway")


def train_from_runs(
    run_dirs: list[str | Path], out: str | Path, cfg: Config, classifier: str | None = None, folds: int = 5,
    allow_degenerate: bool = False,
) -> dict[str, Any]:
    """Train on the valid trials of ``run_dirs``, save the model to ``out`` (skops), report.

    Returns ``{"samples", "successes", "cv_accuracy", "classifier", "part", "model", "folds",
    "teachable"}`` (and ``"warning"`` for a degenerate set trained with ``allow_degenerate``);
    cv_accuracy is the stratified k-fold accuracy (k = ``folds``, fewer for a rare class). A set
    that cannot teach (:func:`teachability`) raises :class:`DegenerateTrainingSetError` unless
    ``allow_degenerate``; a set of one outcome always raises DataError.
    """
    X, y, part, fparams = load_training_data(run_dirs)
    try:
        fp = FeatureParams(**fparams) if fparams else FeatureParams.from_config(cfg.grasping, cfg.hand)
    except TypeError:
        raise DataError(f"the runs' feature parameters are not understood: {fparams}") from None
    if X.shape[1] != fp.size:
        raise DataError(f"features have {X.shape[1]} values but the feature parameters give {fp.size}")
    kind = classifier or cfg.discriminator.classifier
    n_pos = int(y.sum())
    if n_pos in (0, len(y)):
        what = "successes" if n_pos else "failures"
        raise DataError(f"all {len(y)} valid trials are {what}: the discriminator needs both outcomes")
    teach = teachability(y)
    if not teach.ok and not allow_degenerate:
        check_teachable(y, "the training set", TRAIN_ADVICE)
    acc = cross_val_accuracy(X, y, cfg.discriminator, fp.size, seed=cfg.seed, folds=folds, kind=kind)
    model = Discriminator.train(
        X,
        y,
        cfg.discriminator,
        fp,
        part,
        seed=cfg.seed,
        kind=kind,
        extra={"cv_accuracy": acc, "runs": [str(Path(d).name) for d in run_dirs], "teachable": teach.ok},
    )
    path = model.save(out)
    res: dict[str, Any] = {
        "samples": len(y),
        "successes": n_pos,
        "cv_accuracy": float(np.round(acc, 6)),
        "classifier": kind,
        "part": part,
        "model": str(path),
        "folds": int(min(folds, n_pos, len(y) - n_pos)),
        "teachable": teach.ok,
    }
    if not teach.ok:
        res["warning"] = (f"degenerate training set, trained anyway: {teach.describe()}; its accuracy "
                          f"is close to the majority share {max(n_pos, len(y) - n_pos) / len(y):.2f}")
    return res
