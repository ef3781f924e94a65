"""One cell of ``binpick serve``: a Picker driven from outside, pick after pick, and its files.

A cell is what :meth:`binpick.picking.Picker.pick_once` does, cut at the places where the real
cell acts: the service says where to capture (``next_view``, the Picker's own view rule), the
controller posts the frame, the service plans (the same rounds and JSON as ``binpick plan``)
and says what to do (``action``), the controller executes and reports the outcome.

``action`` after a plan is the Picker's own (:meth:`binpick.picking.Picker.next_action`):
``"execute"`` for a predicted success (or a predicted failure after the last useful view,
``views.on_failure = "execute"``); ``"capture"`` when another view could change the verdict, or
when there is no grasp and search views remain (``next_view`` says where); ``"skip"``,
``"attention"`` (``on_failure``: "bin needs attention") and ``"stop"`` (no grasp at all) end the
pick without an outcome. ``"push"`` (``views.on_failure = "push"``, the default: a predicted
failure after the last useful view, or no feasible grasp for the parts seen): the plan's ``push``
says the push to make with the fingers closed (:func:`binpick.io.plan.push_json`, world and base
frame); the cell has counted it and forgotten the pile (it moved), the pick goes on from its first
view again (``next_view``); after ``views.max_pushes`` pushes in one pick, or with none feasible,
the action is what the Picker does then ("execute" the best predicted failure, or "stop"). The
decision is the Picker's own, one helper for both (:func:`binpick.io.plan.decide`). A pick's
pushes are kept with the Picker's state (``picker-g.npz``: counted and not repeated after a
restart) and in ``cell.json`` (``pick_pushes``, written to the pick's history entry); the rounds
since the last push, which decide whether the search views lost the parts an earlier round saw
(:meth:`~binpick.picking.Picker.last_seen`), are kept in memory only.

Files: ``DIR/<id>/cell.json`` names the generations of ``picker-g.npz`` (the Picker's kept state,
:mod:`binpick.io.state`) and ``frames-g.npz`` (the frames posted but not planned yet, or the latest
frame); ``history.jsonl`` holds the finished picks, appended (``cell.json`` says how many of its
bytes count, so what a kill left beyond them is cut). A change writes the arrays it changed (a
frame: the frames; a plan or an outcome: the Picker's) as a new generation and the new picks,
flushed to the disk (in parallel, while ``cell.json``'s next version is written), then replaces
``cell.json`` atomically
(temporary file, fsync, rename, fsync of the folder), then removes the files no longer named: a
kill or a power cut at any point leaves the cell as it was after its last completed change, and
a change is on disk before it is answered.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from binpick.config import Config
from binpick.errors import BinPickError, DataError, DepthError
from binpick.types import DepthFrame
from binpick.views import ViewChoice

if TYPE_CHECKING:  # the part's mesh libraries load with the first Picker, not at start-up
    from binpick.parts import Part

Phase = Literal["capture", "outcome"]
CELL_FORMAT = "binpick-cell/1"
MAX_PIXELS = 4096 * 4096  # (ours) depth images larger than this are refused before decoding
MAX_REPLIES = 16  # (ours) Idempotency-Keys a cell remembers (a controller retries its last request)
HISTORY_SHOWN = 20  # (ours) picks in GET /cells/{id}; the rest through GET /cells/{id}/history
POSE_MATCH_M = 0.01  # (ours) a frame within 1 cm and
POSE_MATCH_RAD = 0.05  # 0.05 rad of a view candidate counts as captured from it
# a save's files are flushed to the disk in parallel, so their waits for the device overlap (ours:
# a plan's three fsyncs, 20 ms one after the other on the development machine, 8 ms at once)
_FLUSH = ThreadPoolExecutor(max_workers=4, thread_name_prefix="binpick-fsync")


class ConflictError(BinPickError):
    """A request that the cell cannot take in its present phase (HTTP 409)."""


class LimitError(BinPickError):
    """A request over one of the service's caps (HTTP 409 for counts, 413 for sizes)."""


