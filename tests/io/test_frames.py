"""Recorded frames from a real cell: every bad input gets its own clear message."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from helpers import floor_frame
from PIL import Image

from binpick.config import Config
from binpick.errors import DepthError, PartError
from binpick.io.frames import check_part, load_frame_dir, write_frame_dir
from binpick.parts import Part, Symmetry, load_mesh_part
from binpick.types import DepthFrame

CFG = Config()


@pytest.fixture
def good(tmp_path):
    return write_frame_dir(floor_frame(CFG), tmp_path / "good")


def _edit(d, camera=None, depth=None, name="depth.npy", drop_png=True):
    if camera is not None:
        cam = json.loads((d / "camera.json").read_text())
        cam.update(camera)
        (d / "camera.json").write_text(json.dumps(cam))
    if depth is not None:
        if drop_png:
            (d / "depth.png").unlink(missing_ok=True)
        if name.endswith(".npy"):
            np.save(d / name, depth)
        else:
            Image.fromarray(depth).save(d / name)
    return d


def test_good_frame_in_every_format(good):
    ref = load_frame_dir(good, CFG.bin)
    assert ref.depth.dtype == np.float32 and 0.5 < np.median(ref.depth) < 0.7
    _edit(good, depth=ref.depth, name="depth.tiff")  # 32-bit float TIFF, metres
    np.testing.assert_array_equal(load_frame_dir(good, CFG.bin).depth, ref.depth)
    (good / "depth.tiff").unlink()
    _edit(good, depth=ref.depth.astype(np.float64))  # float64 npy
    np.testing.assert_allclose(load_frame_dir(good, CFG.bin).depth, ref.depth)
    (good / "depth.npy").unlink()
    counts = np.rint(ref.depth / 0.0001).astype(np.uint16)  # 0.1 mm counts in a 16-bit TIFF
    _edit(good, camera={"depth_scale": 0.0001}, depth=counts, name="depth.tif", drop_png=False)
    np.testing.assert_allclose(load_frame_dir(good, CFG.bin).depth, ref.depth, atol=1e-4)


def _depth(d):
    return load_frame_dir(d).depth


@pytest.mark.parametrize(("what", "match"), [
    ("no_scale", "needs depth_scale"),
    ("bad_scale", "depth_scale must be"),
    ("8bit", "16-bit"),
    ("int_npy", "float metres"),
    ("two_files", "keep one"),
    ("negative", "negative"),
    ("all_zero", "no valid pixel"),
    ("mm_npy", "looks like millimetres"),
    ("mm_scale", "looks like millimetres"),
    ("tiny_scale", "1000x too small"),
    ("cm", "ambiguous"),
    ("fx", "focal lengths must be positive"),
    ("pp", "principal point"),
    ("half_K", r"another image size \(its principal point is that of a 80x60 image\): scale fx, fy, cx, "
               "cy by 2"),
    ("fx_fy", "square pixels"),
    ("size", "camera.json says"),
    ("scaled_R", "not a rigid transform"),
    ("last_row", "last row"),
    ("behind", "behind the camera"),
    ("aside", "projects outside"),
    ("outside_volume", "falls inside the bin"),
])
def test_bad_frames_are_refused(good, what, match):
    z = _depth(good)
    T = np.array(json.loads((good / "camera.json").read_text())["T_world_cam"])
    if what == "no_scale":
        cam = json.loads((good / "camera.json").read_text())
        del cam["depth_scale"]
        (good / "camera.json").write_text(json.dumps(cam))
    elif what == "bad_scale":
        _edit(good, camera={"depth_scale": "mm"})
    elif what == "8bit":
        _edit(good, depth=(z * 100).astype(np.uint8), name="depth.png", drop_png=True)
    elif what == "int_npy":
        _edit(good, depth=np.rint(z * 1000).astype(np.uint16))
    elif what == "two_files":
        _edit(good, depth=z, drop_png=False)
    elif what == "negative":
        z[5, 5] = -0.1
        _edit(good, depth=z)
    elif what == "all_zero":
        _edit(good, depth=np.zeros_like(z))
    elif what == "mm_npy":
        _edit(good, depth=z * 1000)
    elif what == "mm_scale":  # counts in mm, depth_scale says metres per count = 1 (refused) ... or 0.5
        _edit(good, camera={"depth_scale": 0.9})
    elif what == "tiny_scale":
        _edit(good, camera={"depth_scale": 1e-6})
    elif what == "cm":
        _edit(good, depth=z * 100)
    elif what == "fx":
        K = np.array(json.loads((good / "camera.json").read_text())["K"])
        K[0, 0] = -K[0, 0]
        _edit(good, camera={"K": K.tolist()})
    elif what == "pp":
        K = np.array(json.loads((good / "camera.json").read_text())["K"])
        K[0, 2] = 400.0
        _edit(good, camera={"K": K.tolist()})
    elif what == "half_K":  # K for 80x60 on the 160x120 image
        K = np.array(json.loads((good / "camera.json").read_text())["K"])
        K[:2] *= 0.5
        _edit(good, camera={"K": K.tolist()})
    elif what == "fx_fy":
        K = np.array(json.loads((good / "camera.json").read_text())["K"])
        K[1, 1] *= 2
        _edit(good, camera={"K": K.tolist()})
    elif what == "size":
        _edit(good, camera={"width": 320, "height": 240})
    elif what == "scaled_R":
        T[:3, :3] *= 1.001 * 10  # a pose in cm, or a scaled hand-eye result
        _edit(good, camera={"T_world_cam": T.tolist()})
    elif what == "last_row":
        T[3] = [0, 0, 0.1, 1]
        _edit(good, camera={"T_world_cam": T.tolist()})
    elif what == "behind":  # the camera looks up, away from the bin, at a ceiling 2 m away
        up = floor_frame(CFG, eye=(0, 0, 0.6), target=(0.0, 0.0, 1.5))
        write_frame_dir(DepthFrame(np.full_like(up.depth, 2.0), up.K, up.T_world_cam), good)
    elif what == "aside":  # the camera looks at the floor 1 m beside the bin
        write_frame_dir(floor_frame(CFG, eye=(1.5, 0, 0.6), target=(1.5, 0.01, 0.0)), good)
    elif what == "outside_volume":  # sees the bin's place, but every depth lies under its floor
        _edit(good, depth=z * 1.6)
    with pytest.raises(DepthError, match=match):
        load_frame_dir(good, CFG.bin)


def test_a_part_in_the_wrong_units_is_refused(tmp_path):
    box = trimesh.creation.box((6.0, 3.0, 2.0))  # centimetres
    box.export(tmp_path / "cm.stl")
    with pytest.raises(PartError, match="centimetres"):
        load_mesh_part(tmp_path / "cm.stl")
    big = Part("dm", trimesh.creation.box((0.4, 0.2, 0.1)), Symmetry(np.eye(3)[None]), "mesh",
               (0.4, 0.2, 0.1))
    with pytest.raises(PartError, match="centimetres or inches"):
        check_part(big, CFG.bin)
    check_part(load_mesh_part_ok(tmp_path), CFG.bin)


def load_mesh_part_ok(tmp_path):
    trimesh.creation.box((0.06, 0.03, 0.02)).export(tmp_path / "m.stl")
    return load_mesh_part(tmp_path / "m.stl")


def test_cli_bad_frame_is_a_message(run_cli, good):
    _edit(good, camera={"depth_scale": 1e-6})
    r = run_cli("perceive", "--recorded", str(good))
    assert r.returncode == 2 and "1000x too small" in r.stderr and "Traceback" not in r.stderr


def test_wrong_advice_is_corrected(good):
    """Each of these was refused with the wrong hint (depth_scale, "units ambiguous", "scale or
    shear") or, for NaN, refused in NPY/TIFF but accepted in bags."""
    from binpick.perception.guard import BODY_TO_OPTICAL

    cam = json.loads((good / "camera.json").read_text())
    T = np.array(cam["T_world_cam"])
    mm = T.copy()
    mm[:3, 3] *= 1000
    _edit(good, camera={"T_world_cam": mm.tolist()})
    with pytest.raises(DepthError, match="translation looks like millimetres") as exc:
        load_frame_dir(good, CFG.bin)
    assert "depth_scale" not in str(exc.value)
    body = T @ np.linalg.inv(BODY_TO_OPTICAL)  # the camera body frame (x forward, z up)
    _edit(good, camera={"T_world_cam": body.tolist()})
    with pytest.raises(DepthError, match=r"looks like a camera body frame .* optical frame") as exc:
        load_frame_dir(good, CFG.bin)
    assert "ambiguous" not in str(exc.value)
    _edit(good, camera={"T_world_cam": np.round(T, 3).tolist()})  # as tf2_echo prints it
    f = load_frame_dir(good, CFG.bin)
    R = f.T_world_cam[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(f.T_world_cam, T, atol=2e-3)
    _edit(good, camera={"T_world_cam": T.tolist()})
    z = f.depth.copy()
    z[5, 5], z[6, 6] = np.nan, np.inf
    for name in ("depth.npy", "depth.tiff"):  # NaN / inf: invalid pixels, as in bags (REP 118)
        _edit(good, depth=z, name=name)
        got = load_frame_dir(good, CFG.bin).depth
        assert got[5, 5] == 0 and got[6, 6] == 0 and got[7, 7] == z[7, 7]
        (good / name).unlink()


def _cloud_of(frame):
    """The frame's valid pixels as an (N, 3) cloud in the camera's optical frame (as a 3-D camera
    that gives only clouds would send it)."""
    v, u = np.nonzero(frame.depth > 0)
    z = frame.depth[v, u].astype(np.float64)
    K = frame.K
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)


def test_a_point_cloud_frame_is_the_depth_image_it_projects_to(good):
    ref = load_frame_dir(good, CFG.bin)
    (good / "depth.png").unlink()
    P = _cloud_of(ref)
    np.save(good / "cloud.npy", np.vstack([P, [[np.nan, np.nan, np.nan]]]).astype(np.float32))  # NaN: dropped
    got = load_frame_dir(good, CFG.bin).depth
    np.testing.assert_allclose(got, ref.depth, atol=1e-4)
    np.save(good / "cloud.npy", P.reshape(1, -1, 3))  # organised (H, W, 3) works too
    np.testing.assert_allclose(load_frame_dir(good, CFG.bin).depth, ref.depth, atol=1e-4)
    np.save(good / "cloud.npy", P[:, :2])
    with pytest.raises(DepthError, match=r"\(N, 3\)"):
        load_frame_dir(good, CFG.bin)
    np.save(good / "cloud.npy", P * np.array([1.0, 1.0, -1.0]))  # behind the camera: not optical
    with pytest.raises(DepthError, match="optical frame"):
        load_frame_dir(good, CFG.bin)


def test_camera_pose_as_quaternion_or_from_joints(good, tmp_path):
    """camera.json's pose as xyz + quaternion (xyzw), or the sensing arm's joints with the hand-eye
    transform (forward kinematics), gives the same frame as the 4x4; --camera-pose reads the same."""
    from scipy.spatial.transform import Rotation

    from binpick.io.bag import read_camera_pose
    from binpick.robot import shared_robot_model

    ref = load_frame_dir(good, CFG.bin)
    T = ref.T_world_cam
    quat = [*T[:3, 3], *Rotation.from_matrix(T[:3, :3]).as_quat()]
    f = load_frame_dir(_edit(good, camera={"T_world_cam": quat}), CFG.bin)
    np.testing.assert_allclose(f.T_world_cam, T, atol=1e-9)
    robot = shared_robot_model(CFG)
    q = robot.solve_sensor_pose(T)
    assert q is not None
    cam = json.loads((good / "camera.json").read_text())
    del cam["T_world_cam"]
    cam["joints"] = q.tolist()
    (good / "camera.json").write_text(json.dumps(cam))
    with pytest.raises(DepthError, match="needs the cell's robot config"):
        load_frame_dir(good, CFG.bin)
    f = load_frame_dir(good, CFG.bin, CFG)
    np.testing.assert_allclose(f.T_world_cam, robot.sensor_pose(q), atol=1e-9)
    # a hand-eye transform given with the joints replaces the config's mount
    shifted = [0.0, 0.06, 0.03, 0.0, 0.0, 0.0, 1.0]
    p = tmp_path / "pose.json"
    p.write_text(json.dumps({"joints": q.tolist(), "T_flange_cam": shifted}))
    T_flange = robot.sensor_pose(q) @ np.linalg.inv(robot.tool_in_flange("right"))
    want = (T_flange @ [0, 0.06, 0.03, 1])[:3]
    np.testing.assert_allclose(read_camera_pose(p, CFG)[:3, 3], want, atol=1e-9)
    p.write_text(json.dumps(quat))
    np.testing.assert_allclose(read_camera_pose(p), T, atol=1e-9)
