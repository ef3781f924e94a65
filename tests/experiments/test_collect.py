"""binpick collect: physics-judged naive trials, committed per trial, resumable, worker-independent."""

import json
import sqlite3

import pytest

from binpick.config import Config, replace
from binpick.errors import BinPickError
from binpick.experiments.collect import collect, run_trial
from binpick.experiments.store import TrialStore


def _cfg() -> Config:
    # a reduced scene keeps the test fast; the pipeline is the full one
    return replace(Config(), **{"scene.count": 4})


def _rows(run):
    con = sqlite3.connect(run / "trials.sqlite")
    rows = con.execute("SELECT seed, success, valid, feature, n_b, stability, touched, reason "
                       "FROM trials ORDER BY seed").fetchall()
    con.close()
    return rows


def test_trial_is_planned_from_perception_and_judged_by_physics():
    rec = run_trial(_cfg(), "rect", 11)
    assert rec.valid
    assert rec.feature is not None and len(rec.feature) == 25
    assert rec.extras["detected"] >= 1
    assert {"scene", "capture", "perception", "planning", "execution"} <= set(rec.timings)
    assert rec.extras["sim_time"] > 1.0  # the hand really moved in MuJoCo
    assert rec.reason  # physics says why


def test_same_rows_whatever_the_workers_and_resume(tmp_path):
    cfg = _cfg()
    a, b = tmp_path / "a", tmp_path / "b"
    collect(cfg, "cyl", 3, 5, a, workers=1)
    collect(cfg, "cyl", 3, 5, b, workers=2)
    assert _rows(a) == _rows(b)
    assert (a / "config.toml").is_file() and (a / "figures").is_dir()
    assert json.loads((a / "summary.json").read_text())["trials"] == 3
    # resuming with more trials only runs the new seeds
    s = collect(cfg, "cyl", 4, 5, a, workers=1)
    assert s.new == 1 and s.trials == 4
    assert _rows(a)[:3] == _rows(b)


def test_a_seed_whose_pile_spills_is_an_invalid_trial_and_the_run_goes_on(tmp_path, monkeypatch):
    """A pile at a bin's capacity can throw a part out while it settles (29 rects in the tray, one
    training seed of the piles benchmark): that seed is stored as an invalid trial saying so, the
    other seeds run; a scene error of the config itself still stops the run."""
    from binpick.errors import SceneError, SceneSeedError
    from binpick.sim.world import SimWorld

    build = SimWorld.build.__func__

    def spill_seed_1(cls, cfg, part, seed=None, *a, **kw):
        if seed == 1:
            raise SceneSeedError("1 of 4 parts left the bin while the scene settled")
        return build(cls, cfg, part, seed, *a, **kw)

    monkeypatch.setattr(SimWorld, "build", classmethod(spill_seed_1))
    s = collect(_cfg(), "rect", 2, 0, tmp_path, workers=1)
    rows = _rows(tmp_path)
    assert s.trials == 2 and [r[0] for r in rows] == [0, 1]
    assert rows[1][2] == 0 and rows[1][7].startswith("scene: 1 of 4 parts left the bin")
    assert rows[0][7] and not rows[0][7].startswith("scene:")

    def bad_config(cls, *a, **kw):
        raise SceneError("30 parts do not fit the bin as a pile")

    monkeypatch.setattr(SimWorld, "build", classmethod(bad_config))
    with pytest.raises(SceneError, match="do not fit"):
        run_trial(_cfg(), "rect", 5)


def test_interrupted_run_keeps_committed_rows(tmp_path):
    cfg = _cfg()

    def stop(rec, done, total):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect(cfg, "rect", 3, 0, tmp_path, workers=1, on_trial=stop)
    with TrialStore(tmp_path, create=False) as st:
        assert len(st) == 1
    s = collect(cfg, "rect", 3, 0, tmp_path, workers=1)
    assert s.new == 2 and s.trials == 3


def test_store_refuses_another_part(tmp_path):
    cfg = _cfg()
    collect(cfg, "rect", 1, 0, tmp_path)
    with pytest.raises(BinPickError, match="part"):
        collect(cfg, "cyl", 1, 0, tmp_path)


def test_cli_collect_and_its_bad_inputs(run_cli, tmp_path):
    cfgp = tmp_path / "c.toml"
    cfgp.write_text("[scene]\ncount = 4\n")
    run = tmp_path / "run"
    r = run_cli("collect", "--part", "cyl", "--trials", "2", "--out", str(run), "--config", str(cfgp),
                "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["trials"] == 2 and res["valid"] <= 2
    r = run_cli("collect", "--part", "nope", "--trials", "2", "--out", str(run))
    assert r.returncode == 2 and "Traceback" not in r.stderr and "unknown part" in r.stderr
    r = run_cli("collect", "--trials", "0", "--out", str(tmp_path / "z"))
    assert r.returncode == 2 and "Traceback" not in r.stderr



def test_ctrl_c_keeps_rows_and_says_so(start_cli, tmp_path):
    """A real SIGINT to 'binpick collect' on a process pool: exit 130, a message, no traceback,
    every finished trial committed, and the rerun resumes."""
    import signal
    import time

    cfgp = tmp_path / "c.toml"
    cfgp.write_text("[scene]\ncount = 4\n")
    run = tmp_path / "run"
    proc = start_cli("collect", "--part", "rect", "--trials", "200", "--workers", "2", "--out", str(run),
                     "--config", str(cfgp))
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        time.sleep(0.5)
        if (run / "trials.sqlite").is_file():
            with TrialStore(run, create=False) as st:
                if len(st) >= 2:
                    break
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    with TrialStore(run, create=False) as st:
        kept = len(st)
    assert 2 <= kept < 200
    s = collect(_cfg(), "rect", kept + 1, 0, run, workers=1)
    assert s.new == 1 and s.trials == kept + 1
