"""The frame guard: every legitimate simulated capture (each view candidate the ViewPlanner can
choose, flat / tight / pile layouts, nearly empty to a 29-part pile) is accepted; the traps of a
wrong camera model, made from a real capture, are refused with their cause and offset, in
process, from hand-written frame folders (``binpick plan`` / ``perceive --recorded``) and from a
bag written with rosbags' own writer."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "io"))
from helpers import floor_frame

from binpick.config import Config, replace
from binpick.geometry import look_at
from binpick.io.frames import load_frame_dir
from binpick.parts import get_part
from binpick.perception.guard import BODY_TO_OPTICAL, FrameGuardError, check_frame, measure_frame
from binpick.picking import Picker
from binpick.picking.picker import shared_view_planner
from binpick.sim.snapshot import capture_scene
from binpick.sim.world import SimWorld
from binpick.types import DepthFrame

CFG = Config()
SCENES = [("rect", "flat", 9, 0), ("rect", "tight", 9, 1), ("rect", "pile", 9, 2), ("rect", "flat", 1, 3),
          ("rect", "pile", 29, 5), ("cyl", "pile", 12, 6)]


@pytest.fixture(scope="module")
def captures():
    """``{(part, layout, count, seed, view index): frame}`` from every view candidate."""
    Ts = shared_view_planner(CFG).candidates.T_reached
    out = {}
    for part, layout, count, seed in SCENES:
        with SimWorld.build(replace(CFG, seed=seed), part, layout=layout, count=count) as world:
            world.robot.park()
            for i, T in enumerate(Ts):
                reached = world.robot.move_sensor(T)
                assert reached is not None
                out[(part, layout, count, seed, i)] = world.sensor.capture(reached)
    return out


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A seeded flat bin captured from the default sensor pose, as ``binpick scene`` writes it."""
    d = tmp_path_factory.mktemp("guard") / "scene"
    capture_scene(replace(CFG, seed=4), "rect", d, layout="flat", count=6)
    return d


def test_every_legitimate_capture_is_accepted(captures):
    assert len(captures) == len(SCENES) * len(shared_view_planner(CFG).candidates)
    floors = []
    for key, frame in captures.items():
        chk = check_frame(frame, CFG, str(key))  # raises on a refusal
        assert chk.behind <= 0.01, key
        if chk.floor_offset is not None:
            floors.append(abs(chk.floor_offset))
            assert chk.floor_tilt_deg < 1.0, key
    assert floors and max(floors) < 0.003
    deep = [check_frame(f, CFG) for k, f in captures.items() if k[2] == 29]
    assert any(c.floor_offset is None for c in deep)  # the floor hidden: the rim and walls decided


def test_hand_made_bins_are_accepted():
    for kw in ({}, {"eye": (0.05, 0.0, 0.55)}, {"eye": (0.0, 0.0, 0.6)}, {"box": False}):
        check_frame(floor_frame(CFG, **kw), CFG)  # an empty bin, one box, several views


def _up(T: np.ndarray, dz: float) -> np.ndarray:
    T = T.copy()
    T[2, 3] += dz
    return T


def _turn(T: np.ndarray, deg: float, axis: str, world: bool) -> np.ndarray:
    from binpick.geometry import make_pose, rotation_from_euler

    R = make_pose(rotation_from_euler(axis, [np.radians(deg)]))
    return R @ T if world else T @ R


def _scaled(K: np.ndarray, s: float) -> np.ndarray:
    K = K.copy()
    K[:2] *= s
    return K


TRAPS = {  # name: (frame -> (K, T), the cause the message must give)
    "inverted": (lambda f: (f.K, np.linalg.inv(f.T_world_cam)), r"inverted \(T_cam_world was given"),
    "5 cm too high": (lambda f: (f.K, _up(f.T_world_cam, 0.05)),
                      r"wrong height: .*about (4[5-9]|5[0-5]) mm too high"),
    "5 cm too low": (lambda f: (f.K, _up(f.T_world_cam, -0.05)), r"wrong height.*mm too low"),
    "turned 20 deg about the vertical": (lambda f: (f.K, _turn(f.T_world_cam, 20, "z", True)),
                                         r"rotated about the vertical.*turned -(1[5-9]|2[0-5]) deg"),
    "rolled 20 deg about the optical axis": (lambda f: (f.K, _turn(f.T_world_cam, 20, "z", False)),
                                             r"rotated about the optical axis.*rolled -(1[5-9]|2[0-5]) deg"),
    "tilted 20 deg": (lambda f: (f.K, _turn(f.T_world_cam, 20, "x", False)), r"rotated: the floor .*tilted"),
    "body frame": (lambda f: (f.K, f.T_world_cam @ np.linalg.inv(BODY_TO_OPTICAL)), r"camera body frame"),
    "K scaled 0.8": (lambda f: (_scaled(f.K, 0.8), f.T_world_cam), r"another resolution or scale.*1\.25x"),
}