# ------------------------------------------------------------------------------ frames in
def _image_size(depth: bytes) -> tuple[str, int, int]:
    """(file name, width, height) of an uploaded depth image, read from its header only."""
    if depth[:8] == b"\x89PNG\r\n\x1a\n":
        if len(depth) < 24 or depth[12:16] != b"IHDR":
            raise DepthError("depth: a damaged PNG (no IHDR header)")
        return "depth.png", int.from_bytes(depth[16:20], "big"), int.from_bytes(depth[20:24], "big")
    if depth[:6] == b"\x93NUMPY":
        import io

        try:
            f = io.BytesIO(depth)
            version = np.lib.format.read_magic(f)
            read = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                np.lib.format.read_array_header_2_0
            shape, _, _ = read(f)
        except (ValueError, OSError, SyntaxError, TypeError) as exc:
            raise DepthError(f"depth: a damaged .npy file: {exc}") from None
        if len(shape) in (2, 3) and shape[-1] == 3:  # a point cloud, (N, 3) or organised (H, W, 3)
            return "cloud.npy", int(np.prod(shape[:-1])), 1
        if len(shape) != 2:
            raise DepthError(f"depth: the .npy array must be (H, W) float metres or an (N, 3) cloud "
                             f"(got shape {shape})")
        return "depth.npy", int(shape[1]), int(shape[0])
    if depth[:4] in (b"II*\x00", b"MM\x00*"):
        w, h = _tiff_size(depth)
        return "depth.tiff", w, h
    raise DepthError("depth: not a 16-bit PNG, a float32 .npy or a TIFF file (checked from its first bytes)")


def _tiff_size(depth: bytes) -> tuple[int, int]:
    """(width, height) from a classic TIFF's first image directory (tags 256 and 257), read by
    hand: no image library looks at a header that may claim a size it would refuse to open."""
    import struct

    order = "<" if depth[:2] == b"II" else ">"
    try:
        (ifd,) = struct.unpack_from(order + "I", depth, 4)
        (n,) = struct.unpack_from(order + "H", depth, ifd)
        size: dict[int, int] = {}
        for k in range(min(n, 4096)):
            tag, typ, count = struct.unpack_from(order + "HHI", depth, ifd + 2 + 12 * k)
            if tag in (256, 257) and count == 1 and typ in (3, 4):
                fmt = order + ("H" if typ == 3 else "I")
                (size[tag],) = struct.unpack_from(fmt, depth, ifd + 10 + 12 * k)
    except struct.error:
        raise DepthError("depth: a damaged TIFF (its image directory lies outside the file)") from None
    if 256 not in size or 257 not in size:
        raise DepthError("depth: a damaged TIFF (no ImageWidth/ImageLength in its first directory)")
    return size[256], size[257]


def frame_from_upload(depth: bytes, camera: bytes, cfg: Config) -> DepthFrame:
    """The validated frame of an upload: the bytes go to a private temporary folder as
    ``depth.*`` + ``camera.json`` and are read back by :func:`binpick.io.frames.load_frame_dir`,
    exactly as ``binpick plan --frame`` reads a folder. Messages name ``depth``/``camera.json``,
    never a server path."""
    from binpick.io.frames import load_frame_dir

    name, w, h = _image_size(depth)
    if w * h > MAX_PIXELS:
        raise LimitError(f"depth: a {w}x{h} image is over the {MAX_PIXELS} pixel cap")
    with tempfile.TemporaryDirectory(prefix="binpick-frame-") as tmp:
        d = Path(tmp)
        (d / name).write_bytes(depth)
        (d / "camera.json").write_bytes(camera)
        try:
            return load_frame_dir(d, cfg.bin, cfg)
        except BinPickError as exc:
            msg = str(exc).replace(str(d) + os.sep, "").replace(str(d), "frame")
            raise type(exc)(msg) from None


