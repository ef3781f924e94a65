"""Recorded depth frames: the planner's input from a real sensor, or from ``binpick scene``.

A recording is a folder holding

* ``camera.json``: ``K`` (3x3), ``T_world_cam`` (4x4, OpenCV camera axes, world frame = centre of
  the bin's inner floor, z up), ``width``, ``height`` and, for ``depth.png``, ``depth_scale``
  (metres per count, e.g. 0.001);
* the depth image: ``depth.png`` (16-bit counts, 0 = invalid), ``depth.npy`` (``(H, W)`` float32
  metres, 0 = invalid) or ``depth.tiff``.

:func:`load_recorded` reads and validates it (:mod:`binpick.io.frames`); anything wrong raises
:class:`~binpick.errors.DepthError` naming the file and the problem.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from binpick.config import BinConfig, Config
from binpick.errors import DepthError
from binpick.parts import Part
from binpick.types import DepthFrame


def load_recorded(folder: str | Path, bin_cfg: BinConfig | None = None) -> DepthFrame:
    """The validated :class:`DepthFrame` recorded in ``folder`` (see :mod:`binpick.io.frames`);
    with ``bin_cfg`` it is also checked against the bin (view, units, any valid pixel)."""
    from binpick.io.frames import load_frame_dir

    return load_frame_dir(folder, bin_cfg)


def perceive_recorded(cfg: Config, part: Part, folder: str | Path, out: Path | None = None) -> dict[str, Any]:
    """Perceive the recording in ``folder``; write ``hypotheses.json``, ``segments.png`` and
    ``grid.png`` to ``out`` when given.

    If the folder also holds a ``scene.json`` (ground truth written by ``binpick scene``), the
    hypotheses are scored against it after perception; otherwise ``parts`` and the error keys are
    None.
    """
    import time

    from binpick.perception.evaluate import detection_counts, match_poses
    from binpick.perception.figures import hypothesis_json, plot_grid, plot_segments
    from binpick.perception.guard import guard_frame
    from binpick.perception.pipeline import Perceiver

    frame = load_recorded(folder, cfg.bin)
    frame, _, _ = guard_frame(frame, cfg, str(folder))  # with bin.localise: the corrected frame
    with Perceiver(cfg, part) as perceiver:
        t0 = time.perf_counter()
        res = perceiver.observe(frame)
        seconds = time.perf_counter() - t0
    summary: dict[str, Any] = {"detected": len(res.hypotheses), "parts": None,
                               "median_t_err_mm": None, "median_r_err_deg": None,
                               "seconds": round(seconds, 4)}
    by_h: dict[int, Any] = {}  # hypothesis index -> its match against ground truth
    truth_file = Path(folder) / "scene.json"
    if truth_file.is_file():  # evaluation only, after perception
        try:
            truth = [np.asarray(p["T_world_part"], dtype=np.float64)
                     for p in json.loads(truth_file.read_text())["parts"]]
        except (ValueError, KeyError, TypeError) as exc:
            raise DepthError(f"{truth_file} is not a scene file: {exc}") from None
        matches = match_poses(part, res.hypotheses, truth)
        found = [m for m in matches if m.hypothesis >= 0]
        summary["detected"] = int(detection_counts(matches, len(res.hypotheses))["detected"])
        summary["parts"] = len(truth)
        if found:
            summary["median_t_err_mm"] = float(np.median([m.t_err * 1e3 for m in found]))
            summary["median_r_err_deg"] = float(np.median([np.degrees(m.r_err) for m in found]))
        by_h = {m.hypothesis: m for m in found}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        hyps = [hypothesis_json(h, by_h.get(j)) for j, h in enumerate(res.hypotheses)]
        doc = {"part": part.name, "recording": str(folder), "summary": summary, "hypotheses": hyps,
               "timings_s": res.timings}
        (out / "hypotheses.json").write_text(json.dumps(doc, indent=2))
        plot_segments(res, part, out / "segments.png")
        plot_grid(res, out / "grid.png")
    return summary