@pytest.mark.parametrize("trap", list(TRAPS))
def test_traps_are_refused_with_their_cause(scene, trap):
    frame = load_frame_dir(scene, CFG.bin)
    check_frame(frame, CFG)
    make, cause = TRAPS[trap]
    K, T = make(frame)
    bad = DepthFrame(frame.depth, K, T)
    with pytest.raises(FrameGuardError, match=cause):
        check_frame(bad, CFG, "trap")
    off = replace(CFG, **{"guard.enabled": False})
    assert measure_frame(bad, off).problems(off.guard)  # measured, yet not refused when switched off
    check_frame(bad, off)


def test_a_full_bin_with_a_wrong_height_is_refused_by_its_rim(captures):
    """The 29-part pile hides the floor from the side: the rim tells the height."""
    hidden = [(k, f) for k, f in captures.items() if k[2] == 29 and check_frame(f, CFG).floor_offset is None
              and not np.isnan(check_frame(f, CFG).rim_agreement)]
    assert hidden
    for _, f in hidden:
        with pytest.raises(FrameGuardError, match="rim pixels agree"):
            check_frame(DepthFrame(f.depth, f.K, _up(f.T_world_cam, 0.05)), CFG)


def test_the_picker_refuses_before_merging(scene):
    frame = load_frame_dir(scene, CFG.bin)
    with Picker.from_config(CFG, get_part("rect")) as picker:
        with pytest.raises(FrameGuardError, match="inverted"):
            picker.plan(DepthFrame(frame.depth, frame.K, np.linalg.inv(frame.T_world_cam)))
        assert len(picker.perceiver.points) == 0  # nothing was merged
        rnd = picker.plan(frame)
        assert 0 < rnd.timings["guard_s"] < 1.0


def _hand_written(folder: Path, frame: DepthFrame, K: np.ndarray, T: np.ndarray) -> Path:
    """A frame folder written by hand: a 16-bit PNG of millimetres and a camera.json."""
    from PIL import Image

    folder.mkdir(parents=True)
    Image.fromarray(np.rint(frame.depth * 1000).astype(np.uint16)).save(folder / "depth.png")
    (folder / "camera.json").write_text(json.dumps({"K": np.asarray(K).tolist(), "T_world_cam": T.tolist(),
                                                    "width": frame.width, "height": frame.height,
                                                    "depth_scale": 0.001}))
    return folder


def test_cli_refuses_hand_written_traps(scene, tmp_path, run_cli):
    frame = load_frame_dir(scene, CFG.bin)
    inv = _hand_written(tmp_path / "inv", frame, frame.K, np.linalg.inv(frame.T_world_cam))
    r = run_cli("plan", "--frame", str(inv), "--part", "rect")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.startswith("error: ") and "inverted" in r.stderr and str(inv) in r.stderr
    high = _hand_written(tmp_path / "high", frame, frame.K, _up(frame.T_world_cam, 0.05))
    r = run_cli("perceive", "--recorded", str(high), "--part", "rect")
    assert r.returncode == 2 and "Traceback" not in r.stderr and "too high" in r.stderr, r.stderr


