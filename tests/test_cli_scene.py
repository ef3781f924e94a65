"""``binpick scene`` and ``binpick demo``: the files, their dtypes and keys, determinism, bad inputs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image


def _last_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


def test_scene_writes_all_four_files(run_cli, tmp_path):
    out = tmp_path / "s3"
    r = run_cli("scene", "--part", "rect", "--seed", "3", "--layout", "flat", "--count", "9",
                "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    summary = _last_json(r.stdout)
    assert summary["parts"] == 9 and summary["out"] == str(out)
    assert summary["valid_pixels"] > 0.5 * 640 * 480 and summary["seconds"] > 0

    with Image.open(out / "depth.png") as im:
        depth = np.array(im)
    assert depth.dtype == np.uint16 and depth.shape == (480, 640)
    assert np.count_nonzero(depth) == summary["valid_pixels"]
    # depth in mm: the bin floor (world z = 0) is about 0.6 m from the default camera
    assert 500 < np.median(depth[depth > 0]) < 700

    cam = json.loads((out / "camera.json").read_text())
    assert {"K", "T_world_cam", "width", "height", "depth_scale"} <= set(cam)
    assert cam["depth_scale"] == 0.001 and (cam["width"], cam["height"]) == (640, 480)
    K, T = np.array(cam["K"]), np.array(cam["T_world_cam"])
    assert K.shape == (3, 3) and T.shape == (4, 4)
    # the right arm placed the camera (IK): at the default eye to well under a millimetre
    np.testing.assert_allclose(T[:3, 3], [-0.10, 0.0, 0.60], atol=2e-4)

    scene = json.loads((out / "scene.json").read_text())
    assert scene["evaluation_only"] is True and scene["part"] == "rect" and scene["seed"] == 3
    assert len(scene["parts"]) == 9
    poses = np.array([p["T_world_part"] for p in scene["parts"]])
    assert poses.shape == (9, 4, 4)
    np.testing.assert_allclose(poses[:, 3], np.tile([0, 0, 0, 1], (9, 1)))
    size = np.array(scene["bin"]["inner_size"])
    assert np.all(np.abs(poses[:, :2, 3]) < size[:2] / 2)  # every part inside the bin
    assert np.array(scene["bin"]["T_world_bin"]).shape == (4, 4)

    # the depth agrees with the truth: each part's centre, projected with K and T_world_cam,
    # sees a surface about as far as the part's top (within its height)
    zs = []
    for P in poses:
        c = np.linalg.inv(T) @ np.append(P[:3, 3], 1.0)
        u, v = K[0, 0] * c[0] / c[2] + K[0, 2], K[1, 1] * c[1] / c[2] + K[1, 2]
        patch = depth[round(v) - 2:round(v) + 3, round(u) - 2:round(u) + 3]
        zs.append(np.median(patch[patch > 0]) / 1000.0 - c[2])
    assert np.all(np.abs(zs) < 0.02)

    with Image.open(out / "view.png") as im:
        view = np.array(im)
    assert view.dtype == np.uint8 and view.ndim == 3 and view.shape[2] == 3
    assert view.shape[0] >= 480 and view.std() > 10  # a real picture, not a blank

    # same seed -> identical depth bytes and poses; another seed -> a different scene
    out_b, out_c = tmp_path / "s3b", tmp_path / "s4"
    assert run_cli("scene", "--seed", "3", "--out", str(out_b)).returncode == 0
    assert run_cli("scene", "--seed", "4", "--out", str(out_c)).returncode == 0
    assert (out / "depth.png").read_bytes() == (out_b / "depth.png").read_bytes()
    assert (out / "scene.json").read_text() == (out_b / "scene.json").read_text()
    poses_c = np.array([p["T_world_part"] for p in json.loads((out_c / "scene.json").read_text())["parts"]])
    assert not np.allclose(poses, poses_c, atol=1e-3)
    assert (out / "depth.png").read_bytes() != (out_c / "depth.png").read_bytes()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--part", "gear"], "gear"),
        (["--count", "-3"], "count"),
        (["--count", "500"], "500"),
        (["--layout", "heap"], "heap"),
    ],
    ids=["unknown-part", "negative-count", "too-many", "unknown-layout"],
)
def test_scene_bad_inputs_exit_2_without_traceback(run_cli, tmp_path, args, needle):
    r = run_cli("scene", "--out", str(tmp_path / "x"), *args)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr + r.stdout
    assert needle in r.stderr
    assert not (tmp_path / "x" / "depth.png").exists()


def test_scene_bad_config_value_exits_2(run_cli, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[sensor]\nmin_range = 5.0\n")
    r = run_cli("scene", "--out", str(tmp_path / "x"), "--config", str(bad))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "min_range" in r.stderr
    bad.write_text("[sensor]\nquantisation = 'cm'\n")
    r = run_cli("scene", "--out", str(tmp_path / "x"), "--config", str(bad))
    assert r.returncode == 2 and "quantisation" in r.stderr and "Traceback" not in r.stderr


def test_scene_out_is_a_file_exits_2(run_cli, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    r = run_cli("scene", "--out", str(f))
    assert r.returncode == 2 and "not a directory" in r.stderr and "Traceback" not in r.stderr


def test_demo_clears_a_bin_and_writes_a_report(run_cli, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[scene]\ncount = 3\n")
    r = run_cli("demo", "--runs", str(tmp_path), "--config", str(cfg), "--picks", "5", "--train-trials", "0",
                "--json")
    assert r.returncode == 0, r.stderr
    s = _last_json(r.stdout)
    run = tmp_path / s["out"].split("/")[-1]
    assert run.name.startswith("demo-") and str(run) in r.stdout
    for name in ("scene/depth.png", "scene/camera.json", "scene/scene.json", "scene/view.png",
                 "report.md", "picks.json", "summary.json", "config.toml", "figures/segments.png",
                 "figures/pick-01_swept.png", "figures/pick-01_feature.png"):
        assert (run / name).is_file(), name
    picks = json.loads((run / "picks.json").read_text())
    assert s["attempts"] == len(picks) >= 1 and s["parts"] == 3
    # each success took one part out of the physical bin (ground truth, read at the end)
    assert s["left_in_bin"] == 3 - sum(p["outcome"] == "success" for p in picks) == 3 - s["picked"]
    assert all(p["detected"] >= 1 for p in picks)  # (pose reuse across views: tests/picking)
    r = run_cli("demo", "--runs", str(tmp_path), "--model", str(tmp_path / "nope.skops"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    foreign = tmp_path / "foreign.skops"
    foreign.write_text("not a model\n")
    r = run_cli("demo", "--runs", str(tmp_path), "--model", str(foreign))
    assert r.returncode == 2 and "not a skops model file" in r.stderr and "Traceback" not in r.stderr
    assert "clearing" not in r.stdout  # refused before any work


def test_scene_part_repeated_is_a_mixed_bin_with_the_count_split(run_cli, tmp_path):
    out = tmp_path / "mix"
    r = run_cli("scene", "--part", "rect", "--part", "cyl", "--count", "5", "--layout", "pile",
                "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    assert _last_json(r.stdout)["part"] == "rect+cyl"
    kinds = [p["part"] for p in json.loads((out / "scene.json").read_text())["parts"]]
    assert sorted(kinds) == ["cyl", "cyl", "rect", "rect", "rect"]  # 5 split 3 + 2
    r = run_cli("scene", "--part", "rect", "--part", "cyl", "--count", "1", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "1 parts cannot hold 2 kinds" in r.stderr
