"""``binpick part check MESH``: a good mesh gets every section and a verdict; each kind of bad mesh is
refused with its reason (exit 1), never a traceback."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from binpick.shapes import write_example


def _last_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


def test_part_check_on_a_good_mesh(run_cli, tmp_path):
    mesh = write_example("ring", tmp_path)
    cfg = tmp_path / "small.toml"
    cfg.write_text("[scene]\ncount = 4\n[grasping]\ndatabase_size = 24\ncontact_samples = 120\n")
    out = tmp_path / "check"
    r = run_cli("part", "check", str(mesh), "--out", str(out), "--scenes", "1", "--config", str(cfg),
                "--json")
    assert r.returncode == 0, r.stderr
    res = _last_json(r.stdout)
    m = res["mesh"]
    assert m["watertight"] and m["units"] == "metres"
    np.testing.assert_allclose(m["extents_mm"], [52.0, 52.0, 12.0], atol=0.2)
    assert m["symmetry"].startswith("revolution") and m["symmetry_rotations"] == 2
    assert m["stable_poses"][0]["probability"] > 0.3  # lying on either face
    assert 0 < res["grasps"]["entries"] <= 24 and res["grasps"]["stability_max"] > 0
    p = res["perception"]
    assert p["scenes"] == 1 and p["parts_per_scene"] == 4 and p["found"][0] >= 3
    assert p["median_t_err_mm"] < 3.0 and p["median_seconds"] > 0
    assert res["verdict"] in ("ok", "check")
    assert (out / "grasps.png").stat().st_size > 1000 and (out / "perception.png").stat().st_size > 1000
    assert "verdict:" in r.stdout and "symmetry: revolution" in r.stdout


def _bad(kind: str, tmp_path):
    if kind == "empty":
        p = tmp_path / "empty.stl"
        p.write_bytes(b"")
    elif kind == "not watertight":
        m = trimesh.creation.box(extents=(0.05, 0.03, 0.02))
        m.update_faces(np.arange(len(m.faces)) != 0)
        p = tmp_path / "holey.stl"
        m.export(p)
    elif kind == "millimetres":
        p = tmp_path / "mm.stl"
        trimesh.creation.box(extents=(50, 30, 20)).export(p)
    elif kind == "random bytes":
        p = tmp_path / "noise.stl"
        p.write_bytes(np.random.default_rng(0).bytes(3000))
    elif kind == "no triangles":
        p = tmp_path / "points.obj"
        p.write_text("v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\nv 0 0 0.01\n")
    elif kind == "two bodies":
        a = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
        b = a.copy()
        b.apply_translation((0.05, 0.0, 0.0))
        p = tmp_path / "two.stl"
        trimesh.util.concatenate([a, b]).export(p)
    else:
        p = tmp_path / "junk.obj"
        p.write_text("this is not a mesh\n")
    return p


@pytest.mark.parametrize(("kind", "says"), [("empty", "empty"), ("not watertight", "watertight"),
                                            ("millimetres", "millimetres"), ("unreadable", "cannot read"),
                                            ("random bytes", "cannot read"), ("no triangles", "no triangles"),
                                            ("two bodies", "2 separate bodies")])
def test_part_check_refuses_bad_meshes(run_cli, tmp_path, kind, says):
    r = run_cli("part", "check", str(_bad(kind, tmp_path)), "--out", str(tmp_path / "o"), "--json")
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    res = _last_json(r.stdout)
    assert res["verdict"] == "unusable" and says in res["reasons"][0]
    assert r.stdout.splitlines()[0].startswith("verdict: unusable")
    assert not (tmp_path / "o").exists()  # a refused mesh leaves no folder


SMALL = "[grasping]\ndatabase_size = 24\ncontact_samples = 120\n"


def test_part_check_reports_a_part_the_bin_cannot_hold(run_cli, tmp_path):
    """A 300 mm rod: every section is printed, the verdict says why and how to fix it, exit 1."""
    rod = tmp_path / "rod.stl"
    trimesh.creation.box(extents=(0.30, 0.012, 0.012)).export(rod)
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL)
    r = run_cli("part", "check", str(rod), "--out", str(tmp_path / "o"), "--scenes", "1", "--config",
                str(cfg), "--json")
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    res = _last_json(r.stdout)
    assert res["verdict"] == "unusable" and res["mesh"]["extents_mm"][0] == 300.0
    q = res["problems"][-1]
    assert ("fit" in q["cause"] or "lay" in q["cause"]) and "scene.count" in q["fix"]
    assert "perception self-test: not run" in r.stdout and "fix:" in r.stdout


def test_part_check_explains_a_part_nothing_segments(run_cli, tmp_path):
    """A 3 mm plate lies within the floor margin (4 mm): nothing is segmented, and the report says so."""
    plate = tmp_path / "plate.stl"
    trimesh.creation.box(extents=(0.04, 0.03, 0.003)).export(plate)
    cfg = tmp_path / "small.toml"
    cfg.write_text("[scene]\ncount = 3\n" + SMALL)
    r = run_cli("part", "check", str(plate), "--out", str(tmp_path / "o"), "--scenes", "1", "--config",
                str(cfg), "--json")
    assert r.returncode == 1, (r.stdout, r.stderr)
    res = _last_json(r.stdout)
    assert res["verdict"] == "unusable" and res["perception"]["found"] == [0]
    assert any("nothing was segmented" in q["cause"] for q in res["problems"])
    assert "median position error n/a" not in r.stdout and "error median n/a" in r.stdout


def test_part_check_needs_a_scene(run_cli, tmp_path):
    r = run_cli("part", "check", str(write_example("ring", tmp_path)), "--scenes", "0")
    assert r.returncode == 2 and "error: --scenes must be >= 1" in r.stderr


def test_part_check_builds_its_scenes_in_the_configured_layout(tmp_path, monkeypatch):
    from binpick.config import Config, replace
    from binpick.experiments import partcheck
    from binpick.parts import get_part
    from binpick.sim.world import SimWorld

    layouts = []
    build = SimWorld.build.__func__

    def spy(cls, cfg, part, seed=None, layout=None, count=None):
        w = build(cls, cfg, part, seed, layout, count)
        layouts.append(w.layout)
        return w

    monkeypatch.setattr(SimWorld, "build", classmethod(spy))
    cfg = replace(Config(), **{"scene.count": 3, "scene.layout": "tight"})
    partcheck._self_test(cfg, get_part("rect"), tmp_path, scenes=1)
    assert layouts == ["tight"]
