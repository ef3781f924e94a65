"""Scores of the reproduction on hand-made counts and curves."""

import numpy as np
import pytest

from binpick.config import DiscriminatorConfig
from binpick.errors import DataError
from binpick.experiments.metrics import Confusion, accuracy_curve, majority_accuracy, saturation_n


def test_paper_tables_give_the_paper_scores():
    rect = Confusion(tp=40, fp=10, fn=1, tn=5)  # the paper's Table 2
    assert rect.precision == pytest.approx(0.80)
    assert rect.recall == pytest.approx(40 / 41)
    assert round(rect.f_value, 2) == 0.88
    cyl = Confusion(tp=46, fp=4, fn=0, tn=1)  # Table 3
    assert (round(cyl.precision, 2), cyl.recall, round(cyl.f_value, 2)) == (0.92, 1.0, 0.96)
    assert cyl.success_rate == pytest.approx(46 / 51)
    assert rect.as_dict() == {"tp": 40, "fp": 10, "fn": 1, "tn": 5, "precision": 0.8, "recall": 0.9756,
                              "f_value": 0.8791}


def test_counts_from_flags_and_empty_denominators():
    c = Confusion.of([True, True, False, False, True], [True, False, True, False, True])
    assert (c.tp, c.fp, c.fn, c.tn) == (2, 1, 1, 1)
    none = Confusion(tn=3)
    assert (none.precision, none.recall, none.f_value) == (0.0, 0.0, 0.0)
    with pytest.raises(DataError):
        Confusion.of([True], [True, False])


def test_saturation_is_where_the_curve_stays_within_two_points_of_its_plateau():
    acc = [0.55, 0.70, 0.79, 0.80, 0.83, 0.82, 0.84, 0.83]
    curve = [{"n": 10 * (i + 1), "accuracy": a} for i, a in enumerate(acc)]
    # plateau = mean of the last three = 0.83; 0.80 at n=40 is 3 points short, 0.83 at n=50 is in
    assert saturation_n(curve) == 50
    # a dip after reaching the plateau moves the saturation point behind the dip
    curve[5]["accuracy"] = 0.70
    assert saturation_n(curve) == 70
    assert saturation_n([]) == 0


def test_accuracy_curve_learns_a_separable_feature():
    rng = np.random.default_rng(0)
    X = rng.uniform(0, 10, size=(80, 3))
    y = (X[:, 0] > 5).astype(int)
    Xt = rng.uniform(0, 10, size=(40, 3))
    yt = (Xt[:, 0] > 5).astype(int)
    dcfg = DiscriminatorConfig(n_estimators=10)
    curve = accuracy_curve(X, y, Xt, yt, [10, 40, 80, 200], draws=3, dcfg=dcfg, seed=1)
    assert [c["n"] for c in curve] == [10, 40, 80]  # n beyond the pool is skipped
    assert curve[-1]["accuracy"] > 0.9 > majority_accuracy(y, yt)
    assert curve == accuracy_curve(X, y, Xt, yt, [10, 40, 80], draws=3, dcfg=dcfg, seed=1)  # seeded
    # a label independent of the features cannot be learnt
    noise = accuracy_curve(X, rng.integers(0, 2, 80), Xt, rng.integers(0, 2, 40), [80], 3, dcfg)
    assert noise[0]["accuracy"] < 0.75


def test_every_classifier_draws_a_curve_even_from_tiny_training_sets():
    """The SVM's calibration needs 2 samples of each outcome: a draw with fewer predicts its
    majority instead of failing; gbdt and svm learn the separable feature too."""
    rng = np.random.default_rng(2)
    X = rng.uniform(0, 10, size=(60, 3))
    y = (X[:, 0] > 8).astype(int)  # rare successes: small draws hold 0 or 1 of them
    Xt = rng.uniform(0, 10, size=(40, 3))
    yt = (Xt[:, 0] > 8).astype(int)
    dcfg = DiscriminatorConfig(n_estimators=10)
    for kind in ("gbdt", "svm"):
        curve = accuracy_curve(X, y, Xt, yt, [4, 60], draws=4, dcfg=dcfg, seed=0, kind=kind)
        assert [c["kind"] for c in curve] == [kind, kind]
        assert curve[-1]["accuracy"] > majority_accuracy(y, yt)


def test_curve_points_run_in_any_order_on_a_process_pool():
    from binpick.experiments.runner import JobRunner

    rng = np.random.default_rng(3)
    X = rng.uniform(0, 10, size=(50, 3))
    y = (X[:, 1] > 5).astype(int)
    dcfg = DiscriminatorConfig(n_estimators=5)
    serial = accuracy_curve(X, y, X, y, [10, 30, 50], draws=2, dcfg=dcfg, seed=4)
    with JobRunner("local", 2) as runner:
        pooled = accuracy_curve(X, y, X, y, [10, 30, 50], draws=2, dcfg=dcfg, seed=4, map_fn=runner.map)
    assert pooled == serial


def test_wilson_interval_brackets_the_rate():
    from binpick.experiments.metrics import wilson_interval

    lo, hi = wilson_interval(50, 50)
    assert hi == 1.0 and 0.92 < lo < 0.94  # 50 of 50 does not prove 100 %
    lo, hi = wilson_interval(25, 50)
    assert lo < 0.5 < hi and hi - lo == pytest.approx(0.27, abs=0.01)
    assert wilson_interval(0, 0) == (0.0, 1.0)
