"""binpick reproduce: trials committed one by one, resumable, the same for any backend and workers."""

import importlib.util
import json
import sqlite3

import numpy as np
import pytest

from binpick.config import Config, replace
from binpick.errors import BinPickError, DataError
from binpick.experiments.picking import TrialJob
from binpick.experiments.reproduce import TRAIN_OFFSET, RunOptions, Sizes, _prefix_until, _Run
from binpick.experiments.runner import check_backend
from binpick.experiments.store import TrialRecord, TrialStore

HAS_RAY = importlib.util.find_spec("ray") is not None


def _cfg() -> Config:
    return replace(Config(), **{"scene.count": 3, "discriminator.n_estimators": 10, "seed": 2})


def _naive(out, n, workers=1, backend="local", progress=None):
    with _Run(_cfg(), RunOptions(out=out, workers=workers, backend=backend), Sizes(), progress) as run:
        return run.naive("cyl", TRAIN_OFFSET, n, "training")


def _key(recs):
    return [(r.seed, r.success, r.valid, r.feature, r.n_b, r.touched, r.reason) for r in recs]


def test_same_trials_with_one_and_two_workers(tmp_path):
    a = _naive(tmp_path / "a", 3, workers=1)
    b = _naive(tmp_path / "b", 3, workers=2)
    assert [r.seed for r in a] == [2_000_000, 2_000_001, 2_000_002]  # seeds from the run seed
    assert _key(a) == _key(b)
    assert all(r.valid and r.feature is not None for r in a)
    # the rows are in OUT/trials.sqlite, in the experiment's own table
    con = sqlite3.connect(tmp_path / "a" / "trials.sqlite")
    assert con.execute("SELECT COUNT(*) FROM trials__train_cyl").fetchone()[0] == 3
    con.close()


@pytest.mark.skipif(not HAS_RAY, reason="ray is not installed (pip install 'binpick[ray]')")
def test_ray_backend_gives_the_same_trials(tmp_path):
    local = _naive(tmp_path / "local", 2, workers=1)
    ray = _naive(tmp_path / "ray", 2, workers=2, backend="ray")
    assert _key(ray) == _key(local)
    # the accuracy curves' points run as Ray tasks too, with the same numbers
    from binpick.config import DiscriminatorConfig
    from binpick.experiments.metrics import accuracy_curve
    from binpick.experiments.runner import JobRunner

    rng = np.random.default_rng(0)
    X = rng.uniform(0, 10, size=(30, 3))
    y = (X[:, 0] > 5).astype(int)
    dcfg = DiscriminatorConfig(n_estimators=5)
    with JobRunner("ray", 2) as runner:
        on_ray = accuracy_curve(X, y, X, y, [10, 30], 2, dcfg, seed=1, kind="svm", map_fn=runner.map)
    assert on_ray == accuracy_curve(X, y, X, y, [10, 30], 2, dcfg, seed=1, kind="svm")


def test_killed_run_resumes_without_duplicates_or_gaps(tmp_path):
    seen = []

    def kill_after_two(stage, done, total):
        seen.append(done)
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _naive(tmp_path, 4, progress=kill_after_two)
    with TrialStore(tmp_path, experiment="train/cyl") as st:
        assert sorted(st.seeds()) == [2_000_000, 2_000_001]  # the committed ones survive
    done = []
    recs = _naive(tmp_path, 4, progress=lambda s, d, t: done.append(d))
    assert done[0] == 2 and done[-1] == 4  # the rerun started from the two stored trials
    assert [r.seed for r in recs] == list(range(2_000_000, 2_000_004))
    with TrialStore(tmp_path, experiment="train/cyl") as st:
        assert len(st) == 4
    assert _key(recs) == _key(_naive(tmp_path / "fresh", 4))  # same as an uninterrupted run


def test_store_refuses_another_config_in_the_same_folder(tmp_path):
    _naive(tmp_path, 1)
    other = replace(_cfg(), **{"scene.count": 4})
    with _Run(other, RunOptions(out=tmp_path, workers=1), Sizes(), None) as run, \
            pytest.raises(DataError, match="config_hash"):
        run.naive("cyl", TRAIN_OFFSET, 1, "training")


