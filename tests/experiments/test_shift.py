"""binpick shift: the summary's keys and targets, the resume that drops a cut bin, and the CLI on
one tiny bin (physics decides the picks)."""

from __future__ import annotations

import json

from binpick.config import Config, replace
from binpick.experiments.shift import WINDOW, _resume, shift_summary, windows
from binpick.experiments.store import TrialRecord, TrialStore
from binpick.learning import EXPERIMENT


def _pick(policy, b, k, ok, **kw):
    return {"policy": policy, "bin": b, "pick": k, "outcome": "success" if ok else "failure",
            "attempted": True, "success": ok, "plan_s": 0.1, "S": 0.9, **kw}


def _done(policy, b, parts=3, left=0):
    return {"policy": policy, "bin": b, "done": True, "parts": parts, "left": left, "stop": "bin cleared"}


def test_the_summary_has_the_issue_keys_and_targets():
    lines = [_pick("online", 0, k, k != 2, mode="naive", model_version=0) for k in range(1, 31)]
    lines += [_pick("online", 1, k, True, mode="learned", model_version=3, S_mean=0.95) for k in range(1, 61)]
    lines += [_done("online", 0, 30), _done("online", 1, 60)]
    lines += [_pick("offline-40", 0, k, k % 10 != 0) for k in range(1, 91)] + [_done("offline-40", 0, 90, 9)]
    lines += [_pick("offline-150", 0, k, k % 20 != 0) for k in range(1, 91)] + [_done("offline-150", 0, 90)]
    training = {"offline-40": {"trials": 40, "successes": 20, "failures": 20, "cv_accuracy": 0.8},
                "offline-150": {"trials": 150, "successes": 80, "failures": 70, "cv_accuracy": 0.9}}
    learner = {"refits": 2, "refits_failed": 1, "model_version": 3, "mode": "learned", "versions": []}
    s = shift_summary(Config(), "rect", 2, lines, training, learner, [(0.1, True), (0.2, False)], 1.0)
    for key in ("picks", "attempts", "success_rate", "success_first_50", "success_last_50", "refits",
                "model_versions", "brier_last_50"):
        assert key in s
    assert s["picks"] == s["attempts"] == 90 and s["failures"] == 1 and s["success_first_50"] == 0.98
    assert s["success_last_50"] == 1.0 and s["model_versions"] == 2 and s["naive_picks"] == 30
    assert s["refits"] == 3  # the version numbers count the refits of every session
    assert s["brier_last_50"] == round(0.05**2, 4)
    assert s["windows"] == windows([1, 0] + [1] * 88) and len(s["windows"]) == -(-90 // WINDOW)
    assert s["offline"]["offline-40"]["failures_with_training"] == 9 + 20
    assert s["offline"]["offline-40"]["cleared_fraction"] == 0.9
    assert s["targets"] == {"last_50_vs_offline_150": True, "last_50_at_least_99_percent": True,
                            "fewer_failures_than_offline_40_with_training": True}
    assert s["plan_seconds_median_refitting"] == 0.1 and s["picks_planned_during_a_refit"] == 1


def test_resume_keeps_finished_bins_and_drops_the_cut_one(tmp_path):
    lines = [_pick("online", 0, 1, True), _done("online", 0), _pick("online", 1, 1, False),
             _pick("offline-40", 0, 1, True)]
    (tmp_path / "picks.jsonl").write_text("".join(json.dumps(ln) + "\n" for ln in lines) + '{"cut by a ki')
    with TrialStore(tmp_path / "store", experiment=EXPERIMENT) as st:
        for b in (0, 1):
            st.append(TrialRecord(0, "rect", True, feature=(0.0,) * 25, extras={"bin": b, "pick": 1}))
    kept, done = _resume(tmp_path, ["online", "offline-40"])
    assert kept == lines[:2] and done == {"online": {0}, "offline-40": set()}
    assert [json.loads(x) for x in (tmp_path / "picks.jsonl").read_text().splitlines()] == lines[:2]
    with TrialStore(tmp_path / "store", experiment=EXPERIMENT) as st:
        assert [r.extras["bin"] for r in st.records()] == [0]


def test_shift_cli_clears_a_bin_learns_and_resumes(tmp_path, run_cli):
    toml = tmp_path / "c.toml"
    toml.write_text("[scene]\ncount = 2\n[learning]\nrefit_every = 1\n[discriminator]\nn_estimators = 10\n")
    out = tmp_path / "shift"
    args = ("shift", "--bins", "1", "--initial-trials", "1", "--offline", "none", "--out", str(out), "-c",
            str(toml), "--json")
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["initial_trials"] == 1 and s["bins"] == 1 and s["attempts"] >= 1 and s["offline"] == {}
    assert (out / "curve.png").stat().st_size > 0
    assert json.loads((out / "summary.json").read_text())["picks"] == s["picks"]
    lines = [json.loads(x) for x in (out / "picks.jsonl").read_text().splitlines()]
    assert lines[-1]["done"] and len(lines) == s["picks"] + 1 and lines[0]["mode"] == "naive"
    with TrialStore(out / "store", experiment=EXPERIMENT) as st:
        first = st.records()[0].extras
        assert len(st) == s["attempts"] and (first["bin"], first["pick"], first["mode"]) == (0, 1, "naive")
    again = run_cli(*args)  # the bin is done: nothing runs again, the summary is the same
    assert again.returncode == 0, again.stderr
    s2 = json.loads(again.stdout.strip().splitlines()[-1])
    assert s2["picks"] == s["picks"] and len((out / "picks.jsonl").read_text().splitlines()) == len(lines)
    bad = run_cli("shift", "--bins", "0", "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and "--bins" in bad.stderr
    bad = run_cli("shift", "--offline", "forty", "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and "--offline" in bad.stderr


def test_config_has_a_validated_learning_section():
    import pytest

    from binpick.errors import ConfigError

    assert replace(Config(), **{"learning.refit_every": 5}).learning.refit_every == 5
    with pytest.raises(ConfigError, match="refit_every"):
        replace(Config(), **{"learning.refit_every": 0})
    with pytest.raises(ConfigError, match="exploration"):
        replace(Config(), **{"learning.exploration": "epsilon"})


def test_shift_cli_learns_on_a_user_mesh_and_keeps_its_store_to_that_mesh(tmp_path, run_cli):
    """binpick shift --part my.stl: the mesh's picks are recorded and refitted on, under its name, in
    a store bound to its geometry; a rerun into the same folder with another mesh of the same file
    name (an edited part) is refused before anything of the run is rewritten."""
    from binpick.parts import get_part
    from binpick.shapes import example_mesh

    mesh, edited = tmp_path / "tee.stl", tmp_path / "edited" / "tee.stl"
    example_mesh("tee").export(mesh)
    edited.parent.mkdir()
    example_mesh("hexprism").export(edited)
    toml = tmp_path / "c.toml"
    # seed 0, 3 tees: the naive picks fail four times (fingers stall on the flange) and then succeed
    toml.write_text("[scene]\ncount = 3\n[learning]\nrefit_every = 1\n[discriminator]\nn_estimators = 10\n")
    out = tmp_path / "shift"
    args = ("--bins", "1", "--initial-trials", "1", "--offline", "none", "--out", str(out), "-c", str(toml),
            "--json")
    r = run_cli("shift", "--part", str(mesh), *args)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["part"] == "tee" and s["attempts"] >= 1 and s["bins"] == 1
    assert json.loads((out / "summary.json").read_text())["part"] == "tee"
    with TrialStore(out / "store", experiment=EXPERIMENT) as st:
        assert len(st) == s["attempts"] and {rec.part for rec in st.records()} == {"tee"}
        assert st.get_meta(f"{EXPERIMENT}:mesh") == get_part(mesh).fingerprint
    assert s["successes"] >= 1 and s["failures"] >= 1  # both outcomes: the rows were refitted on
    assert s["refits"] >= 1 and s["versions"][0]["samples"] >= 2
    assert (out / "store" / "models" / f"{EXPERIMENT}-v1.skops").is_file()
    before = {p: (out / p).read_text() for p in ("picks.jsonl", "config.toml", "summary.json")}
    bad = run_cli("shift", "--part", str(edited), *args)
    assert bad.returncode == 2 and "another part named 'tee'" in bad.stderr, bad.stderr
    assert {p: (out / p).read_text() for p in before} == before