def view_index(cfg_views: Any, T_world_cam: np.ndarray) -> int | None:
    """The view candidate a frame was captured from (within :data:`POSE_MATCH_M` and
    :data:`POSE_MATCH_RAD`), or None: a pose the controller chose itself."""
    Ts = np.asarray(cfg_views.candidates.T_reached)
    if not len(Ts):
        return None
    dt = np.linalg.norm(Ts[:, :3, 3] - T_world_cam[:3, 3], axis=1)
    cos = (np.einsum("nij,ij->n", Ts[:, :3, :3], T_world_cam[:3, :3]) - 1.0) / 2.0
    ang = np.arccos(np.clip(cos, -1.0, 1.0))
    i = int(np.argmin(dt + ang * 0.1))
    return i if dt[i] <= POSE_MATCH_M and ang[i] <= POSE_MATCH_RAD else None


def _view_json(v: ViewChoice | None) -> dict[str, Any] | None:
    if v is None:
        return None
    return {"index": int(v.index), "T_world_cam": np.asarray(v.T_world_cam, dtype=float).tolist(),
            "rule": v.rule, "score": int(v.score)}


def _view_from_json(d: dict[str, Any] | None) -> ViewChoice | None:
    if d is None:
        return None
    return ViewChoice(int(d["index"]), np.asarray(d["T_world_cam"], dtype=np.float64), int(d["score"]),
                      str(d["rule"]))


