"""Read one image of a BOP scene as a :class:`~binpick.types.DepthFrame` (planner side).

``root`` is a BOP dataset folder (scenes under ``test/``, ``val/`` or ``train/``, e.g. what
``binpick export-bop`` writes) or one split folder itself. From ``SCENE/scene_camera.json``
entry ``im_id``: ``cam_K`` and ``depth_scale`` (depth png counts x depth_scale = millimetres);
the camera pose from ``cam_R_w2c`` / ``cam_t_w2c`` (mm; the world must be the bin's frame:
centre of the inner floor, z up) or, without them, ``camera_pose``. The depth image is
``SCENE/depth/IM.png`` (or ``.tif``). Ground truth (``scene_gt*.json``) is never read here.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from binpick.config import BinConfig
from binpick.errors import DataError, DepthError
from binpick.types import DepthFrame, FloatArray

SPLITS = ("test", "val", "train")


def scene_folder(root: str | Path, scene_id: int) -> Path:
    """The folder of scene ``scene_id`` under ``root`` (a dataset or split folder)."""
    r = Path(root)
    if not r.is_dir():
        raise DataError(f"BOP folder not found: {r}")
    name = f"{scene_id:06d}"
    for cand in [r / name, *(r / s / name for s in SPLITS)]:
        if (cand / "scene_camera.json").is_file():
            return cand
    have = sorted(p.parent.name + "/" + p.name for s in SPLITS for p in (r / s).glob("[0-9]" * 6))
    raise DataError(f"{r} has no BOP scene {name} with a scene_camera.json"
                    + (f" (scenes: {', '.join(have[:10])})" if have else ""))


def load_bop_frame(root: str | Path, scene_id: int, im_id: int, camera_pose: FloatArray | None = None,
                   bin_cfg: BinConfig | None = None) -> DepthFrame:
    """Image ``im_id`` of scene ``scene_id`` as a validated frame (module doc)."""
    from binpick.io.frames import check_against_bin, check_camera, check_depth, read_depth, rigid_pose
    from binpick.perception.cloud import validate_frame

    if scene_id < 0 or im_id < 0:
        raise DataError(f"--scene-id and --im-id must be >= 0 (got {scene_id}, {im_id})")
    d = scene_folder(root, scene_id)
    path = d / "scene_camera.json"
    try:
        cams = json.loads(path.read_text())
        cam = cams[str(im_id)]
        K = np.asarray(cam["cam_K"], dtype=np.float64).reshape(3, 3)
        scale_mm = float(cam.get("depth_scale", 1.0))
        T: FloatArray
        if camera_pose is not None:
            T = np.asarray(camera_pose, dtype=np.float64)
        elif "cam_R_w2c" in cam and "cam_t_w2c" in cam:
            T_cw = np.eye(4)
            T_cw[:3, :3] = np.asarray(cam["cam_R_w2c"], dtype=np.float64).reshape(3, 3)
            T_cw[:3, 3] = np.asarray(cam["cam_t_w2c"], dtype=np.float64).reshape(3) / 1000.0
            T = np.asarray(np.linalg.inv(T_cw), dtype=np.float64)
        else:
            raise DataError(f"{path} entry {im_id} has no cam_R_w2c / cam_t_w2c: give --camera-pose "
                            "FILE.json")
    except KeyError as exc:
        known = ", ".join(sorted(cams, key=lambda s: int(s) if s.isdigit() else 0)[:10]) \
            if isinstance(cams, dict) else ""
        raise DataError(f"{path} has no {exc} (image ids: {known})") from None
    except (ValueError, TypeError, AttributeError) as exc:
        raise DataError(f"{path} is not a BOP scene_camera file: {exc}") from None
    if not scale_mm > 0:
        raise DepthError(f"{path}: depth_scale must be positive millimetres per count (got {scale_mm})")
    found = [d / "depth" / f"{im_id:06d}{s}" for s in (".png", ".tif", ".tiff")]
    found = [p for p in found if p.is_file()]
    if not found:
        raise DataError(f"{d / 'depth'} has no {im_id:06d}.png")
    depth = read_depth(found[0], scale_mm / 1000.0)
    check_camera(K, T, depth.shape[1], depth.shape[0], f"{path} entry {im_id}")
    frame = DepthFrame(depth, K, rigid_pose(T))  # cam_R_w2c is printed with few decimals
    if bin_cfg is not None:
        check_depth(depth, str(found[0]))
    validate_frame(frame, np.inf if bin_cfg is not None else 20.0)
    if bin_cfg is not None:
        check_against_bin(frame, bin_cfg, str(found[0]))
    return frame
