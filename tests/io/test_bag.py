"""ROS 2 bags: written by ``binpick scene --bag``, read back in both storages; bad bags refused."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import floor_frame

pytest.importorskip("rosbags")

from binpick.config import Config
from binpick.errors import DataError, DepthError, MissingExtraError
from binpick.io.bag import INFO, read_bag, read_camera_pose, write_bag
from binpick.types import DepthFrame

CFG = Config()


def _mm_frame(**kw) -> DepthFrame:
    f = floor_frame(CFG, **kw)
    return DepthFrame((np.rint(f.depth * 1000) / 1000).astype(np.float32), f.K, f.T_world_cam)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_frames_round_trip_in_order(tmp_path, storage):
    a, b = _mm_frame(), _mm_frame(eye=(0.1, 0.05, 0.55))
    write_bag(tmp_path / "b", [a, b], storage=storage)
    got = read_bag(tmp_path / "b")
    assert len(got.frames) == 2 and got.pose_source == "/tf" and got.stamps[0] < got.stamps[1]
    for want, have in zip((a, b), got.frames, strict=True):
        np.testing.assert_allclose(have.depth, want.depth, atol=1e-6)
        np.testing.assert_allclose(have.T_world_cam, want.T_world_cam, atol=1e-9)
        np.testing.assert_array_equal(have.K, want.K)


def test_camera_pose_file_replaces_tf(tmp_path):
    f = _mm_frame()
    write_bag(tmp_path / "b", [f], with_tf=False)
    with pytest.raises(DataError, match="--camera-pose"):
        read_bag(tmp_path / "b")
    T = f.T_world_cam.copy()
    T[0, 3] += 0.01
    (tmp_path / "pose.json").write_text(json.dumps({"T_world_cam": T.tolist()}))
    got = read_bag(tmp_path / "b", camera_pose=read_camera_pose(tmp_path / "pose.json"))
    np.testing.assert_array_equal(got.frames[0].T_world_cam, T)
    assert got.pose_source == "--camera-pose"
    bad = T.copy()
    bad[:3, :3] *= 2
    with pytest.raises(DepthError, match="not a rigid transform"):
        read_bag(tmp_path / "b", camera_pose=bad)


def test_32fc1_metres_with_nan_as_invalid(tmp_path):
    """A hand-made 32FC1 bag (what most ROS drivers publish): NaN is invalid (REP 118)."""
    import rosbags.rosbag2 as rb2
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    f = floor_frame(CFG)
    z = f.depth.copy()
    z[0, :5] = np.nan
    Ty = ts.types
    hdr = Ty["std_msgs/msg/Header"](stamp=Ty["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="cam")
    img = Ty["sensor_msgs/msg/Image"](header=hdr, height=z.shape[0], width=z.shape[1], encoding="32FC1",
                                      is_bigendian=0, step=4 * z.shape[1],
                                      data=np.frombuffer(z.astype("<f4").tobytes(), np.uint8))
    roi = Ty["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    info = Ty[INFO](header=hdr, height=z.shape[0], width=z.shape[1], distortion_model="", d=np.zeros(0),
                    k=f.K.ravel(), r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0, roi=roi)
    with rb2.Writer(tmp_path / "f", version=9) as w:
        ci = w.add_connection("/d/image", "sensor_msgs/msg/Image", typestore=ts)
        cj = w.add_connection("/d/info", INFO, typestore=ts)
        ck = w.add_connection("/d/other", "sensor_msgs/msg/Image", typestore=ts)
        w.write(cj, 1, ts.serialize_cdr(info, INFO))
        w.write(ci, 2, ts.serialize_cdr(img, "sensor_msgs/msg/Image"))
        w.write(ck, 3, ts.serialize_cdr(img, "sensor_msgs/msg/Image"))
    with pytest.raises(DataError, match="--depth-topic"):  # two image topics: which one?
        read_bag(tmp_path / "f", camera_pose=f.T_world_cam)
    with pytest.raises(DataError, match="has no topic"):
        read_bag(tmp_path / "f", depth_topic="/nope", camera_pose=f.T_world_cam)
    got = read_bag(tmp_path / "f", depth_topic="/d/image", camera_pose=f.T_world_cam).frames[0]
    assert np.all(got.depth[0, :5] == 0)
    np.testing.assert_array_equal(got.depth[1:], f.depth[1:])


def test_bad_bags(tmp_path, monkeypatch):
    with pytest.raises(DataError, match="bag not found"):
        read_bag(tmp_path / "none")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match=r"metadata\.yaml"):
        read_bag(tmp_path / "empty")
    write_bag(tmp_path / "b", [_mm_frame()])
    with pytest.raises(DataError, match="exists already"):
        write_bag(tmp_path / "b", [_mm_frame()])
    with pytest.raises(DataError, match="no chain from 'bin'"):
        read_bag(tmp_path / "b", world_frame="bin")
    monkeypatch.setitem(__import__("sys").modules, "rosbags", None)
    with pytest.raises(MissingExtraError, match=r"binpick\[ros\]"):
        read_bag(tmp_path / "b")


def test_scene_bag_cli(run_cli, tmp_path):
    r = run_cli("scene", "--bag", str(tmp_path / "bag"), "--bag-storage", "sqlite3", "--count", "2",
                "--layout", "flat", "--json")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "bag" / "bag.db3").is_file() and json.loads(r.stdout.splitlines()[-1])["parts"] == 2
    got = read_bag(tmp_path / "bag")
    assert len(got.frames) == 1 and 0.5 < np.median(got.frames[0].depth[got.frames[0].depth > 0]) < 0.7
    r = run_cli("scene", "--bag", str(tmp_path / "bag"))
    assert r.returncode == 2 and "exists already" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("scene")
    assert r.returncode == 2 and "--out DIR and/or --bag" in r.stderr


def test_image_encodings():
    from types import SimpleNamespace

    from binpick.io.bag import image_to_depth

    mm = np.array([[600, 0], [601, 65535]], dtype=">u2")
    big = SimpleNamespace(encoding="16UC1", height=2, width=2, step=4, is_bigendian=1,
                          data=np.frombuffer(mm.tobytes(), np.uint8))
    np.testing.assert_allclose(image_to_depth(big), [[0.6, 0], [0.601, 65.535]], rtol=1e-6)
    rows = np.array([[0.5, np.inf, 9], [np.nan, 0.7, 9]], "<f4")
    padded = SimpleNamespace(encoding="32FC1", height=2, width=2, step=12, is_bigendian=0,
                             data=np.frombuffer(rows.tobytes(), np.uint8))
    np.testing.assert_allclose(image_to_depth(padded), [[0.5, 0], [0, 0.7]], rtol=1e-6)  # row padding
    negative = SimpleNamespace(**{**vars(padded), "data": np.frombuffer(
        np.array([[0.5, -1, 9], [0.6, 0.7, 9]], "<f4").tobytes(), np.uint8)})
    with pytest.raises(DepthError, match="negative values"):  # the rule of NPY and TIFF too
        image_to_depth(negative)
    with pytest.raises(DepthError, match="'rgb8' is not supported"):
        image_to_depth(SimpleNamespace(encoding="rgb8", height=2, width=2, step=6, is_bigendian=0,
                                       data=np.zeros(12, np.uint8)))
    with pytest.raises(DepthError, match="holds only 6 bytes"):
        image_to_depth(SimpleNamespace(encoding="16UC1", height=2, width=2, step=4, is_bigendian=0,
                                       data=np.zeros(6, np.uint8)))


def _hand_bag(path, frame, tfs, image_ns=1_000_000_000, d=(), model="", info=True, compressed=False):
    """A bag written with rosbags' own writer: ``tfs`` = [(stamp ns, T_world_cam)] on /tf, one 16UC1
    image (or a CompressedImage) at ``image_ns`` and its CameraInfo with distortion ``d``."""
    import rosbags.rosbag2 as rb2
    from rosbags.typesys import Stores, get_typestore
    from scipy.spatial.transform import Rotation

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Ty = ts.types

    def header(t, frame_id):
        return Ty["std_msgs/msg/Header"](stamp=Ty["builtin_interfaces/msg/Time"](sec=t // 10**9,
                                                                                 nanosec=t % 10**9),
                                         frame_id=frame_id)

    z = np.rint(frame.depth * 1000).astype("<u2")
    with rb2.Writer(path, version=9) as w:
        ctf = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=ts)
        for t, T in tfs:
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            tr = Ty["geometry_msgs/msg/Transform"](
                translation=Ty["geometry_msgs/msg/Vector3"](*map(float, T[:3, 3])),
                rotation=Ty["geometry_msgs/msg/Quaternion"](*map(float, q)))
            msg = Ty["tf2_msgs/msg/TFMessage"](transforms=[Ty["geometry_msgs/msg/TransformStamped"](
                header=header(t, "world"), child_frame_id="cam_optical", transform=tr)])
            w.write(ctf, t, ts.serialize_cdr(msg, "tf2_msgs/msg/TFMessage"))
        hdr = header(image_ns, "cam_optical")
        if compressed:
            ci = w.add_connection("/cam/depth/compressedDepth", "sensor_msgs/msg/CompressedImage",
                                  typestore=ts)
            img = Ty["sensor_msgs/msg/CompressedImage"](header=hdr, format="16UC1; compressedDepth png",
                                                        data=np.zeros(10, np.uint8))
            w.write(ci, image_ns, ts.serialize_cdr(img, "sensor_msgs/msg/CompressedImage"))
        else:
            ci = w.add_connection("/cam/depth", "sensor_msgs/msg/Image", typestore=ts)
            img = Ty["sensor_msgs/msg/Image"](header=hdr, height=z.shape[0], width=z.shape[1],
                                              encoding="16UC1", is_bigendian=0, step=2 * z.shape[1],
                                              data=np.frombuffer(z.tobytes(), np.uint8))
            w.write(ci, image_ns, ts.serialize_cdr(img, "sensor_msgs/msg/Image"))
        if info:
            cj = w.add_connection("/cam/info", INFO, typestore=ts)
            roi = Ty["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                         do_rectify=False)
            msg = Ty[INFO](header=hdr, height=z.shape[0], width=z.shape[1], distortion_model=model,
                           d=np.asarray(d, dtype=np.float64), k=frame.K.ravel(), r=np.eye(3).ravel(),
                           p=np.zeros(12), binning_x=0, binning_y=0, roi=roi)
            w.write(cj, image_ns, ts.serialize_cdr(msg, INFO))
    return path


def test_distortion_is_refused_not_ignored(tmp_path):
    f = _mm_frame()
    T = [(1_000_000_000, f.T_world_cam)]
    read_bag(_hand_bag(tmp_path / "zero", f, T, d=np.zeros(5), model="plumb_bob"))  # zero D: fine
    with pytest.raises(DepthError, match=r"D \(plumb_bob\) = \[0\.1, .* are not zero.*does not undistort"):
        read_bag(_hand_bag(tmp_path / "pb", f, T, d=[0.1, -0.05, 0, 0, 0.01], model="plumb_bob"))
    with pytest.raises(DepthError, match=r"rational_polynomial.*not zero"):
        read_bag(_hand_bag(tmp_path / "rp", f, T, d=[0.1] + [0.0] * 7, model="rational_polynomial"))
    from binpick.io.frames import load_frame_dir, write_frame_dir

    d = write_frame_dir(f, tmp_path / "frame")
    cam = json.loads((d / "camera.json").read_text())
    (d / "camera.json").write_text(json.dumps({**cam, "D": [0, 0, 0, 0, 0], "distortion_model": "plumb_bob"}))
    load_frame_dir(d, CFG.bin)
    (d / "camera.json").write_text(json.dumps({**cam, "D": [0.02, 0, 0, 0, 0],
                                               "distortion_model": "plumb_bob"}))
    with pytest.raises(DepthError, match="not zero"):
        load_frame_dir(d, CFG.bin)


def test_tf_is_interpolated_and_an_old_transform_refused(tmp_path):
    from scipy.spatial.transform import Rotation

    from binpick.geometry import make_pose

    f = _mm_frame()
    T0 = f.T_world_cam
    T1 = make_pose(Rotation.from_euler("z", 10, degrees=True).as_matrix()) @ T0
    T1[:3, 3] += [0.02, 0.0, 0.0]
    got = read_bag(_hand_bag(tmp_path / "mid", f, [(900_000_000, T0), (1_100_000_000, T1)]))  # image at 1 s
    T = got.frames[0].T_world_cam
    half = Rotation.from_matrix(T0[:3, :3]).inv() * Rotation.from_matrix(T[:3, :3])
    full = Rotation.from_matrix(T0[:3, :3]).inv() * Rotation.from_matrix(T1[:3, :3])
    assert half.magnitude() == pytest.approx(full.magnitude() / 2, abs=1e-6)  # Slerp, half way
    np.testing.assert_allclose(T[:3, 3], (T0[:3, 3] + T1[:3, 3]) / 2, atol=1e-9)
    old = _hand_bag(tmp_path / "old", f, [(1_000_000_000, T0)], image_ns=4_000_000_000)  # 3 s older only
    with pytest.raises(DataError, match=r"3\.000 s older than the image, more than io\.tf_max_age \(0\.05"):
        read_bag(old)
    read_bag(old, tf_max_age=5.0)  # the limit is the config's
    assert CFG.io.tf_max_age == 0.05


def test_bags_without_camera_info_or_with_compressed_depth_say_what_is_missing(tmp_path):
    f = _mm_frame()
    T = [(1_000_000_000, f.T_world_cam)]
    with pytest.raises(DataError, match="has no sensor_msgs/msg/CameraInfo topic: binpick needs") as exc:
        read_bag(_hand_bag(tmp_path / "noinfo", f, T, info=False))
    assert "--info-topic" not in str(exc.value)
    with pytest.raises(DataError, match=r"compressed .* which binpick does not decode") as exc:
        read_bag(_hand_bag(tmp_path / "packed", f, T, compressed=True))
    assert "--depth-topic" not in str(exc.value)


def test_images_are_chosen_by_index_or_time(tmp_path, run_cli):
    from binpick.io.bag import select_frames

    frames = [_mm_frame(), _mm_frame(eye=(0.1, 0.05, 0.55)), _mm_frame(eye=(-0.05, 0.02, 0.6))]
    got = read_bag(write_bag(tmp_path / "b", frames))  # stamps 1.0, 1.1, 1.2 s
    one = select_frames(got, index=[2])
    assert len(one.frames) == 1 and one.frames[0] is got.frames[2]
    assert [f is g for f, g in zip(select_frames(got, index=[1, 0]).frames, got.frames[1::-1], strict=True)]
    assert select_frames(got, at=1.09).frames[0] is got.frames[1]
    assert select_frames(got).frames == got.frames
    with pytest.raises(DataError, match=r"--index 3: the bag has 3 images"):
        select_frames(got, index=[3])
    with pytest.raises(DataError, match=r"no image within 1 s; the bag's 3 images span 1\.000 \.\. 1\.200"):
        select_frames(got, at=7.0)
    r = run_cli("plan", "--bag", str(tmp_path / "b"), "--index", "5")
    assert r.returncode == 2 and "--index 5: the bag has 3 images" in r.stderr


@pytest.mark.parametrize("organised", [True, False])
def test_pointcloud2_bag_becomes_the_depth_image(tmp_path, organised):
    """A 3-D camera that only publishes clouds: PointCloud2 (x, y, z float32 and a padding field) in
    the optical frame, written with rosbags' own writer, with CameraInfo and /tf."""
    import rosbags.rosbag2 as rb2
    from rosbags.typesys import Stores, get_typestore
    from scipy.spatial.transform import Rotation

    f = floor_frame(CFG)
    h, w = f.depth.shape
    v, u = np.mgrid[0:h, 0:w]
    z = f.depth.astype(np.float64)
    P = np.stack([(u - f.K[0, 2]) / f.K[0, 0] * z, (v - f.K[1, 2]) / f.K[1, 1] * z, z], -1).reshape(-1, 3)
    P[z.ravel() == 0] = np.nan  # no return: NaN, as drivers publish organised clouds
    if not organised:
        P = P[np.isfinite(P[:, 2])][::-1]
    rec = np.zeros((len(P), 4), "<f4")  # x, y, z, rgb (ignored)
    rec[:, :3] = P
    ts = get_typestore(Stores.ROS2_HUMBLE)
    Ty = ts.types
    hdr = Ty["std_msgs/msg/Header"](stamp=Ty["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="cam")
    fields = [Ty["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1)
              for i, n in enumerate(("x", "y", "z", "rgb"))]
    rows, cols = (h, w) if organised else (1, len(P))
    cloud = Ty["sensor_msgs/msg/PointCloud2"](header=hdr, height=rows, width=cols, fields=fields,
                                              is_bigendian=False, point_step=16, row_step=16 * cols,
                                              data=np.frombuffer(rec.tobytes(), np.uint8),
                                              is_dense=not organised)
    roi = Ty["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    info = Ty[INFO](header=hdr, height=h, width=w, distortion_model="plumb_bob", d=np.zeros(5), k=f.K.ravel(),
                    r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0, roi=roi)
    T = f.T_world_cam
    tr = Ty["geometry_msgs/msg/Transform"](
        translation=Ty["geometry_msgs/msg/Vector3"](*map(float, T[:3, 3])),
        rotation=Ty["geometry_msgs/msg/Quaternion"](*map(float, Rotation.from_matrix(T[:3, :3]).as_quat())))
    tf = Ty["tf2_msgs/msg/TFMessage"](transforms=[Ty["geometry_msgs/msg/TransformStamped"](
        header=Ty["std_msgs/msg/Header"](stamp=hdr.stamp, frame_id="world"), child_frame_id="cam",
        transform=tr)])
    with rb2.Writer(tmp_path / "c", version=9) as wr:
        cc = wr.add_connection("/cam/points", "sensor_msgs/msg/PointCloud2", typestore=ts)
        ci = wr.add_connection("/cam/info", INFO, typestore=ts)
        ct = wr.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        wr.write(ct, 1, ts.serialize_cdr(tf, "tf2_msgs/msg/TFMessage"))
        wr.write(ci, 2, ts.serialize_cdr(info, INFO))
        wr.write(cc, 3, ts.serialize_cdr(cloud, "sensor_msgs/msg/PointCloud2"))
    got = read_bag(tmp_path / "c")
    assert got.depth_topic == "/cam/points"
    fr = got.frames[0]
    np.testing.assert_allclose(fr.T_world_cam, T, atol=1e-9)
    np.testing.assert_allclose(fr.depth, f.depth, atol=1e-6)  # every pixel back where it came from
