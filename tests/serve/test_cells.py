"""Cells and their files: names, idle expiry, lazy restore, owner-only files, a start under another
config or model refused naming the cell, paged history."""

from __future__ import annotations

import json
import stat
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from serve_helpers import TOKEN, auth, free_port, token_file

from binpick.config import Config, replace
from binpick.serve.app import ServeSettings, StaleCellError, create_app


def _cell(c, **body) -> dict:
    r = c.post("/cells", json={"policy": "naive", **body}, headers=auth())
    assert r.status_code in (200, 201), r.text
    return r.json()


def test_a_name_returns_its_cell_with_a_new_token(make_client):
    c = make_client(max_cells=2)
    a = _cell(c, name="line-1")
    assert a["existing"] is False and a["cell"]["name"] == "line-1"
    for _ in range(3):  # a controller registering at every boot: the same cell, never the cap
        b = c.post("/cells", json={"policy": "naive", "name": "line-1"}, headers=auth())
        assert b.status_code == 200 and b.json()["id"] == a["id"] and b.json()["existing"] is True
    assert c.get(f"/cells/{a['id']}", headers=auth(a["token"])).status_code == 401  # the old token stops
    assert c.get(f"/cells/{a['id']}", headers=auth(b.json()["token"])).status_code == 200
    r = c.post("/cells", json={"policy": "naive", "name": "line-1", "part": "cyl"}, headers=auth())
    assert r.status_code == 409 and "DELETE it first" in r.json()["detail"]
    assert c.post("/cells", json={"name": "../x"}, headers=auth()).status_code == 422
    assert len(c.get("/cells", headers=auth()).json()["cells"]) == 1


def test_restore_is_lazy_files_are_private_and_idle_cells_expire(make_client, tmp_path):
    state = tmp_path / "state"
    c = make_client(state_dir=state, max_cells=2, idle_hours=1.0)
    a, b = _cell(c, name="a"), _cell(c)
    cells = state / "cells"
    for p in [cells, *cells.rglob("*")]:
        want = 0o700 if p.is_dir() else 0o600
        assert stat.S_IMODE(p.stat().st_mode) == want, p.name
    # an idle cell makes room at the cap
    c.app.state.service.cells[b["id"]].used = time.time() - 7200
    assert _cell(c)["existing"] is False
    ids = {x["id"] for x in c.get("/cells", headers=auth()).json()["cells"]}
    assert a["id"] in ids and b["id"] not in ids and not (cells / b["id"]).exists()
    # a restart reads the cells' files only: /health at once, the Picker built at the first request
    c2 = make_client(state_dir=state, max_cells=2, idle_hours=1.0)
    h = c2.get("/health").json()
    assert h["cells"] == 2 and h["loaded"] == 0
    listed = {x["id"]: x for x in c2.get("/cells", headers=auth()).json()["cells"]}
    assert listed[a["id"]]["loaded"] is False and listed[a["id"]]["name"] == "a"
    assert c2.get(f"/cells/{a['id']}", headers=auth()).json()["name"] == "a"
    assert c2.get("/health").json()["loaded"] == 1
    # a stored cell idle past the expiry is removed at the start
    meta = json.loads((cells / a["id"] / "cell.json").read_text())
    meta["used"] = time.time() - 7200
    (cells / a["id"] / "cell.json").write_text(json.dumps(meta))
    c3 = make_client(state_dir=state, max_cells=2, idle_hours=1.0)
    assert c3.get(f"/cells/{a['id']}", headers=auth()).status_code == 404 and not (cells / a["id"]).exists()


def _stored(tmp_path: Path) -> tuple[Path, str]:
    from fastapi.testclient import TestClient

    state = tmp_path / "state"
    with TestClient(create_app(ServeSettings(Config(), TOKEN, state))) as c:
        cid = _cell(c, name="line-2", config={"views.max_views": 2})["id"]
    return state, cid


def test_a_start_under_another_config_or_without_the_model_is_refused_naming_the_cell(tmp_path):
    state, cid = _stored(tmp_path)
    other = replace(Config(), **{"perception.grid_cell": 0.02})
    with pytest.raises(StaleCellError, match=rf"cell {cid} \('line-2'\).*perception.grid_cell: stored 0.01, "
                       "now 0.02"):
        create_app(ServeSettings(other, TOKEN, state))
    f = state / "cells" / cid / "cell.json"
    meta = json.loads(f.read_text())
    learned = {"policy": "learned", "model": {"file": "m.skops", "sha256": "ab" * 32}}
    f.write_text(json.dumps(meta | learned))
    with pytest.raises(StaleCellError, match=r"learned policy of --model m.skops .*start has no --model"):
        create_app(ServeSettings(Config(), TOKEN, state))
    assert f.is_file()  # refused, never dropped


