"""Recorded frames (a real sensor's, or 'binpick scene' output): read, validate, perceive."""

import json

import numpy as np
import pytest
from PIL import Image

from binpick.config import Config, replace
from binpick.errors import DepthError
from binpick.experiments.perceive import perceive_recorded
from binpick.io.frames import load_frame_dir as load_recorded
from binpick.parts import get_part
from binpick.sim.snapshot import capture_scene


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    capture_scene(replace(Config(), seed=2), "rect", d, layout="flat", count=3)
    return d


def _copy(src, dst, with_truth=False):
    dst.mkdir(parents=True, exist_ok=True)
    names = ["camera.json", "depth.png"] + (["scene.json"] if with_truth else [])
    for n in names:
        (dst / n).write_bytes((src / n).read_bytes())
    return dst


def test_recorded_scene_is_perceived_and_scored(recording, tmp_path):
    res = perceive_recorded(Config(), get_part("rect"), recording, tmp_path / "out")
    assert res["parts"] == 3 and res["detected"] == 3
    assert res["median_t_err_mm"] < 3.0 and res["median_r_err_deg"] < 3.0
    for n in ("hypotheses.json", "segments.png", "grid.png"):
        assert (tmp_path / "out" / n).is_file()


def test_without_truth_there_is_no_score(recording, tmp_path):
    d = _copy(recording, tmp_path / "r")
    res = perceive_recorded(Config(), get_part("rect"), d)
    assert res["detected"] == 3 and res["parts"] is None and res["median_t_err_mm"] is None


def test_depth_npy_in_metres_equals_png(recording, tmp_path):
    d = _copy(recording, tmp_path / "n")
    png = load_recorded(d)
    (d / "depth.png").unlink()
    np.save(d / "depth.npy", png.depth)
    npy = load_recorded(d)
    np.testing.assert_array_equal(npy.depth, png.depth)
    np.testing.assert_array_equal(npy.K, png.K)


def _frame_dir(recording, tmp_path, depth=None, camera=None):
    d = _copy(recording, tmp_path / "bad")
    (d / "depth.png").unlink()
    cam = json.loads((recording / "camera.json").read_text())
    if camera is not None:
        cam.update(camera)
    (d / "camera.json").write_text(json.dumps(cam))
    if depth is not None:
        np.save(d / "depth.npy", depth)
    return d


@pytest.mark.parametrize(
    ("what", "match"),
    [
        ("negative", "negative"),
        ("mm", "millimetres"),
        ("int", "float metres"),
        ("size", "camera.json says"),
        ("K", "principal point"),
    ],
)
def test_bad_recordings_are_refused(recording, tmp_path, what, match):
    depth = load_recorded(recording).depth.copy()
    camera = None
    if what == "negative":
        depth[10, 10] = -0.5
    elif what == "mm":
        depth = depth * 1000.0
    elif what == "int":
        depth = (depth * 1000).astype(np.uint16)
    elif what == "size":
        depth = depth[:, :320]
        camera = None
    elif what == "K":
        camera = {"K": [[570.0, 0, 1200.0], [0, 570.0, 240.0], [0, 0, 1]]}
    d = _frame_dir(recording, tmp_path, depth, camera)
    with pytest.raises(DepthError, match=match):
        load_recorded(d)


def test_missing_and_broken_files(recording, tmp_path):
    with pytest.raises(DepthError, match="not found"):
        load_recorded(tmp_path / "nowhere")
    d = _copy(recording, tmp_path / "m")
    (d / "depth.png").unlink()
    with pytest.raises(DepthError, match=r"no depth\.png"):
        load_recorded(d)
    Image.fromarray(np.zeros((480, 640, 3), np.uint8)).save(d / "depth.png")
    with pytest.raises(DepthError, match="single-channel"):
        load_recorded(d)
    (d / "camera.json").write_text("{not json")
    with pytest.raises(DepthError, match="not a camera file"):
        load_recorded(d)


def test_all_zero_depth_is_refused(recording, tmp_path):
    depth = np.zeros_like(load_recorded(recording).depth)
    d = _frame_dir(recording, tmp_path, depth)
    load_recorded(d)  # a valid file; only the check against the bin refuses it
    with pytest.raises(DepthError, match="no valid pixel"):
        perceive_recorded(Config(), get_part("rect"), d)


def test_cli_recorded_bad_input_is_a_message(run_cli, tmp_path):
    r = run_cli("perceive", "--recorded", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "recording folder not found" in r.stderr and "Traceback" not in r.stderr
