"""ROS 2 bags (sqlite3 or MCAP storage) of a depth camera, read and written without ROS.

Uses the pure-Python ``rosbags`` package (optional extra ``binpick[ros]``).

Reading (:func:`read_bag`): every ``sensor_msgs/msg/Image`` on the depth topic becomes one
:class:`~binpick.types.DepthFrame`, in the bag's order, with the newest
``sensor_msgs/msg/CameraInfo`` of the info topic (the one at or before the image, else the first).
A ``sensor_msgs/msg/PointCloud2`` topic (organised or not, x/y/z float fields, in the camera's
optical frame, as 3-D cameras that only give clouds publish it) is used the same way when the bag
has no Image topic: each cloud becomes the depth image it makes through the CameraInfo's ``K``:

* ``16UC1`` (and ``mono16``): millimetres, 0 = invalid; ``32FC1``: metres, NaN/inf/0 = invalid
  (REP 118) and mapped to 0; any other encoding is refused;
* ``K`` from ``CameraInfo.k``; the image must have the size ``CameraInfo`` states;
* ``CameraInfo.d`` must be all zero (binpick does not undistort: :func:`~binpick.io.frames.check_distortion`);
* the camera pose: ``camera_pose`` (a hand-eye result, ``T_world_cam`` 4x4) or, without it, the
  bag's ``/tf`` and ``/tf_static``: the chain from ``world_frame`` to the image's
  ``header.frame_id``, which must be an optical frame (OpenCV axes: z forward, x right, y down).
  A /tf edge is interpolated between the transforms just before and after the image's stamp
  (Slerp for the rotation); with transforms on one side only, the nearest must lie within
  ``tf_max_age`` of the stamp.

A topic left as None is found by type when the bag has exactly one of it.

Writing (:func:`write_bag`): frames as ``16UC1`` images with their ``CameraInfo`` and one
``/tf_static`` transform ``world_frame`` -> ``camera_optical_frame`` per distinct pose on
``/tf`` (what ``binpick scene --bag`` writes).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from binpick.config import Config
from binpick.errors import BinPickError, DataError, DepthError, require_extra
from binpick.types import DepthFrame, FloatArray

IMAGE = "sensor_msgs/msg/Image"
INFO = "sensor_msgs/msg/CameraInfo"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CLOUD = "sensor_msgs/msg/PointCloud2"
TF = "tf2_msgs/msg/TFMessage"
DEPTH_TOPIC = "/camera/depth/image_raw"
INFO_TOPIC = "/camera/depth/camera_info"
CAMERA_FRAME = "camera_depth_optical_frame"
WORLD_FRAME = "world"


def _rosbags() -> Any:
    require_extra("rosbags", "ros")
    import rosbags.rosbag2 as rb2
    from rosbags.typesys import Stores, get_typestore

    return rb2, get_typestore(Stores.ROS2_HUMBLE)


@dataclass(frozen=True)
class BagFrames:
    """What a bag held: frames in order, their stamps (ns), the topics and the pose's source."""

    frames: tuple[DepthFrame, ...]
    stamps: tuple[int, ...]
    depth_topic: str
    info_topic: str
    pose_source: str


def _pick_topic(topics: dict[str, str], msgtype: str, given: str | None, flag: str, path: Path) -> str:
    if given is not None:
        if given not in topics:
            raise DataError(f"bag {path} has no topic {given!r} ({flag}); its topics: "
                            f"{', '.join(f'{t} [{m}]' for t, m in sorted(topics.items()))}")
        if topics[given] != msgtype and not (msgtype == IMAGE and topics[given] == CLOUD):
            raise DataError(f"bag {path}: topic {given!r} carries {topics[given]}, not {msgtype} ({flag})")
        return given
    found = sorted(t for t, m in topics.items() if m == msgtype)
    if not found and msgtype == IMAGE:  # a 3-D camera that publishes clouds only
        found = sorted(t for t, m in topics.items() if m == CLOUD)
    if not found and msgtype == INFO:
        raise DataError(f"bag {path} has no {INFO} topic: binpick needs the depth camera's CameraInfo (K "
                        "and the image size) recorded with the images (e.g. /camera/depth/camera_info)")
    if not found and msgtype == IMAGE:
        packed = sorted(t for t, m in topics.items() if m == COMPRESSED)
        if packed:
            raise DataError(f"bag {path} holds its images compressed ({COMPRESSED} on {', '.join(packed)}, "
                            "e.g. compressedDepth), which binpick does not decode: record the raw depth "
                            f"topic ({IMAGE}, 16UC1 or 32FC1), or republish it raw (image_transport "
                            "republish compressedDepth raw)")
        raise DataError(f"bag {path} has no {IMAGE} or {CLOUD} topic: there is no depth to plan on")
    if len(found) != 1:
        what = "no" if not found else f"{len(found)} ({', '.join(found)})"
        raise DataError(f"bag {path} has {what} {msgtype} topics: choose one with {flag}")
    return found[0]


