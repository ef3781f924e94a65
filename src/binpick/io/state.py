"""What the Picker keeps between picks, saved to and loaded from one ``.npz`` (``binpick plan --state``).

A real cell can then call ``binpick plan`` once per pick: the merged cloud (Algorithm 1's state,
downsampled per segment), its segment labels and the frame that last saw each point (a segment
not seen since the last executed pick is not posed), the pose hypotheses (reused when a segment still
lies on them), the occupancy grid, and how many captures this bin has had and which view was
last (the view candidates not to choose again), the pushes the pick in progress made
(``views.on_failure = "push"``: counted against ``views.max_pushes``, not repeated), the grasps
that failed in this bin (not to be tried again) and the grasp proposed last, until its outcome
is reported (:func:`record_outcome`, ``binpick outcome``). No pickle: numpy arrays plus one JSON header.

A state file is tied to its part (name and mesh fingerprint), its config (hash without the seed)
and the binpick version and state format; any other is refused with a message that names the
difference, because merging into a state made under other parameters would silently mislead
the planner.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from binpick.config import Config, config_hash
from binpick.errors import DataError
from binpick.parts import Part
from binpick.types import ObjectHypothesis, OccupancyGrid, PushCommand

STATE_FORMAT = "binpick-state/1"


def config_key(cfg: Config) -> str:
    """Hash of the config without its seed (:func:`binpick.config.config_hash`, as the trial store's)."""
    return config_hash(cfg)


def _meta(cfg: Config, part: Part) -> dict[str, Any]:
    from binpick import __version__

    return {"format": STATE_FORMAT, "version": __version__, "part": part.name,
            "fingerprint": part.fingerprint, "config": config_key(cfg)}


def save_state(path: str | Path, picker: Any, cfg: Config, part: Part, picks: int = 0,
               pending: NDArray[np.floating] | None = None,
               pending_info: dict[str, Any] | None = None) -> Path:
    """Write ``picker``'s kept state to ``path`` (atomically). ``picks``: plan calls so far;
    ``pending``: the ``(4, 4)`` TCP pose of the grasp just proposed, waiting for its outcome
    (:func:`record_outcome`), or None; ``pending_info``: what online learning needs of it with the
    outcome (its feature, the model version and mode that chose it), JSON."""
    p = Path(path)
    per = picker.perceiver
    hyps = tuple(per.hypotheses)
    meta = _meta(cfg, part) | {"captures": int(picker.captures), "picks": int(picks),
                               "used_views": [int(i) for i in picker.used_views],
                               "frames": int(per.frames), "executed_at": int(per.executed_at),
                               "pushes": [push_to_json(c) for c in picker.pushes_made]}
    arrays = {
        "meta": np.array(json.dumps(meta, sort_keys=True)),
        "grid_states": per.grid.states, "grid_origin": per.grid.origin, "grid_cell": np.array(per.grid.cell),
        "points": np.asarray(per.points, dtype=np.float64), "labels": np.asarray(per.labels, dtype=np.int64),
        "seen_at": np.asarray(per.seen_at, dtype=np.int64),
        "hyp_T": np.array([h.T_world_obj for h in hyps]).reshape(-1, 4, 4),
        "hyp_fitness": np.array([h.fitness for h in hyps], dtype=np.float64),
        "hyp_rmse": np.array([h.rmse for h in hyps], dtype=np.float64),
        "hyp_segment": np.array([h.segment for h in hyps], dtype=np.int64),
        "hyp_reused": np.array([h.reused for h in hyps], dtype=bool),
        "failed_grasps": np.asarray(picker.failed_grasps, dtype=np.float64).reshape(-1, 4, 4),
        "pending_grasp": np.zeros((0, 4, 4)) if pending is None
        else np.asarray(pending, dtype=np.float64).reshape(1, 4, 4),
        "pending_info": np.array(json.dumps(pending_info if pending is not None and pending_info else {},
                                            sort_keys=True)),
    }
    return _write(p, arrays)


def push_to_json(c: PushCommand) -> dict[str, Any]:
    """A push command as JSON (:func:`push_from_json` reads it back)."""
    return {"T_world_tcp": np.asarray(c.T_world_tcp, dtype=float).tolist(),
            "direction": np.asarray(c.direction, dtype=float).tolist(), "distance": float(c.distance),
            "approach_distance": float(c.approach_distance)}


def push_from_json(d: dict[str, Any]) -> PushCommand:
    return PushCommand(np.asarray(d["T_world_tcp"], dtype=np.float64).reshape(4, 4),
                       np.asarray(d["direction"], dtype=np.float64).reshape(3), float(d["distance"]),
                       float(d["approach_distance"]))


def _write(p: Path, arrays: dict[str, NDArray[Any]]) -> Path:
    """Write the state's ``arrays`` to ``p`` atomically (a temporary file, then a rename)."""
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f"{p.name}.{os.getpid()}.tmp.npz")
    # uncompressed: 2 ms for a 9-part bin against 16-25 ms compressed (the file is 1.4x larger)
    np.savez(tmp, **arrays)  # type: ignore[arg-type]
    os.replace(tmp, p)
    return p


