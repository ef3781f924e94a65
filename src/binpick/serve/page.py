"""The operator page (a plain HTML template, polling the API) and the two pictures it shows.

The pictures are drawn with PIL, not matplotlib (a few ms against ~0.2 s of CPU taken from the
planner), and each is drawn once per change of what it shows: :func:`picture` keeps the last one
per cell under a key (the depth image changes with each frame, the scene with each plan), and the
endpoints answer ``304 Not Modified`` to a page that already holds it.
"""

from __future__ import annotations

import functools
import io
from importlib import resources
from typing import Any

import numpy as np

POLL_MS = 2000  # (ours) how often the page asks for the cell list (one small request)
DEPTH_PX = 420  # (ours) the depth picture's width at most, px (the page shows it at most this wide)
SCENE_PX = (560, 450)  # (ours) the scene picture's size, px
_TAB20 = np.array([(31, 119, 180), (174, 199, 232), (255, 127, 14), (255, 187, 120), (44, 160, 44),
                   (152, 223, 138), (214, 39, 40), (255, 152, 150), (148, 103, 189), (197, 176, 213),
                   (140, 86, 75), (196, 156, 148), (227, 119, 194), (247, 182, 210), (127, 127, 127),
                   (199, 199, 199), (188, 189, 34), (219, 219, 141), (23, 190, 207), (158, 218, 229)],
                  dtype=np.uint8)


@functools.lru_cache(maxsize=1)
def page_html() -> str:
    """``assets/serve/operator.html`` with its polling period filled in."""
    text = (resources.files("binpick") / "assets" / "serve" / "operator.html").read_text(encoding="utf-8")
    return text.replace("__POLL_MS__", str(POLL_MS))


def kept_picture(cell: Any, what: str, key: str) -> bytes | None:
    """The cell's picture ``what`` if it was drawn for ``key`` (else None: draw it, :func:`keep`)."""
    kept = cell.pictures.get(what)
    return kept[1] if kept is not None and kept[0] == key else None


def keep(cell: Any, what: str, key: str, data: bytes) -> bytes:
    cell.pictures[what] = (key, data)
    return data


def depth_view(cell: Any) -> Any:
    """What :func:`depth_png` draws (taken under the cell's lock; the drawing runs without it)."""
    return cell.last_frame.depth


def scene_view(cell: Any) -> dict[str, Any]:
    """What :func:`scene_png` draws, copied (under the cell's lock; the drawing runs without it)."""
    per = cell.picker.perceiver
    return {"points": np.array(per.points, dtype=np.float64).reshape(-1, 3),
            "labels": np.array(per.labels, dtype=np.int64).reshape(-1),
            "poses": [(np.array(h.T_world_obj, dtype=np.float64), int(h.segment)) for h in per.hypotheses],
            "half": (cell.cfg.bin.inner_size[0] / 2, cell.cfg.bin.inner_size[1] / 2),
            "finger": float(cell.cfg.hand.finger_thickness), "grasp": (cell.last_doc or {}).get("grasp")}


def _png(index: np.ndarray, palette: np.ndarray) -> bytes:
    """A palette PNG (one byte a pixel: 4x less to compress than RGB, a few ms)."""
    from PIL import Image

    im = Image.fromarray(np.ascontiguousarray(index, dtype=np.uint8), mode="P")
    im.putpalette(np.asarray(palette, dtype=np.uint8).reshape(-1).tolist())
    buf = io.BytesIO()
    im.save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


@functools.lru_cache(maxsize=1)
def _depth_palette() -> np.ndarray:
    """Black (invalid), then viridis in 255 steps (far to near)."""
    from matplotlib import colormaps

    lut = (colormaps["viridis"](np.linspace(0, 1, 255))[:, :3] * 255).astype(np.uint8)
    return np.vstack([np.zeros((1, 3), np.uint8), lut])


WHITE, BLACK, GREY, RED, SEGMENT0 = range(5)  # the scene's palette indices (then tab20 by segment)
_SCENE_PALETTE = np.vstack([np.array([(255, 255, 255), (0, 0, 0), (160, 160, 160), (220, 0, 0)], np.uint8),
                            _TAB20])


def depth_png(depth: Any) -> bytes:
    """A depth image (H, W) m as a false-colour PNG at most :data:`DEPTH_PX` wide (near = bright,
    invalid = black)."""
    d = np.asarray(depth)
    step = max(1, -(-d.shape[1] // DEPTH_PX))
    d = d[::step, ::step].astype(np.float32)
    ok = d > 0
    index = np.zeros(d.shape, dtype=np.uint8)
    if ok.any():
        lo, hi = np.percentile(d[ok], [1, 99])
        t = np.clip((hi - d[ok]) / max(hi - lo, 1e-6), 0, 1)
        index[ok] = 1 + np.rint(t * 254).astype(np.uint8)
    return _png(index, _depth_palette())


def scene_png(view: dict[str, Any]) -> bytes:
    """Top view (world x right, y up) of what a cell's Picker keeps (:func:`scene_view`): the
    merged cloud coloured by segment, each estimated pose (its position and x axis, numbered by
    segment), the bin's inner outline, and the latest chosen grasp (fingers in red)."""
    from PIL import Image, ImageDraw

    P, labels, poses = view["points"], view["labels"], view["poses"]
    W, H = SCENE_PX
    lx, ly = view["half"]
    top = 22  # the title's band, px
    scale = min((W - 20) / (2 * lx), (H - top - 10) / (2 * ly))

    def px(x: np.ndarray | float, y: np.ndarray | float) -> tuple[Any, Any]:
        return W / 2 + np.asarray(x) * scale, top + (H - top) / 2 - np.asarray(y) * scale

    index = np.full((H, W), WHITE, dtype=np.uint8)
    if len(P):
        u, v = px(P[:, 0], P[:, 1])
        iu, iv = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)
        inside = (iu >= 0) & (iu < W) & (iv >= 0) & (iv < H)
        colour = np.where(labels >= 0, SEGMENT0 + labels % len(_TAB20), GREY).astype(np.uint8)
        index[iv[inside], iu[inside]] = colour[inside]
    im = Image.fromarray(index, mode="P")
    draw = ImageDraw.Draw(im)
    corners = [px(sx * lx, sy * ly) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1))]
    draw.line([(float(a), float(b)) for a, b in corners], fill=BLACK, width=1)
    for T_obj, segment in poses:
        o, x = T_obj[:3, 3], T_obj[:3, 0]
        a, b = px(o[0], o[1]), px(o[0] + 0.02 * x[0], o[1] + 0.02 * x[1])
        draw.line([(float(a[0]), float(a[1])), (float(b[0]), float(b[1]))], fill=BLACK, width=2)
        draw.text((float(a[0]) + 3, float(a[1]) + 2), str(segment), fill=BLACK)
    g = view["grasp"]
    if g is not None:
        T = np.asarray(g["T_world_tcp"], dtype=np.float64)
        o, y = T[:3, 3], T[:3, 1]
        half, t = g["opening"] / 2, view["finger"]
        for s in (-1, 1):
            a, b = o + s * half * y, o + s * (half + t) * y
            pa, pb = px(a[0], a[1]), px(b[0], b[1])
            draw.line([(float(pa[0]), float(pa[1])), (float(pb[0]), float(pb[1]))], fill=RED, width=4)
        score = g.get("score")
        title = f"{len(poses)} poses; grasp score {'-' if score is None else format(score, '.3f')}"
    else:
        title = f"{len(poses)} poses; no grasp"
    draw.text((8, 5), title + " (top view, world x right, y up)", fill=BLACK)
    return _png(np.asarray(im), _SCENE_PALETTE)