def test_picks_stop_at_the_kth_predicted_success_in_seed_order():
    def rec(seed, pred, valid=True):
        return TrialRecord(seed, "rect", True, valid, extras={"predicted_success": pred})

    recs = [rec(5, True), rec(1, False), rec(2, True), rec(3, True, valid=False), rec(4, True)]
    assert _prefix_until(recs, 2) == 4  # seeds 1, 2, 3 (invalid: not counted), 4
    assert _prefix_until(recs, 4) is None


def test_bad_backend_choices_are_refused(run_cli, tmp_path):
    with pytest.raises(BinPickError, match="local or ray"):
        check_backend("dask", 1, None)
    with pytest.raises(BinPickError, match="needs --backend ray"):
        check_backend("local", 1, "ray://head:10001")
    with pytest.raises(DataError, match="picks"):
        Sizes(picks=0).check()
    for args, msg in ((["--backend", "dask"], "local or ray"), (["--workers", "0"], "--workers"),
                      (["--parts", "rect,,cyl"], "--parts"), (["--parts", "nosuchpart"], "nosuchpart")):
        r = run_cli("reproduce", "--out", str(tmp_path / "r"), *args)
        assert r.returncode == 2 and "error:" in r.stderr and msg in r.stderr, r.stderr
        assert "Traceback" not in r.stderr


def test_jobs_cross_processes():
    import pickle

    job = TrialJob("naive", _cfg().model_dump_json(), "rect", 1)
    assert pickle.loads(pickle.dumps(job)) == job


def test_summary_schema_is_checked():
    from binpick.experiments.reproduce import check_summary

    good = {"parts": {"rect": {
        "regime": {"naive_success_rate": 0.5, "contact_rate": 0.4, "contact_share_of_successes": 0.3},
        "training": {"trials": 10, "successes": 5},
        "accuracy_curve": [{"n": 10, "accuracy": 0.7}], "saturation_n": 10,
        "picking": {"tp": 1, "fp": 0, "fn": 0, "tn": 1, "precision": 1.0, "recall": 1.0, "f_value": 1.0,
                    "predicted_success_initially_failure": 0, "contacts_tp": 0, "contacts_fp": 0},
        "views_curve": [{"views": 1, "t_err_mm": 0.4, "detected": 8.0, "n_b": 1.0, "precision": 1.0}],
        "ablations": {"naive": {"success_rate": 0.5, "precision": 0.5, "recall": 1.0}}}},
        "pose_timing": {"workers": [1, 2], "objects": [1], "seconds": [[0.1, 0.2]], "cores": 2},
        "backend": "local", "seed": 0, "quick": True, "wall_seconds": 1.0}
    check_summary(good)
    bad = json.loads(json.dumps(good))
    del bad["parts"]["rect"]["picking"]["tn"]
    with pytest.raises(DataError, match=r"summary.parts.rect.picking: missing key 'tn'"):
        check_summary(bad)
    bad = json.loads(json.dumps(good))
    bad["pose_timing"]["seconds"] = [["slow"]]
    with pytest.raises(DataError, match=r"seconds\[0\]\[0\]"):
        check_summary(bad)
    bad = json.loads(json.dumps(good))
    bad["quick"] = "yes"
    with pytest.raises(DataError, match="quick"):
        check_summary(bad)