def image_to_depth(msg: Any, source: str = "image") -> NDArray[np.float32]:
    """``sensor_msgs/Image`` (16UC1 mm or 32FC1 m) -> ``(H, W) float32`` metres, 0 = invalid."""
    enc = str(msg.encoding).upper()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    raw = np.asarray(msg.data, dtype=np.uint8)
    dtype: np.dtype[Any]
    if enc in ("16UC1", "MONO16"):
        dtype, size = np.dtype(">u2" if msg.is_bigendian else "<u2"), 2
    elif enc == "32FC1":
        dtype, size = np.dtype(">f4" if msg.is_bigendian else "<f4"), 4
    else:
        raise DepthError(f"{source}: depth encoding {msg.encoding!r} is not supported: use 16UC1 "
                         "(millimetres) or 32FC1 (metres)")
    if h < 2 or w < 2 or step < w * size or raw.size < h * step:
        raise DepthError(f"{source}: image of {w}x{h} with step {step} holds only {raw.size} bytes")
    rows = raw[: h * step].reshape(h, step)[:, : w * size]
    z = np.ascontiguousarray(rows).view(dtype).reshape(h, w).astype(np.float64)
    if size == 2:
        z = z * 0.001
        return z.astype(np.float32)
    from binpick.io.frames import float_depth

    return float_depth(z, source)  # REP 118: NaN / inf mark invalid pixels, as in NPY and TIFF


def cloud_points(msg: Any, source: str = "cloud") -> FloatArray:
    """The finite ``(N, 3)`` x, y, z of a ``sensor_msgs/PointCloud2`` (organised or not; float32 or
    float64 fields), in the message's frame."""
    fields = {str(f.name): f for f in msg.fields}
    if not all(n in fields for n in "xyz"):
        raise DepthError(f"{source}: the PointCloud2 has no x, y, z fields (got {', '.join(fields)})")
    kinds = {7: "f4", 8: "f8"}
    if any(int(fields[n].datatype) not in kinds for n in "xyz"):
        raise DepthError(f"{source}: the PointCloud2's x, y, z must be FLOAT32 or FLOAT64")
    n, step = int(msg.width) * int(msg.height), int(msg.point_step)
    raw = np.asarray(msg.data, dtype=np.uint8)
    rows, row_step = int(msg.height), int(msg.row_step)
    if rows > 1 and row_step > int(msg.width) * step and raw.size >= rows * row_step:  # rows padded
        raw = raw[: rows * row_step].reshape(rows, row_step)[:, : int(msg.width) * step]
    if step < 1 or raw.size < n * step:
        raise DepthError(f"{source}: a PointCloud2 of {n} points of {step} bytes holds only {raw.size} bytes")
    rec = np.ascontiguousarray(raw).reshape(-1)[: n * step].reshape(n, step)
    end = ">" if msg.is_bigendian else "<"
    cols = []
    for name in "xyz":
        f = fields[name]
        kind = kinds[int(f.datatype)]
        size = int(kind[1])
        at = int(f.offset)
        cols.append(np.ascontiguousarray(rec[:, at: at + size]).view(end + kind).ravel())
    P = np.stack(cols, axis=1).astype(np.float64)
    return P[np.all(np.isfinite(P), axis=1)]


def cloud_to_depth(msg: Any, K: FloatArray, width: int, height: int, source: str = "cloud"
                   ) -> NDArray[np.float32]:
    """A ``sensor_msgs/PointCloud2`` in the camera's optical frame -> the ``(height, width)`` depth
    image it makes through ``K`` (the nearest point per pixel; 0 where none)."""
    from binpick.io.frames import points_to_depth

    return points_to_depth(cloud_points(msg, source), K, width, height, source)


def depth_to_image(depth: NDArray[np.floating], typestore: Any, header: Any) -> Any:
    """``(H, W)`` metres -> a ``16UC1`` ``sensor_msgs/Image`` (millimetres, little endian)."""
    mm = np.clip(np.rint(np.asarray(depth, np.float64) * 1000.0), 0, 65535).astype("<u2")
    Image = typestore.types[IMAGE]
    h, w = mm.shape
    return Image(header=header, height=h, width=w, encoding="16UC1", is_bigendian=0, step=2 * w,
                 data=np.frombuffer(mm.tobytes(), dtype=np.uint8))


