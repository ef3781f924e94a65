"""The operator page in a real headless browser (Debian's chromium): it shows the cell and its
latest grasp; a screenshot is kept as a test artefact (``tests/artifacts/operator-page.png``;
override the folder with BINPICK_TEST_ARTIFACTS). Skipped when chromium is not installed."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import httpx
import pytest
from serve_helpers import TOKEN, auth, free_port, start_server, token_file, upload

from binpick.config import Config, replace
from binpick.sim.world import SimWorld

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARTIFACTS = Path(os.environ.get("BINPICK_TEST_ARTIFACTS", Path(__file__).resolve().parents[1] / "artifacts"))


def _chromium(url: str, *args: str, tmp: Path) -> subprocess.CompletedProcess[str]:
    assert CHROMIUM is not None
    return subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                           f"--user-data-dir={tmp}", "--virtual-time-budget=15000",
                           "--window-size=1400,1100", *args, url],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (make debs installs it)")
def test_operator_page_shows_the_cell_and_its_grasp(tmp_path, servers):
    from binpick.picking.picker import shared_view_planner

    cfg = replace(Config(), seed=3, **{"scene.count": 4})
    with SimWorld.build(cfg, "rect") as world:
        pose = shared_view_planner(cfg).first_view().T_world_cam
        frame = world.sensor.capture(world.robot.move_sensor(pose))
    port = free_port()
    proc = start_server(tmp_path / "s", port, "--token-file", str(token_file(tmp_path)))
    servers.append(proc)
    base = f"http://127.0.0.1:{port}"
    with httpx.Client(base_url=base, timeout=120, headers=auth()) as c:
        cid = c.post("/cells", json={"policy": "naive"}).json()["id"]
        c.post(f"/cells/{cid}/frames", files=upload(frame))
        doc = c.post(f"/cells/{cid}/plan").json()
    assert doc["grasp"] is not None
    # the token travels in the fragment (never sent to the server), read once by the page
    url = f"{base}/#token={TOKEN}"
    dom = _chromium(url, "--dump-dom", tmp=tmp_path / "p1")
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert f"cell {cid}" in dom.stdout
    assert "latest grasp: action" in dom.stdout and f"score {doc['grasp']['score']:.3f}" in dom.stdout
    assert "blob:" in dom.stdout  # the depth and scene pictures were fetched with the token
    assert "picks 0: 0 successes, 0 failures" in dom.stdout and "last request" in dom.stdout
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTIFACTS / "operator-page.png"
    r = _chromium(url, f"--screenshot={shot}", tmp=tmp_path / "p2")
    assert r.returncode == 0 and shot.is_file() and shot.stat().st_size > 10_000, r.stderr[-2000:]
    # without the token the page shows the form and no cell
    dom = _chromium(base + "/", "--dump-dom", tmp=tmp_path / "p3")
    assert "give the service's token" in dom.stdout and cid not in dom.stdout


@pytest.fixture(scope="module")
def scene():
    """A seeded 4-part bin's config and its first-trial frame."""
    from binpick.picking.picker import shared_view_planner

    cfg = replace(Config(), seed=3, **{"scene.count": 4})
    with SimWorld.build(cfg, "rect") as world:
        pose = shared_view_planner(cfg).first_view().T_world_cam
        return cfg, world.sensor.capture(world.robot.move_sensor(pose))


def test_pictures_are_drawn_once_per_change(make_client, monkeypatch, scene):
    """The page's pictures: drawn when what they show changed, else kept; 304 to a page holding them."""
    from binpick.serve import page

    cfg, frame = scene
    drawn: list[str] = []
    for name in ("depth_png", "scene_png"):
        real = getattr(page, name)
        monkeypatch.setattr(page, name, lambda v, real=real, name=name: drawn.append(name) or real(v))
    c = make_client(cfg=cfg)
    cid = c.post("/cells", json={"policy": "naive"}, headers=auth()).json()["id"]
    assert c.post(f"/cells/{cid}/frames", files=upload(frame), headers=auth()).status_code == 200
    tags = {}
    for what in ("depth", "scene", "depth", "scene"):
        r = c.get(f"/cells/{cid}/{what}.png", headers=auth())
        assert r.status_code == 200 and r.content[:4] == b"\x89PNG"
        tags[what] = r.headers["etag"]
    assert drawn == ["depth_png", "scene_png"]  # the second GETs were the kept pictures
    for what in ("depth", "scene"):
        r = c.get(f"/cells/{cid}/{what}.png", headers={**auth(), "If-None-Match": tags[what]})
        assert r.status_code == 304 and not r.content
    assert c.post(f"/cells/{cid}/plan", headers=auth()).status_code == 200  # the scene changes, not the depth
    r = c.get(f"/cells/{cid}/depth.png", headers={**auth(), "If-None-Match": tags["depth"]})
    assert r.status_code == 304
    r = c.get(f"/cells/{cid}/scene.png", headers={**auth(), "If-None-Match": tags["scene"]})
    assert r.status_code == 200 and r.headers["etag"] != tags["scene"]
    assert drawn == ["depth_png", "scene_png", "scene_png"]
    # the page is built once and updated in place: no rebuild of a cell's box on every poll
    html = c.get("/").text
    assert "replaceChildren" not in html and "If-None-Match" in html


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_the_page_script_parses(tmp_path):
    from binpick.serve.page import page_html

    html = page_html()
    script = html[html.index("<script>") + len("<script>"):html.index("</script>")]
    (tmp_path / "page.js").write_text(script)
    r = subprocess.run(["node", "--check", str(tmp_path / "page.js")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.skipif(shutil.which("node") is None, reason="node is not installed")
def test_the_page_shows_counts_reasons_and_fetches_each_picture_once(make_client, tmp_path, scene):
    """The page's own script (in node, a minimal DOM, the API's real answers): the counts and the
    failure reason shown, each picture fetched once over several polls, the details once."""
    import json

    from binpick.serve.page import page_html

    cfg, frame = scene
    c = make_client(cfg=cfg)
    cid = c.post("/cells", json={"policy": "naive", "name": "line-1"}, headers=auth()).json()["id"]
    c.post(f"/cells/{cid}/frames", files=upload(frame), headers=auth())
    assert c.post(f"/cells/{cid}/plan", headers=auth()).json()["action"] == "execute"
    c.post(f"/cells/{cid}/outcome", json={"success": False, "reason": "dropped at lift"}, headers=auth())
    data = {"/cells": c.get("/cells", headers=auth()).json(),
            f"/cells/{cid}": c.get(f"/cells/{cid}", headers=auth()).json()}
    (tmp_path / "data.json").write_text(json.dumps(data))
    html = page_html()
    (tmp_path / "page.js").write_text(html[html.index("<script>") + len("<script>"):html.index("</script>")])
    r = subprocess.run(["node", str(Path(__file__).with_name("page_dom.js")), str(tmp_path / "page.js"),
                        str(tmp_path / "data.json"), "4"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    status, text, *calls = r.stdout.strip().split("\n")
    assert "1 of at most 16 cell(s); 0 successes in 1 picks" in status
    assert f"cell {cid} 'line-1'" in text and "picks 1: 0 successes, 1 failures" in text
    assert "failed grasps kept out: 1" in text and "dropped at lift" in text
    assert "latest grasp: action" in text
    assert calls.count("/cells") == 4  # one list per poll
    assert calls.count(f"/cells/{cid}") == 1  # the details once: the cell did not change
    assert calls.count(f"/cells/{cid}/depth.png") == 1 and calls.count(f"/cells/{cid}/scene.png") == 1