def record_outcome(path: str | Path, success: bool) -> dict[str, Any]:
    """Apply the executed grasp's outcome to the state file at ``path`` (``binpick outcome``): the
    grasp ``binpick plan`` proposed last is remembered as failed (not proposed again in this bin,
    ``grasping.retry_distance``) when ``success`` is False; either way it no longer waits. Returns
    ``{"success", "grasp" (4x4), "failed_grasps" (count), "pending" (the plan's ``pending_info``)}``;
    DataError when no grasp waits."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"state file not found: {p} (binpick plan --state writes it)")
    read_meta(p)
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise DataError(f"state {p} is damaged: {exc}") from None
    pending = arrays.get("pending_grasp", np.zeros((0, 4, 4))).reshape(-1, 4, 4)
    if not len(pending):
        raise DataError(f"state {p} has no proposed grasp waiting for an outcome: plan first (binpick plan "
                        "--state), and report each grasp's outcome once")
    failed = arrays.get("failed_grasps", np.zeros((0, 4, 4))).reshape(-1, 4, 4)
    if not success:
        failed = np.concatenate([failed, pending[:1]])
    try:
        info = json.loads(str(arrays["pending_info"])) if "pending_info" in arrays else {}
    except ValueError:
        raise DataError(f"state {p} is damaged: its pending_info is not JSON") from None
    arrays["failed_grasps"] = failed
    arrays["pending_grasp"] = np.zeros((0, 4, 4))
    arrays["pending_info"] = np.array("{}")
    _write(p, arrays)
    return {"success": bool(success), "grasp": pending[0].tolist(), "failed_grasps": len(failed),
            "state": str(p), "pending": info}


def read_meta(path: str | Path) -> dict[str, Any]:
    """The JSON header of a state file (DataError when it is not one)."""
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
    except (OSError, ValueError, KeyError) as exc:
        raise DataError(f"{p} is not a binpick state file: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != STATE_FORMAT:
        raise DataError(f"{p} is not a binpick state file of format {STATE_FORMAT} "
                        f"(got {meta.get('format') if isinstance(meta, dict) else meta!r})")
    return meta


def check_state(path: str | Path, cfg: Config, part: Part) -> dict[str, Any]:
    """The header of the state file at ``path`` if it belongs to ``part``, ``cfg`` and this binpick
    version; DataError naming the difference otherwise (module doc)."""
    p = Path(path)
    meta = read_meta(p)
    want = _meta(cfg, part)
    if meta.get("part") != want["part"] or meta.get("fingerprint") != want["fingerprint"]:
        raise DataError(f"state {p} belongs to part {meta.get('part')!r} (mesh {meta.get('fingerprint')}), "
                        f"not {want['part']!r} (mesh {want['fingerprint']}): use a new --state file for "
                        "this part")
    if meta.get("config") != want["config"]:
        raise DataError(f"state {p} was made with another config (hash {meta.get('config')}, now "
                        f"{want['config']}): use the same --config, or a new --state file")
    if meta.get("version") != want["version"]:
        raise DataError(f"state {p} was written by binpick {meta.get('version')}, this is {want['version']}: "
                        "start a new --state file")
    return meta


def load_state(path: str | Path, picker: Any, cfg: Config, part: Part) -> dict[str, Any]:
    """Restore ``picker``'s kept state from ``path``; refuse a state of another part, config or
    version (:func:`check_state`). Returns the header."""
    p = Path(path)
    meta = check_state(p, cfg, part)
    try:
        with np.load(p, allow_pickle=False) as z:
            states = z["grid_states"].astype(np.uint8)
            grid = OccupancyGrid(states, z["grid_origin"].astype(np.float64), float(z["grid_cell"]))
            points, labels = z["points"].astype(np.float64), z["labels"].astype(np.int64)
            hyps = tuple(ObjectHypothesis(part.name, T.astype(np.float64), float(f), float(r), int(s),
                                          bool(u))
                         for T, f, r, s, u in zip(z["hyp_T"], z["hyp_fitness"], z["hyp_rmse"],
                                                  z["hyp_segment"], z["hyp_reused"], strict=True))
            failed = z["failed_grasps"].astype(np.float64) if "failed_grasps" in z else np.zeros((0, 4, 4))
            seen_at = z["seen_at"].astype(np.int64) if "seen_at" in z else np.zeros(len(points), np.int64)
        pushes = [push_from_json(d) for d in meta.get("pushes", [])]
    except (KeyError, ValueError, TypeError) as exc:
        raise DataError(f"state {p} is damaged: {exc}") from None
    per = picker.perceiver
    if grid.states.shape != per.grid.states.shape or points.ndim != 2 or points.shape[1:] != (3,) \
            or len(labels) != len(points) or len(seen_at) != len(points):
        raise DataError(f"state {p} is damaged: grid {grid.states.shape} (expected {per.grid.states.shape}), "
                        f"points {points.shape}, labels {labels.shape}")
    per.grid, per.points, per.labels, per.hypotheses = grid, points, labels, hyps
    per.seen_at, per.frames = seen_at, int(meta.get("frames", 0))
    per.executed_at = int(meta.get("executed_at", 0))
    picker.captures = int(meta.get("captures", 0))
    picker.used_views = [int(i) for i in meta.get("used_views", [])]  # not to be chosen again
    picker.failed_grasps = [T for T in failed.reshape(-1, 4, 4)]  # not to be tried again
    picker.pushes_made = pushes  # the pick in progress: not repeated, counted (views.max_pushes)
    return meta
