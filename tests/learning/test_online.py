"""The online learner: rows appended per executed pick, refits that change (or keep) the model
version, exploration on until the forest is trusted, calibration."""

from __future__ import annotations

import numpy as np
import pytest

from binpick.config import Config, replace
from binpick.errors import ConfigError
from binpick.experiments.store import TrialRecord, TrialStore
from binpick.grasping.database import build_database
from binpick.grasping.discriminator import Discriminator
from binpick.grasping.policy import PlanningState
from binpick.grasping.swept import FeatureParams
from binpick.grasping.synthetic import approach_cone_feasible, flat_scene
from binpick.learning import EXPERIMENT, OnlineLearner, calibration, fit_version
from binpick.learning.online import outcome_weights
from binpick.parts import get_part

SMALL = {"grasping.contact_samples": 80, "grasping.approach_rotations": 6,
         "grasping.grasp_depths": (0.004, 0.012), "grasping.database_size": 40,
         "discriminator.n_estimators": 20, "learning.initial_trials": 4, "learning.refit_every": 3,
         "learning.trust_min_samples": 12, "learning.trust_oob_error": 0.2, "learning.thompson_trees": 3}
CFG = replace(Config(), **SMALL)
POSE = np.eye(4)


@pytest.fixture(scope="module")
def rect():
    return get_part("rect")


@pytest.fixture(scope="module")
def db(rect):
    return build_database(rect, CFG.hand, CFG.grasping, np.random.default_rng(0))


def _feature(success: bool, rng: np.random.Generator) -> np.ndarray:
    """Crowded swept volumes fail, empty ones succeed (a rule the forest can learn)."""
    return rng.poisson(1.0, 25).astype(float) + (0.0 if success else 6.0)


def _learner(tmp_path, rect, db, cfg=CFG, background=False):
    return OnlineLearner(cfg, rect, tmp_path / "store", db, approach_cone_feasible(60.0),
                         background=background)


def _observe(learner, outcomes, rng):
    for s in outcomes:
        learner.observe(POSE, bool(s), feature=_feature(bool(s), rng))


def test_store_append_numbers_rows_and_remove_drops_them(tmp_path):
    rec = TrialRecord(99, "rect", True, feature=(1.0,) * 25)
    with TrialStore(tmp_path, experiment=EXPERIMENT) as st:
        assert [st.append(rec), st.append(rec), st.append(rec)] == [1, 2, 3]
        assert st.remove([2, 7]) == 1 and st.seeds() == {1, 3}
        assert st.append(rec) == 4
    with TrialStore(tmp_path) as st:  # collect's own table in the same file is untouched
        assert len(st) == 0


def test_every_outcome_is_a_stored_row_with_the_version_that_chose_it(tmp_path, rect, db):
    learner = _learner(tmp_path, rect, db)
    rng = np.random.default_rng(0)
    _observe(learner, [1, 0, 1], rng)
    assert learner.current.version == 0 and learner.mode() == "naive"  # cold start: 3 < 4 rows
    _observe(learner, [0], rng)  # the 4th row: the first fit, both outcomes
    assert learner.current.version == 1 and learner.mode() == "explore"
    with TrialStore(tmp_path / "store", experiment=EXPERIMENT) as st:
        recs = st.records()
    assert [r.seed for r in recs] == [1, 2, 3, 4] and [r.success for r in recs] == [True, False, True, False]
    assert all(r.extras["model_version"] == -1 and len(r.feature) == 25 for r in recs)  # bare poses
    assert (tmp_path / "store" / "models" / f"{EXPERIMENT}-v1.skops").is_file()
    # a bare pose that no round chose and no feature: nothing to learn from
    assert learner.observe(POSE, True) is None


def test_a_planned_grasp_is_recorded_with_its_version_mode_and_forest_S(tmp_path, rect, db):
    learner = _learner(tmp_path, rect, db)
    scene = flat_scene(rect, CFG, np.random.default_rng(4))
    state = PlanningState(scene.hypotheses, scene.points, scene.grid)
    g = learner.plan(state).best  # naive: version 0
    assert g is not None and np.isnan(g.S)
    learner.observe(g, True)
    _observe(learner, [0, 1, 0], np.random.default_rng(1))
    assert learner.mode() == "explore"
    g2 = learner.plan(state).best
    assert g2 is not None
    learner.observe(g2.candidate.T_world_tcp, False)  # the bare pose, as binpick serve reports it
    with TrialStore(tmp_path / "store", experiment=EXPERIMENT) as st:
        first, last = st.records()[0], st.records()[-1]
    assert first.extras["model_version"] == 0 and first.extras["mode"] == "naive"
    assert first.predicted_s is None
    assert last.extras["model_version"] == 1 and last.extras["mode"] == "explore"
    model = learner.current.model
    assert last.predicted_s == pytest.approx(model.success_probability(g2.feature[None])[0])  # whole forest


