"""Capture a seeded scene and write it to a folder (``binpick scene``; the demo's first capture).

Files written (all in ``out``):

* ``depth.png``: ``uint16`` depth in millimetres, ``0`` = invalid (``depth_scale`` 0.001 m).
* ``camera.json``: ``K (3, 3)``, ``T_world_cam (4, 4)`` (OpenCV axes), ``width``, ``height``,
  ``depth_scale`` = 0.001 (metres per count).
* ``scene.json``: EVALUATION ONLY - the true part poses (``T_world_part``, 4x4 each, world frame),
  the bin's pose and inner size, and how the scene was made (part, seed, layout, count).
* ``view.png``: a picture for people: colour from the sensor's pose, a 3/4 view, and the noisy
  depth colourised (invalid pixels black).
* ``cloud.png`` (``with_cloud=True``): the depth back-projected to world points, seen from above
  and coloured by height, with the bin outline: checks ``K`` and ``T_world_cam`` by eye.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from binpick.config import Config
from binpick.errors import DataError, SceneError, SimulationError
from binpick.geometry import transform_points
from binpick.sim.sensor import SimDepthSensor, default_sensor_pose
from binpick.types import DepthFrame

if TYPE_CHECKING:
    from binpick.sim.world import SimWorld

DEPTH_SCALE = 0.001  # metres per count in depth.png


def depth_to_mm(depth: NDArray[np.floating]) -> NDArray[np.uint16]:
    """Depth ``(H, W)`` metres (0 = invalid) as ``uint16`` millimetres (0 = invalid, rounded)."""
    mm = np.rint(np.asarray(depth, dtype=np.float64) / DEPTH_SCALE)
    return np.clip(mm, 0, np.iinfo(np.uint16).max).astype(np.uint16)


def read_depth_png(path: str | Path) -> NDArray[np.float32]:
    """Read a ``depth.png`` back as ``(H, W) float32`` metres (0 = invalid)."""
    from PIL import Image

    with Image.open(path) as im:
        mm = np.array(im, dtype=np.uint16)
    return (mm.astype(np.float32) * np.float32(DEPTH_SCALE)).astype(np.float32)


def colorize_depth(depth: NDArray[np.floating], lo: float | None = None,
                   hi: float | None = None) -> NDArray[np.uint8]:
    """``(H, W, 3) uint8`` picture of a depth image (near = bright), invalid pixels black."""
    from matplotlib import colormaps

    z = np.asarray(depth, dtype=np.float64)
    ok = z > 0
    if not ok.any():
        return np.zeros((*z.shape, 3), dtype=np.uint8)
    lo = float(np.percentile(z[ok], 1)) if lo is None else lo
    hi = float(np.percentile(z[ok], 99)) if hi is None else hi
    t = np.clip((hi - z) / max(hi - lo, 1e-9), 0.0, 1.0)
    rgb = (colormaps["viridis"](t)[..., :3] * 255).astype(np.uint8)
    rgb[~ok] = 0
    return rgb


def _label(img: NDArray[np.uint8], text: str) -> NDArray[np.uint8]:
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    draw = ImageDraw.Draw(im)
    draw.rectangle((0, 0, 8 + 7 * len(text), 18), fill=(0, 0, 0))
    draw.text((4, 3), text, fill=(255, 255, 255))
    return np.asarray(im)


def view_picture(sensor: SimDepthSensor, frame: DepthFrame, cfg: Config) -> NDArray[np.uint8]:
    """``(H, 3 W, 3) uint8``: colour from the sensor pose | 3/4 view of the bin | noisy depth.

    Without EGL (``sensor.backend = 'raycast'`` on a machine without it) only the depth panel.
    """
    depth = colorize_depth(frame.depth)
    valid = 100.0 * float(np.mean(frame.depth > 0))
    depth = _label(depth, f"depth (near = bright), {valid:.1f}% valid")
    try:
        own = sensor.render_color(frame.T_world_cam)
        diag = float(np.linalg.norm(cfg.bin.inner_size))
        orbit = sensor.render_color(lookat=(0.0, 0.0, 0.02), distance=1.5 * diag, azimuth=-135.0,
                                    elevation=-40.0)
    except SimulationError:
        return depth
    return np.concatenate([_label(own, "colour, sensor pose"), _label(orbit, "3/4 view"), depth], axis=1)


def cloud_picture(frame: DepthFrame, cfg: Config, path: Path) -> None:
    """Save a top view of the back-projected depth (world x, y; colour = world z) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    v, u = np.nonzero(frame.depth > 0)
    z = frame.depth[v, u].astype(np.float64)
    K = frame.K
    P = np.column_stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])
    W = transform_points(frame.T_world_cam, P)
    lx, ly = cfg.bin.inner_size[0] / 2, cfg.bin.inner_size[1] / 2
    keep = (np.abs(W[:, 0]) < 2 * lx) & (np.abs(W[:, 1]) < 2 * ly)
    W = W[keep][::3]
    fig, ax = plt.subplots(figsize=(7, 5.6), dpi=90)
    sc = ax.scatter(W[:, 0], W[:, 1], c=W[:, 2], s=0.3, cmap="viridis", vmin=-0.005, vmax=0.04)
    ax.plot([-lx, lx, lx, -lx, -lx], [-ly, -ly, ly, ly, -ly], "r-", lw=1)
    ax.set_aspect("equal")
    ax.set_xlabel("world x (m)")
    ax.set_ylabel("world y (m)")
    ax.set_title("depth back-projected with K, T_world_cam (red: bin inner wall)", fontsize=10)
    fig.colorbar(sc, ax=ax, label="world z (m)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise DataError(f"--out {out} exists and is not a directory")


def _prepare_out(out: Path) -> Path:
    _check_out(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataError(f"cannot create the output folder {out}: {exc}") from None
    return out


@dataclass(frozen=True)
class SceneCapture:
    """What :func:`capture_scene` produced: the folder, the frame and a JSON-able summary."""

    out: Path
    frame: DepthFrame
    summary: dict[str, Any]


def capture_scene(cfg: Config, part_spec: str | None, out: str | Path, *, layout: str | None = None,
                  count: int | None = None, with_cloud: bool = False) -> SceneCapture:
    """Build the seeded scene (``cfg.seed``; ``layout`` and ``count`` default to ``cfg.scene``;
    ``part_spec`` None: the config's mixed bin, ``scene.parts``),
    park the hand, capture from the default sensor pose and write the files listed in the module
    docstring to ``out``. Raises BinPickError children for bad inputs (unknown part, bad count or
    layout, unwritable folder)."""
    from binpick.sim.world import SimWorld

    t0 = time.perf_counter()
    _check_out(Path(out))
    with SimWorld.build(cfg, part_spec, layout=layout, count=count) as world:
        out = _prepare_out(Path(out))
        world.robot.park()
        T = world.robot.move_sensor(default_sensor_pose(cfg))  # the sensing arm places the wrist camera
        if T is None:
            raise SceneError("the default sensor pose (sensor.default_eye / default_target) is not "
                             "reachable by the sensing arm without collision")
        world.sensor.open()  # the GL context, created before the timed first capture
        t_cap = time.perf_counter()
        frame = world.sensor.capture(T)
        capture_s = time.perf_counter() - t_cap
        summary = write_scene(world, frame, out, with_cloud=with_cloud)
    summary.update({"first_capture_s": round(capture_s, 4), "seconds": round(time.perf_counter() - t0, 3)})
    return SceneCapture(out=out, frame=frame, summary=summary)


def write_scene(world: SimWorld, frame: DepthFrame, out: str | Path, *, with_cloud: bool = False
                ) -> dict[str, Any]:
    """Write ``frame`` and the world as it is now to ``out`` (the files of the module docstring);
    returns a JSON-able summary."""
    from PIL import Image

    cfg = world.cfg
    out = _prepare_out(Path(out))
    Image.fromarray(depth_to_mm(frame.depth)).save(out / "depth.png")
    camera = {"K": frame.K.tolist(), "T_world_cam": frame.T_world_cam.tolist(), "width": frame.width,
              "height": frame.height, "depth_scale": DEPTH_SCALE,
              "note": "OpenCV camera axes (z forward, x right, y down); depth.png counts x "
                      "depth_scale = metres along the optical axis; 0 = invalid"}
    (out / "camera.json").write_text(json.dumps(camera, indent=1) + "\n")
    present = world.truth.present()
    poses = world.truth.poses()
    bin_info = world.cell.truth_bin()
    scene = {
        "evaluation_only": True,
        "note": "ground truth for scoring; a planner must never read this file",
        "part": "+".join(world.mix.names),
        "seed": world.seed,
        "layout": world.layout,
        "count": len(present),
        "parts": [{"index": int(i), "part": kind, "T_world_part": poses[k].tolist()}
                  for k, (i, kind) in enumerate(zip(present, world.truth.kinds(), strict=True))],
        "bin": {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in bin_info.items()},
    }
    (out / "scene.json").write_text(json.dumps(scene, indent=1) + "\n")
    Image.fromarray(view_picture(world.sensor, frame, cfg)).save(out / "view.png")
    if with_cloud:
        cloud_picture(frame, cfg, out / "cloud.png")
    return {
        "out": str(out),
        "part": "+".join(world.mix.names),
        "seed": world.seed,
        "layout": world.layout,
        "parts": len(present),
        "valid_pixels": int(np.count_nonzero(frame.depth)),
        "valid_fraction": round(float(np.mean(frame.depth > 0)), 4),
    }