def _transform_matrix(tr: Any) -> FloatArray:
    T = np.eye(4)
    q = tr.rotation
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = [tr.translation.x, tr.translation.y, tr.translation.z]
    return T


class _TfTree:
    """Transforms parent -> child from /tf_static (always) and /tf (newest at or before a time)."""

    def __init__(self) -> None:
        self.static: dict[str, tuple[str, FloatArray]] = {}
        self.dynamic: dict[str, list[tuple[int, str, FloatArray]]] = {}

    def add(self, msg: Any, static: bool) -> None:
        for ts in msg.transforms:
            child, parent = str(ts.child_frame_id).lstrip("/"), str(ts.header.frame_id).lstrip("/")
            T = _transform_matrix(ts.transform)
            if static:
                self.static[child] = (parent, T)
            else:
                t = int(ts.header.stamp.sec) * 10**9 + int(ts.header.stamp.nanosec)
                self.dynamic.setdefault(child, []).append((t, parent, T))

    def __bool__(self) -> bool:
        return bool(self.static or self.dynamic)

    def _edge(self, child: str, t: int, max_age_ns: int) -> tuple[str, FloatArray] | None:
        """The transform parent -> ``child`` at ``t`` (ns): a static one, or the two /tf transforms
        around ``t`` interpolated (translation linearly, rotation by Slerp), as tf2 does. With
        transforms on one side only (tf2 would extrapolate) the nearest is used if it lies within
        ``max_age_ns`` of ``t``, else :class:`DataError`."""
        if child in self.static:
            return self.static[child]
        hist = self.dynamic.get(child)
        if not hist:
            return None
        before = [h for h in hist if h[0] <= t]
        after = [h for h in hist if h[0] >= t]
        a = max(before, key=lambda h: h[0]) if before else None
        b = min(after, key=lambda h: h[0]) if after else None
        near = min((h for h in (a, b) if h is not None), key=lambda h: abs(h[0] - t))
        bracketed = a is not None and b is not None and a[1] == b[1]
        if not bracketed and abs(near[0] - t) > max_age_ns:
            raise DataError(f"/tf: the transform {near[1]!r} -> {child!r} nearest the image is "
                            f"{abs(near[0] - t) / 1e9:.3f} s {'older' if near[0] < t else 'newer'} than the "
                            f"image, more than io.tf_max_age ({max_age_ns / 1e9:g} s): the arm may have "
                            "moved; record /tf with the images, or give --camera-pose FILE.json")
        if not bracketed or a is None or b is None or a[0] == b[0]:
            return near[1], near[2]
        from scipy.spatial.transform import Slerp

        w = (t - a[0]) / (b[0] - a[0])
        T = np.eye(4)
        both = Rotation.from_matrix(np.stack([a[2][:3, :3], b[2][:3, :3]]))
        T[:3, :3] = Slerp([0.0, 1.0], both)(w).as_matrix()
        T[:3, 3] = (1 - w) * a[2][:3, 3] + w * b[2][:3, 3]
        return a[1], T

    def lookup(self, world: str, frame: str, t: int, max_age_ns: int = 50_000_000) -> FloatArray | None:
        """``T_world_frame (4, 4)`` at time ``t`` (ns), or None when ``frame`` is not below ``world``
        (see :meth:`_edge` for ``max_age_ns``)."""
        T = np.eye(4)
        cur = frame.lstrip("/")
        for _ in range(64):
            if cur == world:
                return T
            edge = self._edge(cur, t, max_age_ns)
            if edge is None:
                return None
            cur, T = edge[0], edge[1] @ T
        return None