def test_bag_from_rosbags_writer_with_a_rotated_tf_is_refused(scene, tmp_path, run_cli):
    pytest.importorskip("rosbags")
    import rosbags.rosbag2 as rb2
    from rosbags.typesys import Stores, get_typestore
    from scipy.spatial.transform import Rotation

    frame = load_frame_dir(scene, CFG.bin)
    T = _turn(frame.T_world_cam, 20, "z", True)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    Ty = ts.types
    stamp = Ty["builtin_interfaces/msg/Time"](sec=5, nanosec=0)
    hdr = Ty["std_msgs/msg/Header"](stamp=stamp, frame_id="cam_optical")
    z = np.rint(frame.depth * 1000).astype("<u2")
    img = Ty["sensor_msgs/msg/Image"](header=hdr, height=z.shape[0], width=z.shape[1], encoding="16UC1",
                                      is_bigendian=0, step=2 * z.shape[1],
                                      data=np.frombuffer(z.tobytes(), np.uint8))
    roi = Ty["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    info = Ty["sensor_msgs/msg/CameraInfo"](header=hdr, height=z.shape[0], width=z.shape[1],
                                            distortion_model="plumb_bob", d=np.zeros(5), k=frame.K.ravel(),
                                            r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0,
                                            roi=roi)
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    tr = Ty["geometry_msgs/msg/Transform"](translation=Ty["geometry_msgs/msg/Vector3"](*map(float, T[:3, 3])),
                                           rotation=Ty["geometry_msgs/msg/Quaternion"](*map(float, q)))
    tf = Ty["tf2_msgs/msg/TFMessage"](transforms=[Ty["geometry_msgs/msg/TransformStamped"](
        header=Ty["std_msgs/msg/Header"](stamp=stamp, frame_id="world"), child_frame_id="cam_optical",
        transform=tr)])
    with rb2.Writer(tmp_path / "bag", version=9) as w:
        ci = w.add_connection("/cam/depth", "sensor_msgs/msg/Image", typestore=ts)
        cj = w.add_connection("/cam/info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        ck = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        w.write(ck, 1, ts.serialize_cdr(tf, "tf2_msgs/msg/TFMessage"))
        w.write(cj, 2, ts.serialize_cdr(info, "sensor_msgs/msg/CameraInfo"))
        w.write(ci, 3, ts.serialize_cdr(img, "sensor_msgs/msg/Image"))
    r = run_cli("plan", "--bag", str(tmp_path / "bag"), "--part", "rect")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "rotated about the vertical" in r.stderr and "image 0" in r.stderr


def test_the_check_is_cheap_and_measures_a_look_at_pose():
    frame = floor_frame(CFG, w=640, h=480, eye=(0.02, -0.03, 0.5))
    chk = check_frame(frame, CFG)
    assert chk.footprint_in_view == 1.0 and abs(chk.floor_offset) < 1e-6 and chk.pixels > 1000
    T = look_at(np.array([0.02, -0.03, 0.5]), np.zeros(3))
    np.testing.assert_allclose(frame.T_world_cam, T)


def _pose_error(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(m, deg) between two poses."""
    R = A[:3, :3].T @ B[:3, :3]
    return (float(np.linalg.norm(A[:3, 3] - B[:3, 3])),
            float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))))


def test_localise_brings_a_drifted_camera_pose_back_reports_it_and_refuses_beyond_its_bound(scene):
    """A hand-eye calibration 6 mm and 1 deg off passes the guard and shifts every grasp; with
    bin.localise the pose is refined from the bin's floor, walls and rim, the correction reported,
    and the Picker plans on the corrected frame. Beyond the bound the frame is refused; a wrong
    pose still gets the guard's own cause."""
    from binpick.geometry import make_pose, rotation_from_euler
    from binpick.io.plan import round_json
    from binpick.perception.guard import guard_frame

    frame = load_frame_dir(scene, CFG.bin)
    drift = make_pose(rotation_from_euler("z", [np.radians(1.0)]))
    drift[:3, 3] = [0.004, -0.003, 0.003]
    drifted = DepthFrame(frame.depth, frame.K, drift @ frame.T_world_cam)
    same, _, none = guard_frame(drifted, CFG)  # off by default: the drift goes through unchanged
    assert none is None and same is drifted and _pose_error(drifted.T_world_cam, frame.T_world_cam)[0] > 0.005
    on = replace(CFG, **{"bin.localise": True})
    fixed, _, fix = guard_frame(drifted, on)
    t_err, r_err = _pose_error(fixed.T_world_cam, frame.T_world_cam)
    assert t_err < 0.002 and r_err < 0.3, (t_err, r_err)
    assert fix is not None and 4 < fix.shift_mm < 9 and 0.7 < fix.turn_deg < 1.3 and fix.points > 500
    _, _, none_needed = guard_frame(frame, on)  # the true pose is left as it is
    assert none_needed is not None and none_needed.shift_mm < 1.5 and none_needed.turn_deg < 0.2
    with pytest.raises(FrameGuardError, match=r"bin\.localise: .* beyond bin\.localise_max_shift \(2 mm\)"):
        guard_frame(drifted, replace(on, **{"bin.localise_max_shift": 0.002}))
    with pytest.raises(FrameGuardError, match="too high"):
        guard_frame(DepthFrame(frame.depth, frame.K, _up(frame.T_world_cam, 0.05)), on)
    with Picker.from_config(on, get_part("rect")) as picker:
        rnd = picker.plan(drifted)
    assert rnd.bin_correction is not None
    np.testing.assert_allclose(rnd.frame.T_world_cam, fixed.T_world_cam, atol=1e-9)
    doc = round_json(rnd, on)
    assert doc["bin_correction"]["shift_mm"] == pytest.approx(fix.shift_mm, abs=1e-3)
    np.testing.assert_allclose(doc["T_world_cam"], fixed.T_world_cam, atol=1e-9)