def test_a_cell_made_before_a_config_key_existed_starts_while_the_key_keeps_its_default(tmp_path):
    """An upgrade that adds a config key (here bin.localise) keeps the stored cells: the key's
    default is the behaviour they were made with; a start that sets it otherwise is refused."""
    state, cid = _stored(tmp_path)
    f = state / "cells" / cid / "cell.json"
    meta = json.loads(f.read_text())
    for key in ("localise", "localise_max_shift", "localise_max_turn_deg"):
        del meta["config"]["bin"][key]  # as a binpick without it wrote the cell
    f.write_text(json.dumps(meta))
    from fastapi.testclient import TestClient

    with TestClient(create_app(ServeSettings(Config(), TOKEN, state))) as c:
        assert c.get(f"/cells/{cid}", headers=auth()).status_code == 200
    with pytest.raises(StaleCellError, match=r"bin.localise: stored '<absent>', now True"):
        create_app(ServeSettings(replace(Config(), **{"bin.localise": True}), TOKEN, state))


def test_the_cli_refuses_to_start_on_a_stale_cell_and_warns_about_plain_http(tmp_path, run_cli):
    state, cid = _stored(tmp_path)
    toml = tmp_path / "other.toml"
    toml.write_text("[perception]\ngrid_cell = 0.02\n")
    r = run_cli("serve", "--state-dir", str(state), "--token-file", str(token_file(tmp_path)), "--config",
                str(toml), "--host", "0.0.0.0", "--port", str(free_port()), timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert f"cell {cid}" in r.stderr and "perception.grid_cell" in r.stderr
    assert "warning: serving plain HTTP on 0.0.0.0" in r.stderr and "--ssl-certfile" in r.stderr


def test_history_is_paged(make_client):
    c = make_client()
    cid = _cell(c)["id"]
    cell = c.app.state.service.cells[cid]
    cell.history = [{"pick": k + 1} for k in range(45)]
    page = c.get(f"/cells/{cid}/history?offset=40&limit=10", headers=auth()).json()
    assert page["total"] == 45 and [h["pick"] for h in page["items"]] == [41, 42, 43, 44, 45]
    got = c.get(f"/cells/{cid}", headers=auth()).json()
    assert got["history_total"] == 45 and len(got["history"]) == 20 and got["history"][-1]["pick"] == 45
    assert c.get(f"/cells/{cid}/history?limit=0", headers=auth()).status_code == 422


def test_history_is_appended_and_what_a_kill_left_beyond_it_is_cut(make_client, tmp_path):
    state = tmp_path / "state"
    c = make_client(state_dir=state)
    cid = _cell(c)["id"]
    svc = c.app.state.service
    cell = svc.cells[cid]
    cell.history = [{"pick": k + 1, "outcome": {"success": k % 2 == 0, "valid": True}} for k in range(3)]
    svc.save(cell)
    f = state / "cells" / cid / "history.jsonl"
    assert len(f.read_text().splitlines()) == 3
    assert "history" not in json.loads(f.with_name("cell.json").read_text())  # not rewritten at each save
    with open(f, "a") as out:
        out.write('{"pick": 4, "outcome": nu')  # a kill in the middle of the next append
    c2 = make_client(state_dir=state)
    assert [h["pick"] for h in c2.get(f"/cells/{cid}/history", headers=auth()).json()["items"]] == [1, 2, 3]
    brief = c2.get("/cells", headers=auth()).json()["cells"][0]
    assert brief["successes"] == 2 and brief["failures"] == 1
    cell2 = c2.app.state.service.cells[cid]
    cell2.history.append({"pick": 4, "outcome": None})
    c2.app.state.service.save(cell2)
    assert [json.loads(line)["pick"] for line in f.read_text().splitlines()] == [1, 2, 3, 4]


def test_a_save_switches_cell_json_only_after_every_file_it_names_is_on_the_disk(make_client, tmp_path,
                                                                                 monkeypatch):
    """A save flushes its files in parallel while cell.json is written: the rename that switches
    cell.json still waits for each flush (made slow here, so a rename that did not wait shows),
    and the folder is flushed after it."""
    import os

    if not Path("/proc/self/fd").is_dir():
        pytest.skip("needs /proc to name a file descriptor's file")
    state = tmp_path / "state"
    c = make_client(state_dir=state)
    cid = _cell(c)["id"]
    svc = c.app.state.service
    cell = svc.cells[cid]
    events: list[tuple[str, ...]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        name = Path(os.readlink(f"/proc/self/fd/{fd}")).name
        if not name.startswith(".cell.json") and name != cid:
            time.sleep(0.05)  # a slow device: the arrays and the history
        real_fsync(fd)
        events.append(("fsync", name))

    def replace(src: Any, dst: Any) -> None:
        if Path(dst).name == "cell.json":  # what the new cell.json names
            meta = json.loads(Path(src).read_text())
            events.append(("names", f"picker-{meta['files']['picker']}.npz",
                           f"frames-{meta['files']['frames']}.npz", str(meta["history_file"]["lines"])))
        real_replace(src, dst)
        events.append(("replace", Path(src).name, Path(dst).name))

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    for k in range(3):
        cell.dirty = {"picker", "frames"} if k != 1 else {"picker"}
        cell.history.append({"pick": k + 1, "outcome": None})
        svc.save(cell)
    switches = [i for i, e in enumerate(events) if e[0] == "replace" and e[2] == "cell.json"]
    assert len(switches) == 3
    prev = 0
    for i in switches:
        _, picker, frames, _ = events[i - 1]
        before = events[prev:i]  # since the last switch
        assert ("fsync", picker) in before
        gen = frames.split("-")[1].split(".")[0]
        if ("replace", f".frames-{gen}.tmp.npz", frames) in events[:i]:
            j = events.index(("replace", f".frames-{gen}.tmp.npz", frames))
            assert ("fsync", f".frames-{gen}.tmp.npz") in events[:j]
        else:
            raise AssertionError(f"{frames} was never written")
        assert ("fsync", "history.jsonl") in before  # a pick appended at each save here
        assert events[i + 1] == ("fsync", cid)  # the rename itself on the disk
        prev = i + 1


class _Failing:
    """A discriminator stand-in predicting failure (S 0.2) for every candidate."""

    def success_probability(self, X):
        return np.full(len(X), 0.2)


@pytest.fixture(scope="module")
def bin_frame():
    """A ray-cast frame (no simulator) of four rect parts, from the first-trial pose."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "perception"))
    import raycast_scenes as rs

    from binpick.parts import get_part
    from binpick.picking.picker import shared_view_planner

    cfg = _push_cfg()
    part = get_part("rect")
    poses = rs.make_layout(part, np.random.default_rng(3), count=4)
    T = shared_view_planner(cfg).first_view().T_world_cam
    return rs.add_noise(rs.render(cfg, part, poses, T), np.random.default_rng(0))


def _push_cfg() -> Config:
    return replace(Config(), **{"scene.count": 4, "grasping.alpha": 0.0, "views.max_views": 1,
                                "views.max_pushes": 2})


def _failing(c, cid: str) -> None:
    """The cell's Picker with the learned policy and a discriminator predicting failure everywhere."""
    from binpick.grasping.policy import LearnedPolicy

    c.get(f"/cells/{cid}", headers=auth())  # a stored cell loads at its first request
    picker = c.app.state.service.cells[cid].picker
    naive = picker.policy
    picker.policy = LearnedPolicy(naive.db, naive.part, picker.cfg, naive.feasible, _Failing())


def _frame_and_plan(c, cid: str, frame) -> dict:
    from serve_helpers import upload

    assert c.post(f"/cells/{cid}/frames", files=upload(frame), headers=auth()).status_code == 200
    r = c.post(f"/cells/{cid}/plan", headers=auth())
    assert r.status_code == 200, r.text
    return r.json()


def test_a_predicted_failure_is_answered_with_a_push_then_executed_after_max_pushes(make_client, bin_frame):
    """views.on_failure 'push' (the default) is served: a predicted failure after the last view is
    answered with action 'push' and the push (world and base frame); the pile is forgotten and the
    pick goes on from its first view; the next push is another one; after views.max_pushes pushes
    the best predicted failure is executed, and the pick's history entry lists its pushes."""
    cfg = _push_cfg()
    assert cfg.views.on_failure == "push"
    c = make_client(cfg=cfg)
    created = _cell(c)
    cid, first = created["id"], created["cell"]["next_view"]
    _failing(c, cid)
    pushes = []
    for k in range(2):
        doc = _frame_and_plan(c, cid, bin_frame)
        assert doc["action"] == "push" and doc["pushes"] == k + 1 and doc["pushes_left"] == 1 - k
        push = doc["push"]
        assert push["trigger"] == "predicted failure" and push["mode"] in ("push", "drag")
        assert np.asarray(push["T_world_tcp"]).shape == (4, 4) and push["distance"] > 0
        assert abs(np.linalg.norm(push["direction"]) - 1) < 1e-6
        base = push["base"]
        assert {"tcp", "pre_grasp", "end", "direction", "joints"} <= set(base) and base["reachable"]
        moved = np.asarray(base["end"]["position"]) - np.asarray(base["tcp"]["position"])
        np.testing.assert_allclose(moved, push["distance"] * np.asarray(base["direction"]), atol=1e-6)
        assert doc["grasp"] is not None and not doc["grasp"]["predicted_success"]  # what it gave up on
        assert doc["next_view"]["index"] == first["index"]  # the pick's first view again
        got = c.get(f"/cells/{cid}", headers=auth()).json()
        assert got["phase"] == "capture" and got["picks"] == 0 and got["pick_pushes"] == k + 1
        assert got["hypotheses"] == []  # the pile moved: its memory is forgotten
        pushes.append(push)
    assert not np.allclose(pushes[0]["T_world_tcp"], pushes[1]["T_world_tcp"]) or \
        not np.allclose(pushes[0]["direction"], pushes[1]["direction"])  # not the same push again
    doc = _frame_and_plan(c, cid, bin_frame)
    assert doc["action"] == "execute" and doc["push"] is None and doc["pushes_left"] == 0
    r = c.post(f"/cells/{cid}/outcome", json={"success": False, "valid": True}, headers=auth())
    assert r.status_code == 200
    hist = c.get(f"/cells/{cid}/history", headers=auth()).json()["items"]
    assert len(hist) == 1 and hist[0]["action"] == "execute" and len(hist[0]["pushes"]) == 2
    assert hist[0]["pushes"][0]["T_world_tcp"] == pushes[0]["T_world_tcp"]
    doc = _frame_and_plan(c, cid, bin_frame)  # the next pick may push again
    assert doc["action"] == "push" and doc["pushes"] == 1


def test_a_restart_between_a_push_and_the_next_plan_keeps_the_push_count(make_client, bin_frame, tmp_path):
    state = tmp_path / "state"
    cfg = _push_cfg()
    c = make_client(cfg=cfg, state_dir=state)
    cid = _cell(c)["id"]
    _failing(c, cid)
    first = _frame_and_plan(c, cid, bin_frame)
    assert first["action"] == "push"
    c2 = make_client(cfg=cfg, state_dir=state)  # the service starts again on the same folder
    _failing(c2, cid)
    cell = c2.app.state.service.cells[cid]
    assert len(cell.picker.pushes_made) == 1 and len(cell.pick_pushes) == 1
    kept = cell.picker.pushes_made[0].T_world_tcp
    np.testing.assert_allclose(kept, first["push"]["T_world_tcp"], atol=1e-6)
    doc = _frame_and_plan(c2, cid, bin_frame)
    assert doc["action"] == "push" and doc["pushes"] == 2  # the second, not the first again
    assert not (np.allclose(doc["push"]["T_world_tcp"], first["push"]["T_world_tcp"])
                and np.allclose(doc["push"]["direction"], first["push"]["direction"]))
    assert _frame_and_plan(c2, cid, bin_frame)["action"] == "execute"  # max_pushes 2 reached


def test_a_cell_that_pushes_is_accepted(make_client):
    """views.on_failure 'push' (the default) makes a cell like any other (it was refused before
    binpick serve had a push action)."""
    c = make_client()
    r = c.post("/cells", json={"part": "rect", "policy": "naive", "config": {"views.on_failure": "push"}},
               headers=auth())
    assert r.status_code == 201, r.text
    assert r.json()["cell"]["phase"] == "capture"