def read_bag(path: str | Path, depth_topic: str | None = None, info_topic: str | None = None,
             camera_pose: FloatArray | None = None, world_frame: str = WORLD_FRAME,
             tf_max_age: float = 0.05) -> BagFrames:
    """All depth frames of the ROS 2 bag at ``path`` (a bag folder, or its .db3/.mcap file);
    ``tf_max_age`` (s, ``io.tf_max_age``): a /tf transform farther from an image's stamp is refused."""
    from binpick.io.frames import check_camera, check_distortion, rigid_pose

    rb2, typestore = _rosbags()
    p = Path(path)
    if p.is_file() and (p.parent / "metadata.yaml").is_file():
        p = p.parent
    if not p.exists():
        raise DataError(f"bag not found: {p}")
    if not (p / "metadata.yaml").is_file():
        raise DataError(f"{p} is not a ROS 2 bag folder (no metadata.yaml)")
    try:
        reader = rb2.Reader(p)
        reader.open()
    except Exception as exc:  # rosbags raises its own errors for unreadable bags
        raise DataError(f"cannot read the bag {p}: {type(exc).__name__}: {exc}") from None
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        dtopic = _pick_topic(topics, IMAGE, depth_topic, "--depth-topic", p)
        itopic = _pick_topic(topics, INFO, info_topic, "--info-topic", p)
        want = [c for c in reader.connections if c.topic in (dtopic, itopic) or c.msgtype == TF]
        images: list[tuple[int, Any]] = []
        infos: list[tuple[int, Any]] = []
        tf = _TfTree()
        for con, stamp, data in reader.messages(connections=want):
            msg = typestore.deserialize_cdr(data, con.msgtype)
            if con.topic == dtopic:
                images.append((stamp, msg))
            elif con.topic == itopic:
                infos.append((stamp, msg))
            else:
                tf.add(msg, static=con.topic == "/tf_static")
    except DataError:
        raise
    except Exception as exc:
        raise DataError(f"cannot read the bag {p}: {type(exc).__name__}: {exc}") from None
    finally:
        reader.close()
    if not images:
        raise DataError(f"bag {p} has no messages on {dtopic}")
    if not infos:
        raise DataError(f"bag {p} has no messages on {itopic}")
    if camera_pose is None and not tf:
        raise DataError(f"bag {p} has no /tf or /tf_static: give the camera pose with "
                        "--camera-pose FILE.json")
    frames, stamps = [], []
    for k, (stamp, img) in enumerate(images):
        src = f"bag {p}, {dtopic} message {k}"
        older = [i for t, i in infos if t <= stamp]
        info = older[-1] if older else infos[0][1]
        K = np.asarray(info.k, dtype=np.float64).reshape(3, 3)
        cloud = topics[dtopic] == CLOUD
        if not cloud and (int(info.width), int(info.height)) != (int(img.width), int(img.height)):
            raise DepthError(f"{src}: the image is {img.width}x{img.height} but {itopic} says "
                             f"{info.width}x{info.height}")
        check_distortion(np.asarray(info.d), str(info.distortion_model), f"{src}: {itopic}")
        depth = (cloud_to_depth(img, K, int(info.width), int(info.height), src) if cloud
                 else image_to_depth(img, src))
        if camera_pose is not None:
            T = np.asarray(camera_pose, dtype=np.float64)
        else:
            t_img = int(img.header.stamp.sec) * 10**9 + int(img.header.stamp.nanosec)
            try:
                found = tf.lookup(world_frame, str(img.header.frame_id), t_img, round(tf_max_age * 1e9))
            except DataError as exc:
                raise DataError(f"{src}: {exc}") from None
            if found is None:
                raise DataError(f"{src}: /tf has no chain from {world_frame!r} to the image frame "
                                f"{img.header.frame_id!r}: give --camera-pose FILE.json (or --world-frame)")
            T = found
        check_camera(K, T, depth.shape[1], depth.shape[0], src)
        frames.append(DepthFrame(depth, K, rigid_pose(T)))
        stamps.append(int(stamp))
    return BagFrames(tuple(frames), tuple(stamps), dtopic, itopic,
                     "--camera-pose" if camera_pose is not None else "/tf")


def select_frames(got: BagFrames, index: list[int] | None = None, at: float | None = None) -> BagFrames:
    """The images of ``got`` chosen by ``index`` (positions in the bag's order, ``--index``) or the
    one whose stamp is nearest ``at`` (seconds, the bag's clock, ``--at``); all of them when neither
    is given. DataError for an index out of range or a time more than 1 s from every image."""
    n = len(got.frames)
    if index is not None and at is not None:
        raise DataError("give --index or --at, not both")
    if at is not None:
        t = np.asarray(got.stamps, dtype=np.float64) / 1e9
        k = int(np.argmin(np.abs(t - at)))
        if abs(t[k] - at) > 1.0:
            raise DataError(f"--at {at:.3f}: no image within 1 s; the bag's {n} images span "
                            f"{t.min():.3f} .. {t.max():.3f} s")
        index = [k]
    if index is None:
        return got
    bad = [i for i in index if not 0 <= i < n]
    if bad:
        raise DataError(f"--index {bad[0]}: the bag has {n} images on {got.depth_topic} (0 .. {n - 1})")
    return BagFrames(tuple(got.frames[i] for i in index), tuple(got.stamps[i] for i in index),
                     got.depth_topic, got.info_topic, got.pose_source)