def test_a_background_refit_changes_the_model_version(tmp_path, rect, db):
    learner = _learner(tmp_path, rect, db, background=True)
    rng = np.random.default_rng(2)
    _observe(learner, [1, 0, 1, 0], rng)
    learner.wait()
    assert learner.current.version == 1
    first = learner.current.model
    _observe(learner, [1, 1], rng)  # 2 rows since the fit: not due yet (refit_every 3)
    learner.wait()
    assert learner.current.version == 1 and learner.current.model is first
    _observe(learner, [0], rng)
    learner.wait()
    assert learner.current.version == 2 and learner.current.samples == 7
    assert learner.current.model is not first and learner.summary()["refits"] == 2


def test_a_refit_on_one_outcome_keeps_the_old_model(tmp_path, rect, db):
    learner = _learner(tmp_path, rect, db)
    rng = np.random.default_rng(3)
    _observe(learner, [1, 1, 1, 1, 1], rng)  # due at every row, but one outcome only: no forest yet
    assert learner.current.version == 0 and learner.log.failed == 2
    assert "all successes" in learner.log.last_error
    _observe(learner, [0], rng)
    assert learner.current.version == 1
    model = learner.current.model
    with TrialStore(tmp_path / "store", experiment=EXPERIMENT) as st:
        st.remove([6])  # the only failure is gone: the next fit sees successes only
    _observe(learner, [1, 1, 1, 1], rng)  # 5 rows left + 4: 3 since the last fit, due
    assert learner.log.failed == 3 and learner.current.version == 1 and learner.current.model is model
    assert learner.mode() == "explore"


def test_exploration_stops_once_the_forest_is_trusted(tmp_path, rect, db):
    learner = _learner(tmp_path, rect, db)
    rng = np.random.default_rng(5)
    _observe(learner, [1, 0, 1, 0], rng)
    assert learner.mode() == "explore" and not learner.current.trusted  # 4 < trust_min_samples 12
    _observe(learner, [1, 0] * 4 + [1], rng)  # refits at 7, 10, 13 rows; a rule the forest learns
    v = learner.current
    assert v.samples == 13 and v.oob_error is not None and v.oob_error <= 0.2 and v.trusted
    assert learner.mode() == "learned"
    greedy = replace(CFG, **{"learning.exploration": "greedy"})
    assert _learner(tmp_path / "g", rect, db, greedy).mode(learner.current.__class__(1, v.model)) == "learned"


def test_thompson_draws_score_with_a_subset_of_the_trees():
    fp = FeatureParams.from_config(CFG.grasping, CFG.hand)
    rng = np.random.default_rng(0)
    y = np.r_[np.zeros(20, int), np.ones(20, int)]
    X = np.array([_feature(bool(s), rng) for s in y]) + rng.normal(0, 2, (40, 25))
    model = Discriminator.train(X, y, CFG.discriminator, fp, "rect")
    votes = model.tree_probabilities(X[:5])
    assert votes.shape == (20, 5) and np.allclose(votes.mean(0), model.success_probability(X[:5]))
    draw = model.sample(np.random.default_rng(1), 3)
    assert len(draw.trees) == 3
    assert np.allclose(draw.success_probability(X[:5]), votes[list(draw.trees)].mean(0))
    assert len(model.sample(rng, 500).trees) == 20  # capped at the forest's size


def test_resume_takes_the_latest_saved_version_and_continues_the_numbers(tmp_path, rect, db):
    learner = _learner(tmp_path, rect, db)
    rng = np.random.default_rng(6)
    _observe(learner, [1, 0, 1, 0], rng)
    again = _learner(tmp_path, rect, db)
    v = again.current
    assert v.version == 1 and v.samples == 4 and v.rows == 4 and v.oob_error == learner.current.oob_error
    S = np.array([_feature(True, rng)])
    assert v.model.success_probability(S) == pytest.approx(learner.current.model.success_probability(S))
    _observe(again, [1, 0, 1], rng)  # 3 rows since the saved version's fit
    assert again.current.version == 2 and again.current.samples == 7


