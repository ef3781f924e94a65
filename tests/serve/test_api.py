"""The service end to end on the simulated cell: a client clears a bin through HTTP alone and makes
the same picks as the in-process Picker on the same seed; the phases, caps and errors."""

from __future__ import annotations

import numpy as np
import pytest
from serve_helpers import TOKEN, auth, upload

from binpick.config import Config, replace
from binpick.parts import get_part
from binpick.picking import Picker
from binpick.sim.world import SimWorld
from binpick.types import GraspCommand

SEED = 4
MAX_PICKS = 5


def _cfg() -> Config:
    return replace(Config(), seed=SEED, **{"scene.count": 3, "views.max_views": 2})


def _in_process(cfg: Config) -> list[tuple[np.ndarray, bool, int]]:
    picks = []
    with SimWorld.build(cfg, "rect") as world, Picker.from_config(cfg, get_part("rect")) as picker:
        for _ in range(MAX_PICKS):
            if not world.truth.present():
                break
            rec = picker.pick_once(world.sensor, world.robot)
            if rec.executed is None:
                break
            picks.append((rec.executed.candidate.T_world_tcp, rec.success, len(rec.views)))
    return picks


def _over_http(client, cfg: Config) -> list[tuple[np.ndarray, bool, int]]:
    r = client.post("/cells", json={"part": "rect"}, headers=auth())
    assert r.status_code == 201, r.text
    cid, tok = r.json()["id"], r.json()["token"]
    h = auth(tok)  # the cell's own token from here on
    picks = []
    with SimWorld.build(cfg, "rect") as world:  # the controller's side: camera, arm, physics
        for _ in range(MAX_PICKS):
            if not world.truth.present():
                break
            world.robot.park()
            views = 0
            while True:
                pose = client.get(f"/cells/{cid}", headers=h).json()["next_view"]
                T = world.robot.move_sensor(np.asarray(pose["T_world_cam"]))
                assert T is not None
                r = client.post(f"/cells/{cid}/frames", files=upload(world.sensor.capture(T)), headers=h)
                assert r.status_code == 200, r.text
                doc = client.post(f"/cells/{cid}/plan", headers=h).json()
                views += 1
                if doc["action"] != "capture":
                    break
                assert doc["next_view"] is not None and doc["views_left"] > 0
            if doc["action"] != "execute":
                break
            g = doc["grasp"]
            out = world.robot.execute(GraspCommand(np.asarray(g["T_world_tcp"]), g["opening"],
                                                   g["approach_distance"]))
            r = client.post(f"/cells/{cid}/outcome", json={"success": out.success, "valid": out.valid,
                                                           "reason": out.reason}, headers=h)
            assert r.status_code == 200, r.text
            picks.append((np.asarray(g["T_world_tcp"]), out.valid and out.success, views))
    cell = client.get(f"/cells/{cid}", headers=h).json()
    assert cell["picks"] == len(picks) and len(cell["history"]) == len(picks)
    return picks


def test_http_client_clears_the_bin_like_the_in_process_picker(make_client):
    cfg = _cfg()
    ref = _in_process(cfg)
    assert len(ref) >= 2 and any(ok for _, ok, _ in ref)
    got = _over_http(make_client(cfg=cfg), cfg)
    assert len(got) == len(ref)
    for (Tg, okg, vg), (Tr, okr, vr) in zip(got, ref, strict=True):
        np.testing.assert_allclose(Tg, Tr, atol=1e-9)
        assert okg == okr and vg == vr


@pytest.fixture(scope="module")
def frame():
    with SimWorld.build(replace(Config(), seed=SEED, **{"scene.count": 3}), "rect") as world:
        return world.sensor.capture(_default_pose(world))


def _default_pose(world):
    from binpick.picking.picker import shared_view_planner

    return world.robot.move_sensor(shared_view_planner(world.cfg).first_view().T_world_cam)


