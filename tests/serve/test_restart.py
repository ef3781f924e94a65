"""State survives a SIGKILL at each step of the pick cycle: after a frame, after a plan was saved
(its reply lost), after an outcome. After each restart the cell continues as if nothing had
happened: the next plan equals the uninterrupted run's, the failed grasp included."""

from __future__ import annotations

import httpx
import numpy as np
import pytest
from serve_helpers import auth, free_port, start_server, token_file, upload

from binpick.config import Config, replace
from binpick.sim.world import SimWorld

MISS = {"success": False, "valid": True, "reason": "test: the controller reports a miss"}


@pytest.fixture(scope="module")
def frames():
    """Two views of one seeded bin: the first-trial pose, and straight down from farther (after a
    pick perception trusts only what a frame sees again: a view that misses the parts gives no
    grasp and asks for another capture)."""
    from binpick.picking.picker import shared_view_planner

    cfg = replace(Config(), seed=5, **{"scene.count": 3})
    views = shared_view_planner(cfg)
    with SimWorld.build(cfg, "rect") as world:
        return [world.sensor.capture(world.robot.move_sensor(T))
                for T in (views.first_view().T_world_cam, views.candidates.T_reached[1])]


class Server:
    """``binpick serve`` on one state folder, killed (SIGKILL) and started again at will."""

    def __init__(self, tmp_path, servers, *extra: str) -> None:
        self.state, self.tf = tmp_path / "state", token_file(tmp_path)
        self.servers, self.extra = servers, extra
        self.c: httpx.Client | None = None
        self.start()

    def start(self) -> httpx.Client:
        port = free_port()
        self.proc = start_server(self.state, port, "--token-file", str(self.tf), *self.extra)
        self.servers.append(self.proc)
        assert self.proc.poll() is None, self.proc.communicate()
        self.c = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=120, headers=auth())
        return self.c

    def kill_and_restart(self) -> httpx.Client:
        self.proc.kill()  # SIGKILL: no shutdown code runs
        self.proc.wait()
        assert self.c is not None
        self.c.close()
        return self.start()


def _same_plan(doc: dict, ref: dict) -> None:
    for k in ("detected", "reused", "funnel", "action", "views_used", "views_left"):
        assert doc[k] == ref[k], k
    np.testing.assert_allclose(doc["grasp"]["T_world_tcp"], ref["grasp"]["T_world_tcp"], atol=1e-9)


def test_sigkill_at_each_step_of_the_pick_cycle(tmp_path, servers, frames):
    srv = Server(tmp_path, servers)
    c = srv.c
    assert c is not None
    # reference, no kill: frame 1, plan (execute), a miss reported, frame 2, plan
    cid = c.post("/cells", json={"policy": "naive"}).json()["id"]
    assert c.post(f"/cells/{cid}/frames", files=upload(frames[0])).status_code == 200
    ref1 = c.post(f"/cells/{cid}/plan").json()
    assert ref1["action"] == "execute"
    assert c.post(f"/cells/{cid}/outcome", json=MISS).status_code == 200
    assert c.get(f"/cells/{cid}").json()["failed_grasps"] == 1
    assert c.post(f"/cells/{cid}/frames", files=upload(frames[1])).status_code == 200
    ref2 = c.post(f"/cells/{cid}/plan").json()
    assert c.delete(f"/cells/{cid}").status_code == 200

    # the same cycle, SIGKILLed after every step
    cid = c.post("/cells", json={"policy": "naive"}).json()["id"]
    assert c.post(f"/cells/{cid}/frames", files=upload(frames[0])).status_code == 200
    c = srv.kill_and_restart()  # after the frame
    assert c.get("/health").json()["cells"] == 1
    assert c.get(f"/cells/{cid}").json()["pending_frames"] == 1
    first = c.post(f"/cells/{cid}/plan", headers={"Idempotency-Key": "plan-1"})
    assert first.status_code == 200
    c = srv.kill_and_restart()  # after the plan was saved: its reply is taken as lost
    again = c.post(f"/cells/{cid}/plan", headers={"Idempotency-Key": "plan-1"})  # the retried request
    assert again.status_code == 200 and again.json() == first.json()
    fresh = c.post(f"/cells/{cid}/plan").json()  # a new request: the same grasp, never a 409
    assert fresh["repeated"] is True
    _same_plan(fresh, ref1)
    _same_plan(first.json(), ref1)
    r = c.post(f"/cells/{cid}/outcome", json=MISS, headers={"Idempotency-Key": "out-1"})
    assert r.status_code == 200
    c = srv.kill_and_restart()  # after the outcome
    assert c.post(f"/cells/{cid}/outcome", json=MISS, headers={"Idempotency-Key": "out-1"}).json() == r.json()
    cell = c.get(f"/cells/{cid}").json()
    assert cell["failed_grasps"] == 1 and cell["phase"] == "capture" and cell["picks"] == 1
    assert len(cell["history"]) == 1 and cell["history"][0]["outcome"]["success"] is False
    assert c.post(f"/cells/{cid}/frames", files=upload(frames[1])).status_code == 200
    got2 = c.post(f"/cells/{cid}/plan").json()
    _same_plan(got2, ref2)
    assert got2["reused"] > 0  # the second plan built on the restored first one
    # a key used for another request is refused, not answered with the other answer
    r = c.post(f"/cells/{cid}/plan", headers={"Idempotency-Key": "out-1"})
    assert r.status_code == 422 and "Idempotency-Key" in r.json()["detail"]
    c.close()