# ----------------------------------------------------------------------------------- cell
@dataclass
class Cell:
    """One registered cell (module doc). ``picker`` plans; everything else is what the service
    keeps about the pick in progress and the picks done."""

    id: str
    token_digest: str
    part: Part
    policy: str  # "learned" or "naive"
    overrides: dict[str, Any]
    cfg: Config
    picker: Any
    created: float = field(default_factory=time.time)
    picks: int = 0  # picks finished (outcome reported, skipped or stopped)
    pick_views: int = 0  # frames planned on in the pick in progress
    phase: Phase = "capture"
    pending: list[DepthFrame] = field(default_factory=list)
    last_frame: DepthFrame | None = None
    last_doc: dict[str, Any] | None = None
    next_view: ViewChoice | None = None
    history: list[dict[str, Any]] = field(default_factory=list)
    gen: int = 0
    name: str | None = None  # chosen by the controller; registering it again returns this cell
    model: dict[str, str] | None = None  # the discriminator a learned cell plans with (file, sha256)
    replies: dict[str, dict[str, Any]] = field(default_factory=dict)  # Idempotency-Key -> first answer
    used: float = field(default_factory=time.time)  # last request (the idle expiry counts from it)
    frame_no: int = 0  # frames posted so far (the depth picture's version)
    plan_no: int = 0  # plans made so far (the scene picture's version)
    pictures: dict[str, tuple[str, bytes]] = field(default_factory=dict)  # in memory: the last drawn
    files: dict[str, int] = field(default_factory=dict)  # the generation of each array file
    history_file: dict[str, int] = field(default_factory=lambda: {"lines": 0, "bytes": 0})  # history.jsonl
    dirty: set[str] = field(default_factory=lambda: {"picker", "frames"})  # files to write at the next save
    pick_pushes: list[dict[str, Any]] = field(default_factory=list)  # the pick in progress's pushes (JSON)
    rounds: list[Any] = field(default_factory=list)  # its rounds since its last push (in memory only)

    # ---------------------------------------------------------------------------- the pick
    def start(self) -> None:
        """A new cell: the first capture goes where the first-trial rule says."""
        self.next_view = self.picker.choose_view(None)

    def add_frame(self, frame: DepthFrame, max_frames: int) -> None:
        if self.phase == "outcome":
            raise ConflictError("the cell is waiting for the outcome of the executed grasp: POST .../outcome "
                                "first (POST .../plan answers that grasp's plan again)")
        if len(self.pending) >= max_frames:
            raise LimitError(f"the cell holds {len(self.pending)} frames not planned yet (cap {max_frames}): "
                             "POST .../plan first")
        idx = view_index(self.picker.views, frame.T_world_cam)
        if idx is not None:
            self.picker.mark_used(idx)
        self.pending.append(frame)
        self.last_frame = frame
        self.frame_no += 1
        self.dirty.add("frames")

    def plan(self) -> dict[str, Any]:
        """Plan on the frames posted (one round each, merged in order): the ``binpick plan`` JSON
        with ``cell``, ``action``, ``views_used``, ``views_left`` and ``next_view``.

        While a grasp waits for its outcome nothing in the cell has changed since that plan, so a
        plan request (its reply was lost, or the controller restarted) gets that plan again, marked
        ``"repeated": true``: the cell never answers 409 for a grasp it is waiting on."""
        from binpick.io.plan import decide, plan_document, plan_rounds

        if self.phase == "outcome":
            if self.last_doc is None:
                raise ConflictError("the cell is waiting for an outcome: POST .../outcome")
            return {**self.last_doc, "repeated": True}
        if not self.pending:
            raise ConflictError("no frame to plan on: POST .../frames first")
        t0 = time.perf_counter()
        rounds = plan_rounds(self.picker, self.pending)
        plan_s = time.perf_counter() - t0
        self.plan_no += 1
        self.dirty.add("picker")
        self.pending = []
        self.pick_views += len(rounds)
        self.rounds += rounds
        rnd = rounds[-1]
        budget = self.picker.max_views if rnd.best is not None else self.picker.search_views
        views_left = max(budget - self.pick_views, 0)
        decision = decide(self.picker, self.rounds, self.pick_views)  # the Picker's own decision
        action, nxt = decision.action, decision.next_view
        doc = plan_document(rounds, self.cfg, self.part, self.policy, self.picks + 1, decision=decision)
        doc["timings"]["plan_s"] = round(plan_s, 4)
        doc.update({"cell": self.id, "views_used": self.pick_views, "views_left": views_left,
                    "next_view": _view_json(nxt)})
        if action == "push":  # counted (the Picker's pushes_made) and the pile forgotten by decide
            self.pick_pushes.append({**doc["push"], "views": self.pick_views})
            self.pick_views, self.rounds = 0, []
        doc.update({"pushes": len(self.picker.pushes_made),
                    "pushes_left": max(self.picker.max_pushes - len(self.picker.pushes_made), 0)})
        learner = self.picker.learner
        if learner is not None:  # online: the version and mode that chose this grasp
            ch = learner.chosen
            v = learner.current if ch is None else ch.version
            doc["learning"] = {"model_version": v.version, "mode": learner.mode(v) if ch is None else ch.mode,
                               "trusted": v.trusted, "samples": v.samples}
        self.last_doc = doc
        self.next_view = nxt
        if action == "execute":
            self.phase = "outcome"
        elif action not in ("capture", "push"):  # skip, attention, stop: the pick ends, nothing executed
            self._end_pick(None, self.picker.stop_reason(decision.round, self.pick_views))
        return doc

    def outcome(self, success: bool, valid: bool, reason: str, finger_contact: bool | None) -> None:
        if self.phase != "outcome":
            raise ConflictError("no grasp is waiting for an outcome: POST .../plan until its action is "
                                "'execute'")
        g = (self.last_doc or {}).get("grasp")
        learner = self.picker.learner
        if learner is not None:
            learner.last = None
        if g is not None:  # the executed grasp as kept on disk: not to be tried again when it failed
            self.picker.report_outcome(np.asarray(g["T_world_tcp"], dtype=np.float64), bool(success),
                                       bool(valid))
            if learner is not None and learner.last is None and g.get("feature") is not None:
                # planned before a restart: the learner did not see that round, the plan on disk says
                learner.observe(np.asarray(g["T_world_tcp"], dtype=np.float64), bool(success), bool(valid),
                                feature=g["feature"], reason=reason,
                                version=((self.last_doc or {}).get("learning") or {}).get("model_version"))
        self._end_pick({"success": bool(success), "valid": bool(valid), "reason": reason,
                        "finger_contact": finger_contact}, "")

    def _end_pick(self, outcome: dict[str, Any] | None, stop: str) -> None:
        self.dirty.add("picker")  # the failed grasps, the captures
        doc = self.last_doc or {}
        g = doc.get("grasp")
        self.history.append({
            "pick": self.picks + 1, "views": self.pick_views, "action": doc.get("action"), "stop": stop,
            "grasp": None if g is None else {k: g.get(k) for k in ("T_world_tcp", "opening", "S", "n_b",
                                                                    "score", "predicted_success", "base")},
            "detected": doc.get("detected"), "outcome": outcome, "pushes": self.pick_pushes,
            "time": round(time.time(), 3)})
        self.picks += 1
        self.pick_views = 0
        self.pick_pushes, self.rounds = [], []
        self.phase = "capture"
        self.picker.begin_pick()
        self.next_view = self.picker.choose_view(None)

    # ------------------------------------------------------------------------------- views
    def summary(self) -> dict[str, Any]:
        """The cell as ``GET /cells/{id}`` shows it."""
        per = self.picker.perceiver
        hyps = [{"segment": int(h.segment), "T_world_obj": np.asarray(h.T_world_obj, dtype=float).tolist(),
                 "fitness": float(h.fitness), "reused": bool(h.reused)} for h in per.hypotheses]
        return {"id": self.id, "name": self.name, "part": self.part.name, "policy": self.policy,
                "overrides": self.overrides, "failed_grasps": len(self.picker.failed_grasps),
                "phase": self.phase, "picks": self.picks, "pick_views": self.pick_views,
                "pick_pushes": len(self.pick_pushes),
                "max_views": self.picker.max_views, "captures": int(self.picker.captures),
                "pending_frames": len(self.pending), "next_view": _view_json(self.next_view),
                "last_plan": self.last_doc, "hypotheses": hyps, "history": self.history[-HISTORY_SHOWN:],
                "history_total": len(self.history), "created": round(self.created, 3),
                "last_used": round(self.used, 3)}

    def brief(self) -> dict[str, Any]:
        return brief_of(self.meta())

    # ------------------------------------------------------------------------------- files
    @functools.cached_property
    def cfg_json(self) -> dict[str, Any]:
        """The effective config as JSON values (the config is frozen: made once)."""
        return self.cfg.model_dump(mode="json")

    def meta(self, gen: int | None = None) -> dict[str, Any]:
        """What ``cell.json`` holds (generation ``gen``, default the present one): all that is not
        arrays, and the effective config and model, checked at the next start."""
        return {"format": CELL_FORMAT, "id": self.id, "name": self.name, "token_digest": self.token_digest,
                "part": self.part.name, "policy": self.policy, "overrides": self.overrides,
                "config": self.cfg_json, "model": self.model,
                "created": self.created, "used": self.used,
                "picks": self.picks, "pick_views": self.pick_views, "phase": self.phase,
                "pick_pushes": self.pick_pushes, "used_views": list(self.picker.used_views),
                "next_view": _view_json(self.next_view),
                "last_doc": self.last_doc, "history_tail": self.history[-HISTORY_SHOWN:],
                "history_file": self.history_file, "outcomes": outcome_counts(self.history),
                "replies": self.replies,
                "failed_grasps": len(self.picker.failed_grasps), "frame_no": self.frame_no,
                "plan_no": self.plan_no, "files": self.files, "gen": self.gen if gen is None else gen}

    def remember(self, key: str | None, route: str, body: dict[str, Any]) -> dict[str, Any]:
        """Keep ``body`` as the answer to Idempotency-Key ``key`` (the last :data:`MAX_REPLIES`),
        saved with the change it answers."""
        if key:
            self.replies[key] = {"route": route, "body": body}
            for old in list(self.replies)[:-MAX_REPLIES]:
                del self.replies[old]
        return body

    def replay(self, key: str | None, route: str) -> dict[str, Any] | None:
        """The first answer given to ``key``, or None; a key reused for another request: 422."""
        got = self.replies.get(key) if key else None
        if got is None:
            return None
        if got["route"] != route:
            raise DataError(f"Idempotency-Key {key!r} was used for {got['route']}, not {route}: send a new "
                            "key for each new request")
        body: dict[str, Any] = got["body"]
        return body

    def save(self, root: Path) -> None:
        """Write what changed as the cell's next generation and switch ``cell.json`` to it
        (module doc): the Picker's arrays after a plan or an outcome, the frames after a frame."""
        from binpick.io.state import save_state

        d = private_dir(private_dir(root) / self.id)
        gen = self.gen + 1
        files = dict(self.files)
        flushes: list[Future[Any]] = []  # flushed in parallel while cell.json is written (module doc)
        if "picker" in self.dirty or not files:
            path = save_state(d / f"picker-{gen}.npz", self.picker, self.cfg, self.part, self.picks)
            flushes.append(_FLUSH.submit(synced, path))
            files["picker"] = gen
        if "frames" in self.dirty or not files.get("frames"):
            # pending frames, or the latest one alone: the latest is always the file's last
            frames = list(self.pending) or ([self.last_frame] if self.last_frame is not None else [])
            arrays: dict[str, Any] = {"n": np.array(len(frames))}
            for k, f in enumerate(frames):
                arrays[f"depth_{k}"], arrays[f"K_{k}"], arrays[f"T_{k}"] = f.depth, f.K, f.T_world_cam
            tmp = d / f".frames-{gen}.tmp.npz"
            np.savez(tmp, **arrays)
            flushes.append(_FLUSH.submit(lambda: os.replace(synced(tmp), d / f"frames-{gen}.npz")))
            files["frames"], files["in_frames"] = gen, len(frames)
        files["pending_from"] = files["in_frames"] - len(self.pending)  # pending: the file's last ones
        self.files = files
        if (history := self._append_history(d / "history.jsonl")) is not None:
            flushes.append(history)
        write_atomic(d / "cell.json", json.dumps(self.meta(gen), sort_keys=True), after=flushes)
        self.gen, self.dirty = gen, set()
        keep = (f"picker-{files['picker']}.npz", f"frames-{files['frames']}.npz")
        for old in d.glob("*.npz"):
            if old.name not in keep:
                old.unlink(missing_ok=True)

    def _append_history(self, path: Path) -> Future[Any] | None:
        """The picks not in ``history.jsonl`` yet appended to it (after cutting what a kill may
        have left beyond the last completed save); returns their flush to the disk, running (None:
        nothing new)."""
        done = self.history_file
        if len(self.history) == done["lines"]:
            return None
        text = "".join(json.dumps(h, sort_keys=True) + "\n" for h in self.history[done["lines"]:]).encode()
        fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
        try:
            os.ftruncate(fd, done["bytes"])
            os.lseek(fd, done["bytes"], os.SEEK_SET)
            os.write(fd, text)
        finally:
            os.close(fd)
        self.history_file = {"lines": len(self.history), "bytes": done["bytes"] + len(text)}
        return _FLUSH.submit(synced, path)

    def restore(self, d: Path, meta: dict[str, Any]) -> None:
        """Take the state of ``meta`` (``cell.json``) and its generation's arrays in ``d``."""
        from binpick.io.state import load_state

        gen = int(meta["gen"])
        files = dict(meta.get("files") or {"picker": gen, "frames": gen})
        load_state(d / f"picker-{files['picker']}.npz", self.picker, self.cfg, self.part)
        self.picker.used_views = [int(i) for i in meta.get("used_views", [])]
        try:
            with np.load(d / f"frames-{files['frames']}.npz", allow_pickle=False) as z:
                legacy = "n" not in z  # before files: n_pending frames, then the latest one
                n = int(z["n_pending"]) + bool(z["has_last"]) if legacy else int(z["n"])
                frames = [DepthFrame(z[f"depth_{k}"].astype(np.float32), z[f"K_{k}"].astype(np.float64),
                                     z[f"T_{k}"].astype(np.float64)) for k in range(n)]
                start = int(z["n_pending"]) if legacy else int(files["pending_from"])
        except (OSError, KeyError, ValueError) as exc:
            raise DataError(f"cell {self.id}: frames of generation {files['frames']} are damaged: "
                            f"{exc}") from None
        if legacy:
            self.pending, self.last_frame = frames[:start], (frames[-1] if len(frames) > start else None)
            files = {}  # written anew at the next change
        else:
            self.pending, self.last_frame = frames[start:], (frames[-1] if frames else None)
        self.files, self.dirty = files, set()
        self.picks, self.pick_views = int(meta["picks"]), int(meta["pick_views"])
        self.pick_pushes, self.rounds = list(meta.get("pick_pushes", [])), []
        self.phase = "outcome" if meta.get("phase") == "outcome" else "capture"
        self.next_view = _view_from_json(meta.get("next_view"))
        self.last_doc = meta.get("last_doc")
        if "history_file" in meta:  # the picks of the last completed save: history.jsonl's first bytes
            hf = {k: int(v) for k, v in meta["history_file"].items()}
            try:
                raw = b""
                if hf["bytes"]:
                    with open(d / "history.jsonl", "rb") as f:
                        raw = f.read(hf["bytes"])
                self.history = [json.loads(line) for line in raw.decode().splitlines()]
            except (OSError, ValueError) as exc:
                raise DataError(f"cell {self.id}: its history is damaged: {exc}") from None
            if len(self.history) != hf["lines"]:
                raise DataError(f"cell {self.id}: its history holds {len(self.history)} picks, not "
                                f"{hf['lines']}")
            self.history_file = hf
        else:  # before history.jsonl: in cell.json, written to the file at the next save
            self.history = list(meta.get("history", []))
        self.created, self.gen = float(meta.get("created", time.time())), gen
        self.used = float(meta.get("used", self.created))
        self.replies = dict(meta.get("replies", {}))
        self.frame_no, self.plan_no = int(meta.get("frame_no", 0)), int(meta.get("plan_no", 0))


