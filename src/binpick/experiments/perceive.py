"""``binpick perceive``: perception on a seeded simulated scene or a recorded frame, with figures
and an evaluation.

Scenes (:func:`perceive_scene`): the views are the Picker's (:meth:`binpick.picking.Picker.look`):
the first-capture pose, then the poses that reveal the most occluded cells; each frame is merged
into what perception kept. The planner side sees depth frames only; the world's evaluation-only
truth is read afterwards, to score the hypotheses.

Recordings (:func:`perceive_recorded`): a folder holding

* ``camera.json``: ``K`` (3x3), ``T_world_cam`` (4x4, OpenCV camera axes, world frame = centre of
  the bin's inner floor, z up), ``width``, ``height`` and, for ``depth.png``, ``depth_scale``
  (metres per count, e.g. 0.001);
* the depth image: ``depth.png`` (16-bit counts, 0 = invalid), ``depth.npy`` (``(H, W)`` float32
  metres, 0 = invalid) or ``depth.tiff``;

read and validated by :func:`binpick.io.frames.load_frame_dir` (anything wrong raises
:class:`~binpick.errors.DepthError` naming the file and the problem), and scored against a
``scene.json`` (ground truth written by ``binpick scene``) when the folder holds one.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from binpick.config import Config
from binpick.errors import BinPickError, DepthError
from binpick.io.strict import dumps
from binpick.mix import BinMix
from binpick.parts import Part
from binpick.perception.evaluate import detection_counts, match_poses
from binpick.perception.figures import hypothesis_json, plot_grid, plot_segments
from binpick.perception.identify import identification_counts
from binpick.perception.pipeline import PerceptionResult
from binpick.types import FloatArray


def perceive_scene(cfg: Config, part: Part | BinMix, views: int = 1,
                   out: Path | None = None) -> dict[str, Any]:
    """Build the scene of ``cfg.seed``, capture ``views`` views (the Picker's), perceive, evaluate.

    ``part``: the bin's part, or a mixed bin's kinds (:class:`~binpick.mix.BinMix`; the summary then
    has ``identification``: each hypothesis matched to a true part, its kind right or wrong).
    Writes ``hypotheses.json``, ``segments.png`` and ``grid.png`` to ``out`` when given. Returns
    the summary ``{"detected", "parts", "median_t_err_mm", "median_r_err_deg", "seconds", ...}``.
    """
    mix = BinMix.of(part, cfg.scene.count)
    from binpick.picking import Picker
    from binpick.sim.world import SimWorld

    results: list[PerceptionResult] = []
    seconds = 0.0
    with SimWorld.build(cfg, mix) as world, Picker.from_config(cfg, mix.parts) as picker:
        world.robot.park()
        for _ in range(views):
            looked = picker.look(world.sensor, world.robot)
            if looked is None:
                break  # no reachable sensor pose left
            t0 = time.perf_counter()
            results.append(picker.perceiver.observe(looked[1]))
            seconds += time.perf_counter() - t0
        if results:  # every segment is posed and reported, beyond max_objects too
            t0 = time.perf_counter()
            results[-1] = picker.perceiver.pose_deferred(results[-1])
            seconds += time.perf_counter() - t0
        truth = list(world.truth.poses())  # evaluation only
        kinds = world.truth.kinds()
    if not results:
        raise BinPickError("no sensor pose candidate is reachable by the right arm")
    res = results[-1]
    summary, det, by_h = _evaluate(cfg, mix, res, truth, seconds, kinds)
    if out is not None:
        _write(out, res, mix, by_h, {"part": "+".join(mix.names), "seed": cfg.seed, "views": views,
                                     "summary": summary, "recall": det["recall"],
                                     "precision": det["precision"],
                                     "timings_s": [r.timings for r in results]})
        summary["out"] = str(out)
    return summary


def perceive_recorded(cfg: Config, part: Part | BinMix, folder: str | Path,
                      out: Path | None = None) -> dict[str, Any]:
    """Perceive the recording in ``folder`` (module doc); write ``hypotheses.json``,
    ``segments.png`` and ``grid.png`` to ``out`` when given.

    If the folder also holds a ``scene.json`` (ground truth written by ``binpick scene``), the
    hypotheses are scored against it after perception; otherwise ``parts`` and the error keys are
    None.
    """
    from binpick.io.frames import load_frame_dir
    from binpick.perception.guard import guard_frame
    from binpick.perception.pipeline import Perceiver

    mix = BinMix.of(part, cfg.scene.count)
    frame = load_frame_dir(folder, cfg.bin)
    frame, _, _ = guard_frame(frame, cfg, str(folder))  # with bin.localise: the corrected frame
    with Perceiver(cfg, mix.parts) as perceiver:
        t0 = time.perf_counter()
        res = perceiver.pose_deferred(perceiver.observe(frame))  # every segment, beyond max_objects too
        seconds = time.perf_counter() - t0
    truth_file = Path(folder) / "scene.json"
    truth: list[FloatArray] | None = None
    kinds: list[str] = []
    if truth_file.is_file():  # evaluation only, after perception
        try:
            entries = json.loads(truth_file.read_text())["parts"]
            truth = [np.asarray(p["T_world_part"], dtype=np.float64) for p in entries]
            kinds = [str(p.get("part", mix.parts[0].name)) if mix.mixed else mix.parts[0].name
                     for p in entries]
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise DepthError(f"{truth_file} is not a scene file: {exc}") from None
        unknown = sorted(set(kinds) - set(mix.names))
        if unknown:  # a mixed bin's truth names each part's kind
            raise DepthError(f"{truth_file} holds parts {', '.join(unknown)}, not among the perceived kinds "
                             f"({', '.join(mix.names)}): give the config (scene.parts) or --part it was "
                             "made with")
    summary, _det, by_h = _evaluate(cfg, mix, res, truth, seconds, kinds)
    if out is not None:
        _write(out, res, mix, by_h, {"part": "+".join(mix.names), "recording": str(folder),
                                     "summary": summary, "timings_s": res.timings})
    return summary


def _evaluate(cfg: Config, mix: BinMix, res: PerceptionResult, truth: list[FloatArray] | None,
              seconds: float, kinds: list[str]) -> tuple[dict[str, Any], dict[str, Any], dict[int, Any]]:
    """The summary of one perception (``detected``, ``parts``, median errors in mm and degrees:
    None without ground truth or without a match; ``posed`` poses of ``segments`` segments, with
    ``max_objects`` the first batch; ``seconds``; a mixed bin: ``identification``, the kinds of the
    hypotheses matched to true parts, ``kinds`` each one's, against theirs), the detection counts
    and ``{hypothesis index: its match}`` against the ground-truth poses ``truth`` (None: there is
    none; a hypothesis of the wrong kind is no detection and has no pose error)."""
    summary: dict[str, Any] = {"detected": len(res.hypotheses), "parts": None,
                               "median_t_err_mm": None, "median_r_err_deg": None,
                               "posed": len(res.hypotheses),
                               "segments": len(np.unique(res.labels[res.labels >= 0])),
                               "max_objects": cfg.perception.max_objects,
                               "seconds": round(seconds, 4)}
    if mix.mixed:
        summary["identification"] = None
    if truth is None:
        return summary, {"recall": None, "precision": None}, {}
    matches = match_poses([mix.part(k) for k in kinds] if mix.mixed else mix.parts[0], res.hypotheses, truth)
    det = detection_counts(matches, len(res.hypotheses))
    paired = [m for m in matches if m.hypothesis >= 0]
    if mix.mixed:
        summary["identification"] = identification_counts([res.hypotheses[m.hypothesis].part for m in paired],
                                                           [kinds[m.truth] for m in paired])
    found = [m for m in paired if np.isfinite(m.r_err)]
    summary["detected"] = int(det["detected"])
    summary["parts"] = len(truth)
    if found:
        summary["median_t_err_mm"] = float(np.median([m.t_err * 1e3 for m in found]))
        summary["median_r_err_deg"] = float(np.median([np.degrees(m.r_err) for m in found]))
    return summary, det, {m.hypothesis: m for m in found}


def _write(out: Path, res: PerceptionResult, mix: BinMix, by_h: dict[int, Any], doc: dict[str, Any]) -> None:
    """``hypotheses.json`` (``doc`` with the hypotheses), ``segments.png`` and ``grid.png`` in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    doc["hypotheses"] = [hypothesis_json(h, by_h.get(j)) for j, h in enumerate(res.hypotheses)]
    (out / "hypotheses.json").write_text(dumps(doc, indent=2))
    plot_segments(res, mix.parts, out / "segments.png")
    plot_grid(res, out / "grid.png")
