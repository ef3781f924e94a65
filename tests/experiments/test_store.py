from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest

from binpick.config import Config, config_hash, replace
from binpick.errors import DataError
from binpick.experiments.store import (
    STORE_NAME,
    TrialRecord,
    TrialStore,
    load_training_data,
    record_from,
)
from binpick.grasping.swept import FeatureParams
from binpick.sim.execute import SimOutcome

CFG = Config()
FP = FeatureParams.from_config(CFG.grasping, CFG.hand).as_dict()


def _rec(seed, success=True, valid=True, feature=True, rng=None):
    rng = rng or np.random.default_rng(seed)
    f = tuple(float(v) for v in rng.poisson(2.0, 25)) if feature else None
    return TrialRecord(
        seed,
        "rect",
        success,
        valid,
        f,
        3,
        0.6,
        None,
        (2,) if not success else (),
        False,
        {"perception": 0.01, "plan": 0.002},
        config_hash(CFG),
        "lifted" if success else "stalled",
    )


def test_commits_each_trial_and_resumes(tmp_path):
    run = tmp_path / "run"
    with TrialStore(run) as st:
        st.bind("rect", config_hash(CFG), FP)
        st.add(_rec(0))
        st.add(_rec(1, success=False))
        # committed: another connection sees both rows before this one closes
        n = sqlite3.connect(run / STORE_NAME).execute("SELECT COUNT(*) FROM trials").fetchone()[0]
        assert n == 2
        with pytest.raises(DataError, match="seed 1"):
            st.add(_rec(1))
    with TrialStore(run, create=False) as st:  # "rerun": only the missing seeds remain
        st.bind("rect", config_hash(CFG), FP)
        assert st.pending(range(5)) == [2, 3, 4]
        recs = st.records()
        assert [r.seed for r in recs] == [0, 1] and recs[1].touched == (2,) and recs[1].finger_contact
        assert recs[0].feature == _rec(0).feature and recs[0].timings == {"perception": 0.01, "plan": 0.002}
        assert st.feature_params == FP


def test_refuses_mixing_experiments_and_bad_folders(tmp_path):
    with TrialStore(tmp_path / "run") as st:
        st.bind("rect", config_hash(CFG), FP)
        with pytest.raises(DataError, match="part"):
            st.bind("cyl", config_hash(CFG), FP)
        other = config_hash(replace(CFG, **{"grasping.alpha": 0.5}))
        with pytest.raises(DataError, match="config_hash"):
            st.bind("rect", other, FP)
    assert config_hash(replace(CFG, seed=7)) == config_hash(CFG)  # the run seed is not part of it
    with pytest.raises(DataError, match="no trial store"):
        TrialStore(tmp_path / "nothing", create=False)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / STORE_NAME).write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(DataError):
        TrialStore(tmp_path / "junk")


def test_a_store_is_bound_to_its_parts_mesh_not_only_its_name(tmp_path):
    """Two mesh files of one name (an edited part) are two parts: a store of one refuses the
    other's trials, and train refuses to pool their runs."""
    for run, mesh in (("a", "1111"), ("b", "2222")):
        with TrialStore(tmp_path / run) as st:
            st.bind("bracket", config_hash(CFG), FP, mesh)
            st.add(_rec(0))
            st.add(_rec(1, success=False))
    with TrialStore(tmp_path / "a") as st:
        st.bind("bracket", config_hash(CFG), FP, "1111")  # the same mesh resumes
        with pytest.raises(DataError, match=r"another part named 'bracket' \(mesh 1111"):
            st.bind("bracket", config_hash(CFG), FP, "2222")
    with pytest.raises(DataError, match="another mesh named 'bracket'"):
        load_training_data([tmp_path / "a", tmp_path / "b"])
    assert len(load_training_data([tmp_path / "a", tmp_path / "a"])[1]) == 4


def test_training_data_uses_valid_trials_with_a_grasp(tmp_path):
    with TrialStore(tmp_path / "run") as st:
        st.bind("rect", config_hash(CFG), FP)
        st.add(_rec(0))
        st.add(_rec(1, success=False))
        st.add(_rec(2, valid=False))
        st.add(_rec(3, feature=False))
        X, y = st.training_data()
    assert X.shape == (2, 25) and y.tolist() == [1, 0]
    X2, _, part, fp = load_training_data([tmp_path / "run"])
    assert np.array_equal(X2, X) and part == "rect" and fp == FP


def test_record_from_planner_and_outcome():
    class G:  # what the naive policy returns, as far as the store is concerned
        S, n_b, stability, feature = float("nan"), 4, 0.55, np.arange(25.0)

    out = SimOutcome(success=False, target=3, touched=(1, 5), lifted=(3, 5), reason="other part lifted")
    r = record_from(9, "rect", G, out, {"plan": 0.1}, "abc")
    assert (r.seed, r.success, r.valid, r.n_b, r.predicted_s, r.touched, r.other_lifted) == (
        9,
        False,
        True,
        4,
        None,
        (1, 5),
        True,
    )
    assert r.feature == tuple(range(25))
    none = record_from(10, "rect", None, None)
    assert not none.valid and none.reason == "no grasp"


def _fill(run, n, rng, single_class=False):
    with TrialStore(run) as st:
        st.bind("rect", config_hash(CFG), FP)
        for s in range(n):
            f = rng.poisson(1.0, 25).astype(float)
            fail = (s % 2 == 0) and not single_class
            if fail:
                f[:5] += 6
            st.add(TrialRecord(s, "rect", not fail, True, tuple(f), 0, 0.5, None, (), False, {}, "h", ""))


def test_train_cli(tmp_path, run_cli):
    rng = np.random.default_rng(0)
    _fill(tmp_path / "a", 20, rng)
    _fill(tmp_path / "b", 16, rng)
    cfg = tmp_path / "small.toml"
    cfg.write_text("[discriminator]\nn_estimators = 20\n")
    model = tmp_path / "model.skops"
    r = run_cli(
        "train", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(model), "--config", str(cfg), "--json"
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["samples"] == 36 and res["successes"] == 18 and res["cv_accuracy"] > 0.8
    assert model.is_file()
    # errors: missing run, empty run, single class, bad classifier
    r = run_cli("train", str(tmp_path / "missing"), "--out", str(model))
    assert r.returncode == 2 and "not found" in r.stderr and "Traceback" not in r.stderr
    with TrialStore(tmp_path / "empty"):
        pass
    r = run_cli("train", str(tmp_path / "empty"), "--out", str(model))
    assert r.returncode == 2 and "no valid trials" in r.stderr
    _fill(tmp_path / "one", 12, rng, single_class=True)
    r = run_cli("train", str(tmp_path / "one"), "--out", str(model))
    assert r.returncode == 2 and "successes" in r.stderr
