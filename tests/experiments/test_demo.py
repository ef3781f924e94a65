"""The demo's own discriminator: trained once on naive trials in other seeded bins, then cached."""

import json

import binpick.experiments.collect as collect_mod
from binpick.config import Config, replace
from binpick.experiments.demo import TRAIN_SEED, demo_model


def test_demo_model_is_trained_once_then_cached(monkeypatch, tmp_path):
    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path))
    cfg = replace(Config(), **{"scene.count": 4})
    model, info = demo_model(cfg, "rect", 16)
    assert model.is_file() and 0 < info["successes"] < info["samples"] <= 16
    run = model.parent / "run"
    rows = json.loads((run / "summary.json").read_text())
    assert rows["trials"] == 16
    # later demos load it: no trial is run again
    def no_collect(*a, **k):
        raise AssertionError("collected again")

    monkeypatch.setattr(collect_mod, "collect", no_collect)
    again, info2 = demo_model(cfg, "rect", 16)
    assert again == model and info2 == info
    assert TRAIN_SEED >= 1000  # training bins are not the demo's bins


def test_cli_demo_with_its_own_discriminator(run_cli, monkeypatch, tmp_path):
    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path / "cache"))
    cfg = tmp_path / "c.toml"
    cfg.write_text("[scene]\ncount = 4\nlayout = \"tight\"\n")
    r = run_cli("demo", "--runs", str(tmp_path), "--config", str(cfg), "--picks", "6", "--train-trials", "16",
                "--workers", "1", "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["policy"] == "learned" and "random forest on" in s["policy_note"]
    assert s["layout"] == "tight" and s["parts"] == 4  # the configured layout is the one that ran
    for key in ("picked", "attempts", "cleared_fraction", "success_rate", "views_per_pick_mean",
                "predicted_failure_rescued", "plan_seconds_median"):
        assert key in s
    assert 1.0 <= s["views_per_pick_mean"] <= 3.0 and 0 < s["plan_seconds_median"] < 5
    run = tmp_path / s["out"].split("/")[-1]
    picks = json.loads((run / "picks.json").read_text())
    assert picks and all(p["S_last"] is not None for p in picks)  # the forest scored every pick
    assert all(1 <= len(p["record"]["views"]) <= 3 for p in picks)
    assert "random forest" in (run / "report.md").read_text()
    assert 'layout = "tight"' in (run / "config.toml").read_text()
    for fig in ("sensor_poses.png", "grid_per_pick.png", "pick-01_swept.png", "segments.png"):
        assert (run / "figures" / fig).is_file(), fig
    assert (run / "scene" / "depth.png").is_file()


def test_demo_model_cache_is_keyed_by_the_grasp_database_format(monkeypatch, tmp_path):
    import binpick.grasping.database as dbmod
    from binpick.experiments.demo import demo_model_dir

    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path))
    cfg = Config()
    a = demo_model_dir(cfg, "rect", 40)
    monkeypatch.setattr(dbmod, "DB_FORMAT", dbmod.DB_FORMAT + 1)
    assert demo_model_dir(cfg, "rect", 40) != a  # a forest trained on another database is not reused
    monkeypatch.setattr(dbmod, "DB_FORMAT", dbmod.DB_FORMAT - 1)
    assert demo_model_dir(cfg, "rect", 40) == a


def test_a_stop_on_no_feasible_grasp_says_where_the_candidates_went():
    from types import SimpleNamespace

    from binpick.experiments.demo import _row

    counts = {"candidates": 172, "pruned": 150, "checked": 22, "feasible": 0}
    view = SimpleNamespace(S=None, detected=1, reused=1, n_b=None)
    rec = SimpleNamespace(views=[view], outcome=None, stop="no feasible grasp",
                          rounds=[SimpleNamespace(plan=SimpleNamespace(counts=counts))],
                          predicted_success=False, rescued=False, plan_s=[0.05])
    row = _row(9, rec, (), 0.1)
    assert row.outcome == "none"
    assert row.reason.startswith("no feasible grasp (of 172 candidates, 150 would take the hand into")
    assert "22 out of the arm's collision-free reach" in row.reason


