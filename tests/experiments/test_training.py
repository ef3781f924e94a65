"""A training set that cannot teach (one outcome nearly absent) is refused, extended or flagged."""

from __future__ import annotations

import json

import numpy as np
import pytest

from binpick.config import Config, config_hash, replace
from binpick.experiments.store import TrialRecord, TrialStore
from binpick.experiments.training import (
    DegenerateTrainingSetError,
    teachability,
    train_from_runs,
)
from binpick.grasping.swept import FeatureParams

CFG = replace(Config(), **{"discriminator.n_estimators": 10})
FP = FeatureParams.from_config(CFG.grasping, CFG.hand).as_dict()


def _fill(run, outcomes, first=0):
    """Trials ``first, first + 1, ...`` of ``outcomes`` (1 = success) into ``run``; a success's
    feature is an empty swept volume, a failure's a crowded one."""
    rng = np.random.default_rng(first)
    with TrialStore(run) as st:
        st.bind("rect", config_hash(CFG), FP)
        for k, ok in enumerate(outcomes):
            f = rng.poisson(1.0, 25).astype(float) + (0 if ok else 6)
            st.add(TrialRecord(first + k, "rect", bool(ok), True, tuple(f), 0, 0.5, None, (), False, {}, "h",
                               ""))


def test_teachability_needs_the_rarer_outcome_at_max_5_and_15_percent():
    assert not teachability([1] * 2 + [0] * 38).ok  # the 29-part piles' naive trials
    assert teachability([1] * 2 + [0] * 38).needed == 6
    assert teachability([1] * 6 + [0] * 34).ok
    assert not teachability([1] * 4 + [0] * 6).ok  # fewer than 5
    assert teachability([0] * 5 + [1] * 5).ok
    assert not teachability([1] * 22 + [0] * 128).ok and teachability([1] * 23 + [0] * 127).ok
    assert teachability([1] * 23 + [0] * 17).ok  # the paper's regime (57 % naive success)


def test_train_refuses_a_set_that_cannot_teach_unless_allowed(tmp_path):
    _fill(tmp_path / "run", [1, 1] + [0] * 38)
    with pytest.raises(DegenerateTrainingSetError, match=r"2 successes and 38 failures in 40 trials "
                       r"\(the rarer outcome needs >= 6.*binpick collect --trials N"):
        train_from_runs([tmp_path / "run"], tmp_path / "m.skops", CFG)
    assert not (tmp_path / "m.skops").exists()
    res = train_from_runs([tmp_path / "run"], tmp_path / "m.skops", CFG, allow_degenerate=True)
    assert not res["teachable"] and "degenerate training set" in res["warning"] and "0.95" in res["warning"]
    _fill(tmp_path / "ok", [1, 0] * 10)
    res = train_from_runs([tmp_path / "ok"], tmp_path / "m2.skops", CFG)
    assert res["teachable"] and "warning" not in res


def test_train_cli_refuses_then_warns_with_allow_degenerate(tmp_path, run_cli):
    _fill(tmp_path / "run", [1, 1] + [0] * 38)
    model = tmp_path / "m.skops"
    r = run_cli("train", str(tmp_path / "run"), "--out", str(model))
    assert r.returncode == 2 and "cannot teach" in r.stderr and "--allow-degenerate" in r.stderr
    assert "Traceback" not in r.stderr and not model.exists()
    r = run_cli("train", str(tmp_path / "run"), "--out", str(model), "--allow-degenerate", "--json")
    assert r.returncode == 0 and "warning: degenerate training set" in r.stderr and model.is_file()
    assert json.loads(r.stdout.strip().splitlines()[-1])["teachable"] is False


def _fake_collect(outcome):
    """A stand-in for collect: trial ``s`` of the run succeeds when ``outcome(s - seed, naive_target)``."""
    def collect(cfg, part, trials, seed, run, workers=1, on_trial=None):
        with TrialStore(run) as st:
            done = {s - seed for s in st.seeds()}
        for k in range(trials):
            if k not in done:
                _fill(run, [outcome(k, cfg.grasping.naive_target)], seed + k)
    return collect


def test_the_demo_turns_to_the_top_most_part_when_the_papers_rule_cannot_teach(monkeypatch, tmp_path):
    import binpick.experiments.collect as collect_mod
    from binpick.experiments.demo import demo_model

    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path))
    # the paper's rule: 2 successes in 40 (buried parts); the top-most part: every third
    monkeypatch.setattr(collect_mod, "collect", _fake_collect(
        lambda k, target: k % 3 == 0 if target == "top" else k in (3, 17)))
    model, info = demo_model(CFG, "rect", 40)
    assert model.is_file() and info["samples"] == 40 and info["successes"] == 14
    assert info["naive_target"] == "top" and info["paper_rule"]["successes"] == 2
    assert (model.parent / "run" / "trials.sqlite").is_file()  # the paper's trials are kept beside
    assert info["teachable"] and info["trials_collected"] == 40


def test_the_demo_collects_more_while_its_trials_cannot_teach(monkeypatch, tmp_path):
    import binpick.experiments.collect as collect_mod
    from binpick.experiments.demo import demo_model

    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path))
    top = replace(CFG, **{"grasping.naive_target": "top"})
    # 2 successes in the first 40, then every other trial succeeds: teachable after 80
    monkeypatch.setattr(collect_mod, "collect",
                        _fake_collect(lambda k, t: k in (3, 17) or (k >= 40 and k % 2)))
    model, info = demo_model(top, "rect", 40)
    assert model.is_file() and info["samples"] == 80 and info["successes"] == 22
    assert info["trials_asked"] == 40 and info["trials_collected"] == 80 and info["teachable"]
    assert "paper_rule" not in info


def test_the_demo_refuses_a_set_still_degenerate_after_3x(monkeypatch, tmp_path):
    import binpick.experiments.collect as collect_mod
    from binpick.experiments.demo import demo_model

    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path))
    monkeypatch.setattr(collect_mod, "collect", _fake_collect(lambda k, t: k % 20 == 3))  # 1 in 20 succeeds
    with pytest.raises(DegenerateTrainingSetError, match=r"the demo's 120 naive trials \(9 x rect, flat, "
                       r"naive_target top\) cannot teach a discriminator: 6 successes and 114 failures in "
                       r"120 trials.*the paper's naive rule saw 2 successes and 38 failures in 40 trials"):
        demo_model(CFG, "rect", 40)


def test_the_demo_forest_is_keyed_by_scene_and_code(monkeypatch, tmp_path):
    import binpick.experiments.demo as demo

    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path))
    a = demo.demo_model_dir(CFG, "rect", 40)
    assert "flat9-bin300x240x60" in a.name
    assert demo.demo_model_dir(replace(CFG, **{"scene.layout": "pile", "scene.count": 29}), "rect", 40).name \
        .count("pile29") == 1
    monkeypatch.setattr(demo, "code_key", lambda: "othercode")
    assert demo.demo_model_dir(CFG, "rect", 40) != a  # a forest of trials run by other code is not reused