def write_bag(path: str | Path, frames: list[DepthFrame] | tuple[DepthFrame, ...],
              storage: Literal["sqlite3", "mcap"] = "mcap", depth_topic: str = DEPTH_TOPIC,
              info_topic: str = INFO_TOPIC, with_tf: bool = True, world_frame: str = WORLD_FRAME,
              start_ns: int = 1_000_000_000, period_ns: int = 100_000_000) -> Path:
    """Write ``frames`` as a ROS 2 bag folder at ``path`` (which must not exist yet)."""
    rb2, typestore = _rosbags()
    p = Path(path)
    if p.exists():
        raise DataError(f"--bag {p} exists already: a ROS 2 bag is a new folder")
    if storage not in ("sqlite3", "mcap"):
        raise DataError(f"bag storage must be sqlite3 or mcap (got {storage!r})")
    plugin = rb2.StoragePlugin.MCAP if storage == "mcap" else rb2.StoragePlugin.SQLITE3
    T_ = typestore.types
    p.parent.mkdir(parents=True, exist_ok=True)
    with rb2.Writer(p, version=9, storage_plugin=plugin) as writer:
        c_img = writer.add_connection(depth_topic, IMAGE, typestore=typestore)
        c_info = writer.add_connection(info_topic, INFO, typestore=typestore)
        c_tf = writer.add_connection("/tf", TF, typestore=typestore) if with_tf else None
        for k, f in enumerate(frames):
            t = start_ns + k * period_ns
            stamp = T_["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
            header = T_["std_msgs/msg/Header"](stamp=stamp, frame_id=CAMERA_FRAME)
            if c_tf is not None:
                q = Rotation.from_matrix(f.T_world_cam[:3, :3]).as_quat()
                tr = T_["geometry_msgs/msg/Transform"](
                    translation=T_["geometry_msgs/msg/Vector3"](*map(float, f.T_world_cam[:3, 3])),
                    rotation=T_["geometry_msgs/msg/Quaternion"](*map(float, q)))
                ts = T_["geometry_msgs/msg/TransformStamped"](
                    header=T_["std_msgs/msg/Header"](stamp=stamp, frame_id=world_frame),
                    child_frame_id=CAMERA_FRAME, transform=tr)
                writer.write(c_tf, t, typestore.serialize_cdr(T_[TF](transforms=[ts]), TF))
            K = np.asarray(f.K, dtype=np.float64)
            P = np.zeros((3, 4))
            P[:3, :3] = K
            info = T_[INFO](header=header, height=f.height, width=f.width, distortion_model="plumb_bob",
                            d=np.zeros(5), k=K.ravel(), r=np.eye(3).ravel(), p=P.ravel(), binning_x=0,
                            binning_y=0, roi=T_["sensor_msgs/msg/RegionOfInterest"](
                                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
            writer.write(c_info, t, typestore.serialize_cdr(info, INFO))
            writer.write(c_img, t, typestore.serialize_cdr(depth_to_image(f.depth, typestore, header), IMAGE))
    return p


def read_camera_pose(path: str | Path, cfg: Config | None = None) -> FloatArray:
    """``T_world_cam (4, 4)`` from a JSON file: ``{"T_world_cam": ...}`` or a bare pose, a 4x4 or 7
    numbers ``x, y, z, qx, qy, qz, qw``; or ``{"joints": [6], "T_flange_cam": ...}`` (the sensing
    arm's joint state and, optionally, the hand-eye transform; the pose from forward kinematics of
    ``cfg``'s robot): :func:`binpick.io.frames.camera_pose`."""
    import json

    from binpick.io.frames import camera_pose

    p = Path(path)
    if not p.is_file():
        raise DataError(f"camera pose file not found: {p}")
    try:
        doc = json.loads(p.read_text())
        T = camera_pose(doc, str(p), cfg)
    except ValueError as exc:
        raise DataError(f"{p} is not a camera pose file ({{\"T_world_cam\": 4x4}}): {exc}") from None
    except BinPickError as exc:
        raise DataError(str(exc)) from None
    if T.shape != (4, 4):
        raise DataError(f"{p}: T_world_cam must be 4x4 or 7 numbers (got shape {T.shape})")
    return T