def test_outcome_weights_cap_the_share_and_calibration_scores():
    y = np.r_[np.ones(9, int), 0]
    w = outcome_weights(y, 0.75)
    assert w[y == 1].sum() / w.sum() == pytest.approx(0.75) and w[-1] == 1.0
    assert np.all(outcome_weights(y, 1.0) == 1.0)
    cal = calibration([0.9, 0.9, 0.1, 0.2], [1, 0, 0, 0], bins=5)
    assert cal["brier"] == pytest.approx((0.01 + 0.81 + 0.01 + 0.04) / 4)
    assert cal["curve"][-1] == {"predicted": 0.9, "observed": 0.5, "n": 2}
    assert fit_version(np.zeros((3, 25)), [1, 1, 1], CFG, FeatureParams.from_config(CFG.grasping, CFG.hand),
                       "rect", 1) is None


def test_a_store_learns_one_mesh_and_refuses_another_of_the_same_name(tmp_path):
    """A user mesh's rows go to its store under its name; another mesh file of the same name (an
    edited part) is refused there, and collect's rows of another mesh are not trained on."""
    from binpick.errors import DataError
    from binpick.learning.online import training_rows
    from binpick.shapes import example_mesh

    example_mesh("tee").export(tmp_path / "tee.stl")
    (tmp_path / "edited").mkdir()
    example_mesh("hexprism").export(tmp_path / "edited" / "tee.stl")
    tee, edited = get_part(tmp_path / "tee.stl"), get_part(tmp_path / "edited" / "tee.stl")
    assert tee.name == edited.name == "tee" and tee.fingerprint != edited.fingerprint
    store = tmp_path / "store"
    fp = FeatureParams.from_config(CFG.grasping, CFG.hand)
    learner = OnlineLearner(CFG, tee, store, None, None, background=False)  # records outcomes only
    _observe(learner, [1, 0, 1, 0], np.random.default_rng(8))
    assert learner.current.version == 1 and len(learner.training_rows()[1]) == 4
    with TrialStore(store, experiment=EXPERIMENT) as st:
        assert {r.part for r in st.records()} == {"tee"}
        assert st.get_meta(f"{EXPERIMENT}:mesh") == tee.fingerprint
    with pytest.raises(DataError, match="another part named 'tee'"):
        OnlineLearner(CFG, edited, store, None, None, background=False)
    with TrialStore(store) as st:  # collect's trials of the edited mesh in the same file
        st.bind("tee", "h", fp.as_dict(), edited.fingerprint)
        st.add(TrialRecord(1, "tee", True, feature=(0.0,) * 25))
    assert len(training_rows(store, "tee", fp, tee.fingerprint)[1]) == 4
    assert len(training_rows(store, "tee", fp, edited.fingerprint)[1]) == 5


def test_online_learning_needs_the_forest(tmp_path, rect, db):
    with pytest.raises(ConfigError, match="classifier"):
        _learner(tmp_path, rect, db, replace(CFG, **{"discriminator.classifier": "svm"}))


def test_a_policy_walk_holds_the_refit_worker_stopped(tmp_path, rect, db):
    import os
    import sys

    from binpick.learning.online import _pool, paused_refits

    if not sys.platform.startswith("linux"):
        pytest.skip("reads /proc")
    learner = _learner(tmp_path, rect, db, background=True)
    pids = list(_pool(CFG.learning.refit_nice)._processes)
    _observe(learner, [1, 0, 1, 0], np.random.default_rng(7))  # a refit is on its way

    def stopped(pid: int) -> bool:  # a signal lands asynchronously: ask /proc until it shows (2 s at most)
        import time

        for _ in range(200):
            s = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
            if s in "Tt" or _ == 199:
                return s in "Tt"
            time.sleep(0.01)
        return False

    with paused_refits(), paused_refits():  # nested: the last one out lets it go on
        assert pids and all(stopped(p) for p in pids)
    import time

    time.sleep(0.2)
    assert not any(open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()[0] in "Tt" for p in pids)
    learner.close()
    assert learner.current.version == 1 and os.getpid() not in pids


def test_learners_sharing_a_store_never_save_over_each_other(tmp_path, rect, db):
    a, b = _learner(tmp_path, rect, db), _learner(tmp_path, rect, db)  # both would number the next 1
    rng = np.random.default_rng(8)
    _observe(a, [1, 0, 1, 0], rng)
    _observe(b, [1, 0, 1], rng)  # b has no forest yet: its first fit, at 5 rows, takes the next number
    assert a.current.version == 1 and b.current.version == 2
    models = tmp_path / "store" / "models"
    assert {p.name for p in models.glob("*.skops")} == {f"{EXPERIMENT}-v1.skops", f"{EXPERIMENT}-v2.skops"}
    assert Discriminator.load(models / f"{EXPERIMENT}-v2.skops").metadata["online_version"] == 2