def test_phases_caps_and_errors_are_json_4xx(make_client, frame):
    c = make_client(max_frames=2)
    cid = c.post("/cells", json={"part": "rect", "policy": "naive"}, headers=auth()).json()["id"]
    r = c.post(f"/cells/{cid}/plan", headers=auth())
    assert r.status_code == 409 and "no frame" in r.json()["detail"]
    r = c.post(f"/cells/{cid}/outcome", json={"success": True}, headers=auth())
    assert r.status_code == 409 and set(r.json()) == {"error", "detail"}
    # the PNG path validates as binpick plan does: millimetres passed as metres are refused
    bad = upload(frame, "npy")
    bad["depth"] = ("depth.npy", _npy(frame.depth * 1000))
    r = c.post(f"/cells/{cid}/frames", files=bad, headers=auth())
    assert r.status_code == 422 and "millimetres" in r.json()["detail"] and "/" not in r.json()["detail"]
    r = c.post(f"/cells/{cid}/frames", files={"depth": ("x", b"GIF89a...."), "camera": ("c", b"{}")},
               headers=auth())
    assert r.status_code == 422 and "PNG" in r.json()["detail"]
    assert c.post(f"/cells/{cid}/frames", files=upload(frame, "png"), headers=auth()).status_code == 200
    assert c.post(f"/cells/{cid}/frames", files=upload(frame), headers=auth()).status_code == 200
    r = c.post(f"/cells/{cid}/frames", files=upload(frame), headers=auth())
    assert r.status_code == 409 and "cap 2" in r.json()["detail"]
    doc = c.post(f"/cells/{cid}/plan", headers=auth()).json()
    assert doc["frames"] == 2 and doc["cell"] == cid and doc["action"] in ("execute", "capture", "stop")
    for key in ("grasp", "funnel", "counts", "next_sensor_pose", "T_world_cam", "pick", "policy"):
        assert key in doc  # binpick plan's document
    r = c.post("/cells", json={"part": "rect", "config": {"views.max_views": 0}}, headers=auth())
    assert r.status_code == 422 and "max_views" in r.json()["detail"]
    r = c.post("/cells", json={"part": "nope"}, headers=auth())
    assert r.status_code == 422 and r.json()["error"] == "invalid request"
    r = c.post(f"/cells/{cid}/frames", content=b"x" * (17 * 2**20), headers=auth())
    assert r.status_code == 413 and r.json()["error"] == "request too large"
    assert c.get(f"/cells/{cid}/depth.png", headers=auth()).headers["content-type"] == "image/png"
    assert c.get(f"/cells/{cid}/scene.png", headers=auth()).content[:4] == b"\x89PNG"
    m = c.get("/metrics", headers=auth()).text
    assert "binpick_plan_seconds_count 1.0" in m and "binpick_cells 1.0" in m
    assert 'binpick_requests_total{method="POST",route="/cells/{cell_id}/frames",status="409"} 1.0' in m
    assert c.delete(f"/cells/{cid}", headers=auth()).json() == {"deleted": cid}
    assert c.get(f"/cells/{cid}", headers=auth()).status_code == 404
    assert TOKEN not in c.get("/health").text