def brief_of(meta: dict[str, Any]) -> dict[str, Any]:
    """A cell's line in ``GET /cells`` and on the page, from its ``cell.json`` (so a cell not
    loaded since the start is listed without building its Picker)."""
    doc = meta.get("last_doc") or {}
    g = doc.get("grasp")
    hist = meta.get("history_tail", meta.get("history", []))
    counts = meta.get("outcomes") or outcome_counts(hist)
    last = hist[-1] if hist else None
    reason = None if last is None else (last.get("outcome") or {}).get("reason") or last.get("stop")
    return {"id": meta["id"], "name": meta.get("name"), "part": meta["part"], "policy": meta["policy"],
            "phase": meta["phase"], "picks": meta["picks"],
            "successes": counts["successes"], "failures": counts["failures"],
            "failed_grasps": int(meta.get("failed_grasps", 0)),
            "last_action": doc.get("action"), "last_score": None if g is None else g.get("score"),
            "last_reason": reason,
            "last_pick_time": None if last is None else last.get("time"),
            "used": round(float(meta.get("used", meta.get("created", 0.0))), 3), "gen": int(meta["gen"]),
            "frame_no": int(meta.get("frame_no", 0)), "plan_no": int(meta.get("plan_no", 0)),
            "created": round(float(meta.get("created", 0.0)), 3)}