@pytest.mark.slow
def test_tiny_reproduce_writes_summary_report_and_figures(tmp_path):
    """The whole runner on a tiny config: 3-part bins, 5 trees, 2 predicted successes per part."""
    from binpick.experiments.reproduce import check_summary, reproduce

    sizes = Sizes(train_trials=10, test_trials=2, curve_sizes=(5, 10), curve_draws=2, picks=2,
                  max_pick_trials=4, ablation_bins=1, ablations=("oracle", "cross_other"),
                  timing_objects=(1,), timing_workers=(1,), timing_scenes=1, timing_repeats=1,
                  first_view_bins=1, online_bins=1)
    cfg = replace(_cfg(), **{"discriminator.n_estimators": 5, "scene.count": 9})  # both outcomes
    opts = RunOptions(out=tmp_path, workers=1)
    s = reproduce(cfg, opts, sizes)
    check_summary(json.loads((tmp_path / "summary.json").read_text()))
    assert set(s["parts"]) == {"rect", "cyl"}
    for r in s["parts"].values():
        k = r["picking"]
        assert k["tp"] + k["fp"] >= 2  # ran until 2 predicted successes (or the bin cap)
        assert set(r["ablations"]) == {"full", "oracle", "cross_other"}
        assert [v["views"] for v in r["views_curve"]] == [1, 2, 3]
        assert set(r["accuracy_curves"]) == {"rf", "gbdt", "svm"}  # the other learners beside the forest
        assert [c["n"] for c in r["accuracy_curves"]["svm"]] == [5, 10]
        assert r["accuracy_curves"]["rf"][-1]["accuracy"] == r["accuracy_curve"][-1]["accuracy"]
    assert s["parts"]["rect"]["ablations"]["cross_other"]["trained_on"] == ["cyl"]
    # the first-view study: every reachable first view; from one that sees nothing (70 deg, the bin
    # walls hide the floor) a single view picks nothing and the next planned view rescues the pick
    fv = s["parts"]["rect"]["first_views"]
    assert [v["view"] for v in fv] == list(range(len(fv))) and len(fv) >= 2
    blind = [v for v in fv if v["one_view"]["predicted_success_first"] == 0]
    assert blind and all(v["one_view"]["success_rate"] == 0 for v in blind)
    assert any(v["iterative"]["rescued"] == 1 for v in blind)
    assert s["pose_timing"]["objects"] == [1] and s["pose_timing"]["workers"] == [1]
    for name, r in s["parts"].items():  # the online curve: one learning shift per part
        assert r["online_curve"]["attempts"] >= 1 and (tmp_path / "online" / name / "curve.png").is_file()
    report = (tmp_path / "report.md").read_text()
    assert "Online curve" in report and "online/rect/curve.png" in report
    assert "paper 40" in report and "0.80" in report  # the paper's numbers beside ours
    assert "success rate [95 % interval]" in report and "First-view study" in report
    assert {p.name for p in (tmp_path / "figures").glob("*.png")} == {
        "accuracy_curve.png", "views_curve.png", "ablations.png", "pose_timing.png"}
    seeds = json.loads((tmp_path / "seeds.json").read_text())["experiments"]
    assert seeds["pick/rect/oracle/n10"] == seeds["pick/rect/full/n10"][:1]  # ablations on the same bins
    with TrialStore(tmp_path, experiment="pick/rect/views_3/n10") as st:
        assert [r.extras["views"] for r in st.records()] == [3]  # exactly three merged views
    with TrialStore(tmp_path, experiment="pick/cyl/oracle/n10") as st:
        assert [r.extras["t_err_mm"] for r in st.records()] == [0.0]  # the oracle plans on the true poses
    # a rerun resumes: nothing new to run, the same numbers
    again = reproduce(cfg, opts, sizes)
    assert again["new_trials"] == 0
    assert again["parts"] == s["parts"]


def test_missing_ray_gives_a_clear_message(monkeypatch):
    import sys

    from binpick.errors import MissingExtraError

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now fails, as when it is not installed
    with pytest.raises(MissingExtraError, match=r"binpick\[ray\]"):
        check_backend("ray", 1, None)


def test_pile_regime_sets_the_deep_pile_and_keeps_one_view_against_three():
    from binpick.experiments.reproduce import PILE_REGIME, regime_config

    cfg = regime_config(_cfg(), "pile")
    assert (cfg.bin.preset, cfg.scene.layout, cfg.scene.count) == ("deep", "pile", 30) == tuple(
        PILE_REGIME.values())
    assert cfg.bin.inner_size[2] > 0.1  # the deep tote, not the tray
    assert regime_config(_cfg(), "paper") == _cfg()
    s = Sizes.of("pile", quick=True)
    assert s.ablations == ("single_view",) and s.first_view_bins == 0 and s.picks == Sizes.quick().picks
    assert Sizes.of("paper", quick=False) == Sizes.full()
    for bad in (lambda: regime_config(_cfg(), "deep"), lambda: Sizes.of("deep", True)):
        with pytest.raises(DataError, match="unknown regime"):
            bad()