def test_the_frame_guard_refuses_a_posted_frame_before_it_is_kept(make_client, frame):
    """A frame whose stated pose is turned 20 deg about the vertical is refused when it is posted
    (422 naming the cause, as binpick plan says it), not first at the plan: the cell keeps none of
    it, so the next good frame plans (a kept bad frame made every later plan fail)."""
    from binpick.geometry import make_pose, rotation_from_euler
    from binpick.types import DepthFrame

    c = make_client()
    cid = c.post("/cells", json={"part": "rect", "policy": "naive"}, headers=auth()).json()["id"]
    turn = make_pose(rotation_from_euler("z", [np.radians(20)]))
    turned = DepthFrame(frame.depth, frame.K, turn @ frame.T_world_cam)
    r = c.post(f"/cells/{cid}/frames", files=upload(turned), headers=auth())
    assert r.status_code == 422 and r.json()["error"] == "FrameGuardError", r.text
    assert "rotated about the vertical" in r.json()["detail"] and "/" not in r.json()["detail"].split(":")[0]
    cell = c.get(f"/cells/{cid}", headers=auth()).json()
    assert cell["pending_frames"] == 0 and c.get(f"/cells/{cid}/depth.png", headers=auth()).status_code == 404
    assert c.post(f"/cells/{cid}/frames", files=upload(frame), headers=auth()).status_code == 200
    r = c.post(f"/cells/{cid}/plan", headers=auth())
    assert r.status_code == 200 and r.json()["frames"] == 1 and r.json()["detected"] > 0, r.text


def _npy(a) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, np.asarray(a, dtype=np.float32))
    return buf.getvalue()


def test_cell_limit(make_client):
    c = make_client(max_cells=1)
    assert c.post("/cells", json={}, headers=auth()).status_code == 201
    r = c.post("/cells", json={}, headers=auth())
    assert r.status_code == 409 and r.json()["error"] == "cell limit reached"


def _tiff_claiming(width: int, height: int) -> bytes:
    """A real 4x4 float32 TIFF whose header then claims ``width`` x ``height`` (tags 256, 257)."""
    import io
    import struct

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.zeros((4, 4), np.float32)).save(buf, "TIFF")
    raw = bytearray(buf.getvalue())
    (ifd,) = struct.unpack_from("<I", raw, 4)
    (n,) = struct.unpack_from("<H", raw, ifd)
    for k in range(n):
        e = ifd + 2 + 12 * k
        tag, typ = struct.unpack_from("<HH", raw, e)
        if tag in (256, 257):
            struct.pack_into("<H" if typ == 3 else "<I", raw, e + 8, width if tag == 256 else height)
    return bytes(raw)


def test_every_bad_request_is_a_json_error_never_a_500(make_client, frame):
    c = make_client()
    cid = c.post("/cells", json={"policy": "naive"}, headers=auth()).json()["id"]

    def refused(r, status: int, *words: str) -> None:
        assert r.status_code == status, r.text
        body = r.json()
        assert set(body) == {"error", "detail"}, body
        for w in words:
            assert w in str(body), (w, body)

    # config overrides: keys checked against the schema, numbers finite, the grid bounded
    for key, word in (("nosuch.key", "'nosuch'"), ("scene.count.x", "scene.count is a value"), (".", "''")):
        refused(c.post("/cells", json={"config": {key: 1}}, headers=auth()), 422, "unknown key", word)
    for raw in (b'{"config": {"grasping.alpha": Infinity}}', b'{"config": {"grasping.alpha": NaN}}',
                b'{"config": {"grasping.alpha": "inf"}}'):
        refused(c.post("/cells", content=raw, headers={**auth(), "content-type": "application/json"}), 422,
                "grasping.alpha", "finite")
    refused(c.post("/cells", json={"config": {"perception.grid_cell": 1e-7}}, headers=auth()), 422,
            "grid_cell", "cap")
    # an image header claiming 30000 x 30000 is refused by its size, before any decoding
    files = {"depth": ("depth.tiff", _tiff_claiming(30000, 30000)), "camera": upload(frame)["camera"]}
    refused(c.post(f"/cells/{cid}/frames", files=files, headers=auth()), 413, "30000x30000", "pixel cap")
    files["depth"] = ("depth.tiff", _tiff_claiming(30000, 30000)[:12])
    refused(c.post(f"/cells/{cid}/frames", files=files, headers=auth()), 422, "damaged TIFF")
    # the framework's own answers in the same shape
    refused(c.get("/no/such/path", headers=auth()), 404, "no such endpoint")
    r = c.put("/cells", headers=auth())
    refused(r, 405, "method not allowed")
    assert "allow" in r.headers
    multipart = {**auth(), "content-type": "multipart/form-data"}
    refused(c.post(f"/cells/{cid}/frames", content=b"x", headers=multipart), 400, "bad request")
    refused(c.post("/cells", content=b"{bad", headers={**auth(), "content-type": "application/json"}), 422,
            "invalid request")
    assert len(c.get("/cells", headers=auth()).json()["cells"]) == 1  # nothing was registered