def outcome_counts(history: list[dict[str, Any]]) -> dict[str, int]:
    """Successes and (counted) failures among the reported outcomes of ``history``."""
    outcomes = [h["outcome"] for h in history if h.get("outcome")]
    return {"successes": sum(bool(o["success"]) for o in outcomes),
            "failures": sum(bool(o["valid"] and not o["success"]) for o in outcomes)}


def private_dir(path: Path) -> Path:
    """``path`` made (with its parents) and set to owner-only (0700)."""
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(path, 0o700)
    return path


def synced(path: Path) -> Path:
    """``path`` made owner-only (0600) and flushed to the disk (before it is renamed into place)."""
    os.chmod(path, 0o600)
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    return path


def write_atomic(path: Path, text: str, after: Sequence[Future[Any]] = ()) -> None:
    """Write ``text`` to ``path`` (0600) through a temporary file in the same folder, an fsync and
    a rename, then fsync the folder: on disk when this returns. ``after``: flushes of the files
    ``text`` names, running meanwhile; the rename waits for them all (and raises their error), so
    ``path`` never names a file that is not on the disk."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")  # 0600
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        wait(after)
        for job in after:
            job.result()
        os.replace(tmp, path)
    except BaseException:
        wait(after)
        Path(tmp).unlink(missing_ok=True)
        raise
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def remove_cell_files(root: Path, cell_id: str) -> None:
    d = root / cell_id
    if d.is_dir():
        shutil.rmtree(d, ignore_errors=True)