def test_pick_limit_follows_the_bin_size():
    from binpick.experiments.demo import default_picks

    assert default_picks(9) == 15 and default_picks(30) == 50 and default_picks(1) == 2


def test_cli_demo_runs_the_example_deep_pile(run_cli, monkeypatch, tmp_path):
    from pathlib import Path

    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path / "cache"))
    example = Path(__file__).resolve().parents[2] / "configs" / "deep-pile.toml"
    r = run_cli("demo", "--runs", str(tmp_path), "--config", str(example), "--picks", "1",
                "--train-trials", "0", "--seed", "900", "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["parts"] == 30 and s["layout"] == "pile" and s["attempts"] <= 1
    run = tmp_path / s["out"].split("/")[-1]
    assert 'preset = "deep"' in (run / "config.toml").read_text()
    scene = json.loads((run / "scene" / "scene.json").read_text())
    assert scene["bin"]["inner_size"] == [0.30, 0.24, 0.15]  # the world was built with the deep bin


MIXED_TOML = """[scene]
layout = "flat"
parts = [{ part = "rect", count = 2 }, { part = "cyl", count = 2 }]
"""


def test_cli_demo_clears_a_small_mixed_bin_and_records_each_picks_kind(run_cli, tmp_path):
    cfg = tmp_path / "mixed.toml"
    cfg.write_text(MIXED_TOML)
    out = tmp_path / "run"
    r = run_cli("demo", "--config", str(cfg), "--seed", "3", "--train-trials", "0", "--views", "1",
                "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    assert "clearing 2 x rect + 2 x cyl" in r.stdout
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["parts"] == 4 and s["left_in_bin"] == 0 and s["stopped"] == "bin cleared"
    assert s["part"] == "2 x rect + 2 x cyl" and s["parts_by_kind"] == {"rect": 2, "cyl": 2}
    assert s["picked_by_kind"] == {"rect": 2, "cyl": 2}
    ident = s["identification"]
    assert ident["wrong"] == 0 and ident["right"] == s["attempts"] and ident["accuracy"] == 1.0
    picks = json.loads((out / "picks.json").read_text())
    executed = [p for p in picks if p["record"]["executed"] is not None]
    assert executed and all(p["part"] == p["record"]["executed"]["part"] == p["true_part"] for p in executed)
    assert {p["part"] for p in executed} == {"rect", "cyl"}
    scene = json.loads((out / "scene" / "scene.json").read_text())
    assert sorted(p["part"] for p in scene["parts"]) == ["cyl", "cyl", "rect", "rect"]
    assert "part (identified / true)" in (out / "report.md").read_text()


def test_cli_a_mixed_bin_refuses_one_part_or_one_model(run_cli, tmp_path):
    cfg = tmp_path / "mixed.toml"
    cfg.write_text(MIXED_TOML)
    r = run_cli("demo", "--config", str(cfg), "--part", "rect", "--train-trials", "0")
    assert r.returncode == 2 and "error: --part rect and the config's scene.parts" in r.stderr
    fake = tmp_path / "m.skops"
    fake.write_bytes(b"x")
    r = run_cli("demo", "--config", str(cfg), "--model", str(fake))
    assert r.returncode == 2 and "one per kind" in r.stderr
    r = run_cli("collect", "--config", str(cfg), "--trials", "1", "--out", str(tmp_path / "c"))
    assert r.returncode == 2 and "binpick collect works on one kind of part" in r.stderr
    r = run_cli("perceive", "--config", str(cfg), "--seed", "3", "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["parts"] == 4 and res["identification"]["wrong"] == 0 and res["identification"]["right"] >= 3