def test_a_point_cloud_upload_plans_like_its_depth_image(make_client, frame):
    """A camera that gives only clouds posts an (N, 3) .npy in its optical frame as the depth."""
    import io
    import json

    from binpick.io.frames import camera_doc

    v, u = np.nonzero(frame.depth > 0)
    z = frame.depth[v, u].astype(np.float64)
    K = frame.K
    P = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    buf = io.BytesIO()
    np.save(buf, P.astype(np.float32))
    files = {"depth": ("cloud.npy", buf.getvalue()),
             "camera": ("camera.json", json.dumps(camera_doc(frame)).encode())}
    docs = []
    c = make_client()
    for f in (files, upload(frame)):
        cid = c.post("/cells", json={"part": "rect", "policy": "naive"}, headers=auth()).json()["id"]
        assert c.post(f"/cells/{cid}/frames", files=f, headers=auth()).status_code == 200
        docs.append(c.post(f"/cells/{cid}/plan", headers=auth()).json())
    assert docs[0]["detected"] == docs[1]["detected"] >= 1 and docs[0]["action"] == docs[1]["action"]
    np.testing.assert_allclose(docs[0]["grasp"]["T_world_tcp"], docs[1]["grasp"]["T_world_tcp"], atol=2e-3)


def test_an_online_cell_stores_each_outcome_even_across_a_restart(make_client, frame, tmp_path):
    from binpick.config import config_hash
    from binpick.experiments.store import TrialStore
    from binpick.learning import EXPERIMENT

    cfg = replace(Config(), **{"learning.initial_trials": 1, "discriminator.n_estimators": 10})
    learn = tmp_path / "learn"
    c = make_client(cfg=cfg, learn=learn)
    r = c.post("/cells", json={"part": "rect"}, headers=auth())
    assert r.status_code == 201, r.text
    cid = r.json()["id"]
    assert c.get(f"/cells/{cid}", headers=auth()).json()["policy"] == "online"
    store = learn / f"rect-{config_hash(cfg)}"

    def plan() -> dict:
        assert c.post(f"/cells/{cid}/frames", files=upload(frame), headers=auth()).status_code == 200
        doc = c.post(f"/cells/{cid}/plan", headers=auth()).json()
        assert doc["action"] == "execute" and len(doc["grasp"]["feature"]) == 25
        return doc

    doc = plan()
    assert doc["learning"]["model_version"] == 0 and doc["learning"]["mode"] == "naive"
    assert c.post(f"/cells/{cid}/outcome", json={"success": False}, headers=auth()).status_code == 200
    plan()  # waits for its outcome while the service restarts: the new one did not plan it
    c = make_client(cfg=cfg, learn=learn)
    assert c.post(f"/cells/{cid}/outcome", json={"success": True, "reason": "held"},
                  headers=auth()).status_code == 200
    with TrialStore(store, experiment=EXPERIMENT) as st:
        recs = st.records()
    assert [r.success for r in recs] == [False, True] and all(len(r.feature) == 25 for r in recs)
    assert [r.extras["model_version"] for r in recs] == [0, 0] and recs[1].reason == "held"
    assert recs[0].extras["mode"] == "naive"
    r = make_client(cfg=cfg, state_dir=tmp_path / "other").post(
        "/cells", json={"part": "rect", "policy": "online"}, headers=auth())
    assert r.status_code == 422 and "--learn" in r.json()["detail"]
