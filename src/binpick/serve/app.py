"""The FastAPI application of ``binpick serve`` (see :mod:`binpick.serve`).

:func:`create_app` builds it from :class:`ServeSettings`. Planning and every other call that
touches a Picker runs in a thread pool sized to the cores; each cell has its own lock (requests
for one cell run one at a time, in order; cells run in parallel) and its own robot model (the
kinematics hold mutable solver data); the event loop only parses, authenticates and answers, so
``/health`` answers while plans run.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import re
import sys
import time
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

from fastapi import Depends, FastAPI, File, Query, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, Response
from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    generate_latest,
)
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from binpick.config import Config
from binpick.errors import BinPickError, ConfigError
from binpick.mix import require_one_kind
from binpick.serve.cells import (
    CELL_FORMAT,
    HISTORY_SHOWN,
    Cell,
    ConflictError,
    LimitError,
    brief_of,
    frame_from_upload,
    remove_cell_files,
)
from binpick.serve.security import digest, new_cell_id, new_token, same_digest, same_token

log = logging.getLogger("binpick.serve")
T = TypeVar("T")
_PATH = re.compile(r"(?<![\w.])/(?:[\w.+-]+/)+[\w.+-]*")


@dataclass(frozen=True)
class ServeSettings:
    """What ``binpick serve`` runs with. token: the operator's; state_dir: one folder per cell;
    model: the discriminator for ``"learned"`` cells (None: cells plan with the naive policy);
    workers: planning threads (default: the cores); max_body: bytes per request; max_cells;
    max_frames: frames a cell holds before a plan; idle_hours: a cell without a request for this
    long is removed (0: never); learn: the online-learning stores (``"online"`` cells, the default
    with it: each learns from every reported outcome into ``learn/<part>-<config hash>``, shared by
    the cells of that part and config, :class:`~binpick.learning.OnlineLearner`)."""

    cfg: Config
    token: str
    state_dir: Path
    model: Path | None = None
    workers: int | None = None
    max_body: int = 16 * 2**20
    max_cells: int = 16
    max_frames: int = 8
    idle_hours: float = 24.0
    learn: Path | None = None


# ------------------------------------------------------------------------------- requests
class CellCreate(BaseModel):
    """POST /cells: the part (built-in name), the policy and config overrides for this cell."""

    model_config = ConfigDict(extra="forbid")
    name: str | None = Field(None, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$",
                             description="the controller's name for the cell: registering it again returns "
                             "the same cell (with a new token), so a controller may register at every boot")
    part: Literal["rect", "cyl"] = Field("rect", description="built-in part")
    policy: Literal["learned", "naive", "online"] | None = Field(
        None, description="learned: the service's --model; naive: highest stability index; online: learns "
        "from every reported outcome (the service's --learn store) (default: online with --learn, else "
        "learned when the service has a model)")
    config: dict[str, bool | int | float | str | list[float]] = Field(
        default_factory=dict, max_length=32,
        description="dotted config overrides on the service's config, e.g. {\"views.max_views\": 2}")


class Outcome(BaseModel):
    """POST /cells/{id}/outcome: what the robot reports after executing the grasp."""

    model_config = ConfigDict(extra="forbid")
    success: bool = Field(description="the part left the bin with the hand")
    valid: bool = Field(True, description="the attempt counts (false: e.g. the robot faulted)")
    reason: str = Field("", max_length=200, description="free text from the controller")
    finger_contact: bool | None = Field(None, description="a finger touched a part before closing, if known")


class ErrorBody(BaseModel):
    error: str
    detail: Any = None


ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorBody, "description": text} for code, text in (
        (400, "a malformed body (e.g. a broken multipart upload)"), (401, "no or wrong token"),
        (403, "a token of another cell"), (404, "unknown cell"),
        (409, "not possible in the cell's present phase, or a cap reached"), (413, "request too large"),
        (422, "invalid input"))}


class ApiError(Exception):
    def __init__(self, status: int, error: str, detail: Any = None) -> None:
        super().__init__(error)
        self.status, self.error, self.detail = status, error, detail


def _scrub(text: str) -> str:
    """A message with server paths replaced by their last component."""
    return _PATH.sub(lambda m: Path(m.group(0)).name or "<path>", text)


# ------------------------------------------------------------------------------- metrics
class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter("binpick_requests", "HTTP requests", ["method", "route", "status"],
                                registry=self.registry)
        self.errors = Counter("binpick_errors", "HTTP responses with a 4xx or 5xx status",
                              ["route", "status"], registry=self.registry)
        self.plan = Histogram("binpick_plan_seconds", "planning time of POST /cells/{id}/plan (s)",
                              buckets=(0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 30, 60), registry=self.registry)
        self.cells = Gauge("binpick_cells", "registered cells", registry=self.registry)


class Guard:
    """ASGI middleware: caps the request body (413 as JSON) and counts requests per route."""

    def __init__(self, app: ASGIApp, max_body: int, metrics: Metrics) -> None:
        self.app, self.max_body, self.metrics = app, max_body, metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = {"code": 500, "sent": False}
        for k, v in scope.get("headers", []):
            if k == b"content-length":
                try:
                    too_big = int(v) > self.max_body
                except ValueError:
                    too_big = True
                if too_big:
                    await self._reject(scope, send, status)
                    self._count(scope, 413)
                    return
        # read the whole body first (at most max_body bytes), so a chunked upload is capped too
        chunks: list[bytes] = []
        seen = 0
        more = scope.get("method") in ("POST", "PUT", "PATCH")
        while more:
            msg = await receive()
            if msg["type"] != "http.request":
                return  # the client went away
            chunks.append(msg.get("body", b""))
            seen += len(chunks[-1])
            more = bool(msg.get("more_body", False))
            if seen > self.max_body:
                await self._reject(scope, send, status)
                self._count(scope, 413)
                return
        body = b"".join(chunks)
        given = False

        async def replay() -> Message:
            nonlocal given
            if more is False and not given and scope.get("method") in ("POST", "PUT", "PATCH"):
                given = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        async def sending(msg: Message) -> None:
            if msg["type"] == "http.response.start":
                status["code"], status["sent"] = int(msg["status"]), True
            await send(msg)

        try:
            await self.app(scope, replay, sending)
        finally:
            self._count(scope, status["code"])

    async def _reject(self, scope: Scope, send: Send, status: dict[str, Any]) -> None:
        body = json.dumps({"error": "request too large",
                           "detail": f"the body is capped at {self.max_body} bytes"}).encode()
        status["code"], status["sent"] = 413, True
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"), (b"connection", b"close"),
                                (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})

    def _count(self, scope: Scope, code: int) -> None:
        route = scope.get("route")
        name = getattr(route, "path", None) or "unmatched"
        self.metrics.requests.labels(scope.get("method", "?"), name, str(code)).inc()
        if code >= 400:
            self.metrics.errors.labels(name, str(code)).inc()


# ------------------------------------------------------------------------------- service
class StaleCellError(BinPickError):
    """A stored cell made under another config or model than this start's (refused at start-up)."""


def model_identity(path: Path | None) -> dict[str, str] | None:
    """The discriminator file's name and SHA-256 (what a learned cell records it planned with)."""
    if path is None:
        return None
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(2**20), b""):
            h.update(block)
    return {"file": path.name, "sha256": h.hexdigest()}


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(d, dict):
        return {prefix: d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def config_differences(stored: dict[str, Any], now: dict[str, Any], most: int = 3) -> list[str]:
    """``key: stored X, now Y`` for the first ``most`` dotted keys that differ. A key the stored
    config lacks (the cell was made by a binpick without it) counts only when its value now is not
    the schema's default: the default keeps the behaviour the cell was made with."""
    a, b = _flat(stored), _flat(now)
    new_defaults = _flat(Config().model_dump(mode="json"))
    keys = sorted(k for k in set(a) | set(b) if a.get(k, "<absent>") != b.get(k, "<absent>")
                  and not (k not in a and k in new_defaults and b.get(k) == new_defaults[k]))
    return [f"{k}: stored {a.get(k, '<absent>')!r}, now {b.get(k, '<absent>')!r}" for k in keys[:most]]


class Service:
    """The cells, their locks, the planning pool and the files (module doc).

    At the start the cells' ``cell.json`` are read (not their Pickers: :meth:`scan`), so /health
    answers at once; a cell's Picker is built and restored at its first request (:meth:`load`)."""

    def __init__(self, settings: ServeSettings) -> None:
        self.s = settings
        self.cells: dict[str, Cell] = {}  # loaded
        self.stored: dict[str, dict[str, Any]] = {}  # cell.json of the cells not loaded since the start
        self.broken: dict[str, str] = {}  # cells whose files could not be restored, and why
        self.locks: dict[str, asyncio.Lock] = {}
        self.pool = ThreadPoolExecutor(max_workers=settings.workers or os.cpu_count() or 1,
                                       thread_name_prefix="binpick-plan")
        self.metrics = Metrics()
        self.root = settings.state_dir / "cells"
        self.model = model_identity(settings.model)
        self._forests: dict[tuple[str, str], Any] = {}
        self.creating = 0

    async def run(self, fn: Callable[[], T]) -> T:
        return await asyncio.get_running_loop().run_in_executor(self.pool, fn)

    # ----------------------------------------------------------------------- cells
    def ids(self) -> list[str]:
        return [*self.cells, *self.stored]

    def meta_of(self, cid: str) -> dict[str, Any]:
        cell = self.cells.get(cid)
        return cell.meta() if cell is not None else self.stored[cid]

    def by_name(self, name: str) -> str | None:
        return next((cid for cid in self.ids() if self._field(cid, "name") == name), None)

    def _field(self, cid: str, key: str) -> Any:
        cell = self.cells.get(cid)
        return getattr(cell, key) if cell is not None else self.stored[cid].get(key)

    def _forest(self, cfg: Config, part: Any) -> Any:
        from binpick.grasping.discriminator import Discriminator
        from binpick.grasping.swept import FeatureParams

        assert self.s.model is not None
        key = (cfg.model_dump_json(), part.name)
        if key not in self._forests:
            params = FeatureParams.from_config(cfg.grasping, cfg.hand)
            self._forests[key] = Discriminator.load(self.s.model, params, part.name)
        return self._forests[key]

    def cell_config(self, overrides: dict[str, Any]) -> Config:
        from binpick.config import replace

        return replace(self.s.cfg, **overrides) if overrides else self.s.cfg

    def resolve_policy(self, policy: str | None) -> str:
        return policy or ("online" if self.s.learn is not None else "learned" if self.s.model is not None
                          else "naive")

    def build_cell(self, cell_id: str, token_digest: str, part_name: str, policy: str | None,
                   overrides: dict[str, Any], name: str | None = None) -> Cell:
        """A new Cell with its own Picker and robot model (in a worker thread)."""
        from binpick.io.frames import check_part
        from binpick.parts import get_part
        from binpick.picking import Picker
        from binpick.robot import RobotModel

        cfg = self.cell_config(overrides)
        require_one_kind(cfg, "a binpick serve cell")
        part = get_part(part_name)
        check_part(part, cfg.bin)
        policy = self.resolve_policy(policy)
        if policy == "learned" and self.s.model is None:
            raise ConfigError("policy 'learned' needs a discriminator: start binpick serve with "
                              "--model M.skops")
        if policy == "online" and self.s.learn is None:
            raise ConfigError("policy 'online' needs a learning store: start binpick serve with --learn DIR")
        forest = self._forest(cfg, part) if policy == "learned" else None
        picker = Picker.from_config(cfg, part, forest, robot_model=RobotModel.from_config(cfg))
        if policy == "online":
            from binpick.config import config_hash
            from binpick.learning import OnlineLearner

            assert self.s.learn is not None
            OnlineLearner.attach(picker, self.s.learn / f"{part.name}-{config_hash(cfg)}")
        return Cell(cell_id, token_digest, part, policy, dict(overrides), cfg, picker, name=name,
                    model=self.model if policy == "learned" else None)

    def mismatch(self, meta: dict[str, Any]) -> str | None:
        """Why a stored cell cannot continue under this start's config and model, or None."""
        try:
            now = self.cell_config(dict(meta.get("overrides", {}))).model_dump(mode="json")
        except BinPickError as exc:
            return f"its overrides do not apply to this config: {_scrub(str(exc))}"
        diff = config_differences(meta["config"], now) if "config" in meta else []
        if diff:
            return "it was made with another config (" + "; ".join(diff) + ")"
        if meta.get("policy") == "online" and self.s.learn is None:
            return "it learns online (policy online), and this start has no --learn"
        if meta.get("policy") == "learned":
            was = meta.get("model") or {}
            if self.model is None:
                return (f"it plans with the learned policy of --model {was.get('file', '?')} (sha256 "
                        f"{str(was.get('sha256', '?'))[:12]}), and this start has no --model")
            if was and was.get("sha256") != self.model["sha256"]:
                return (f"model: stored {was.get('file')} (sha256 {str(was.get('sha256'))[:12]}), now "
                        f"{self.model['file']} (sha256 {self.model['sha256'][:12]})")
        return None

    def scan(self) -> list[str]:
        """Read every stored ``cell.json`` (the Pickers are built later, :meth:`load`); remove the
        cells idle longer than the expiry. A cell made under another config or model stops the
        start with a StaleCellError naming it and the first fields that differ. Returns messages."""
        msgs: list[str] = []
        stale: list[str] = []
        if not self.root.is_dir():
            return msgs
        for d in sorted(self.root.iterdir()):
            f = d / "cell.json"
            if not f.is_file():
                continue
            try:
                meta = json.loads(f.read_text())
                cid, _ = str(meta["id"]), str(meta["token_digest"])
                if cid != d.name or meta.get("format") != CELL_FORMAT:
                    raise ValueError(f"not a {CELL_FORMAT} file of cell {d.name}")
            except (OSError, ValueError, KeyError, TypeError) as exc:
                msgs.append(f"cell {d.name} not restored: {_scrub(str(exc))}")
                continue
            who = f"cell {cid}" + (f" ({meta['name']!r})" if meta.get("name") else "")
            if self.idle_expired(meta):
                remove_cell_files(self.root, cid)
                since = time.strftime("%Y-%m-%d %H:%M", time.gmtime(float(meta.get("used", 0))))
                msgs.append(f"{who} expired (idle since {since} UTC): removed")
                continue
            why = self.mismatch(meta)
            if why is not None:
                stale.append(f"{who}: {why}")
                continue
            self.stored[cid] = meta
            self.locks[cid] = asyncio.Lock()
        if stale:
            raise StaleCellError("stored cells do not match this start (start with their --config and "
                                 "--model, or DELETE them first / remove their folders under "
                                 "STATE_DIR/cells): " + " | ".join(stale))
        self.metrics.cells.set(len(self.ids()))
        return msgs

    def load(self, cid: str) -> Cell:
        """Build and restore a stored cell's Picker (in a worker thread; under the cell's lock)."""
        meta = self.stored[cid]
        try:
            cell = self.build_cell(cid, str(meta["token_digest"]), str(meta["part"]), str(meta["policy"]),
                                   dict(meta.get("overrides", {})), meta.get("name"))
            cell.restore(self.root / cid, meta)
        except (BinPickError, OSError, ValueError, KeyError, TypeError) as exc:
            self.broken[cid] = _scrub(str(exc))
            raise ApiError(409, "cell not restored", self.broken[cid]) from None
        self.cells[cid] = cell
        del self.stored[cid]
        return cell

    def idle_expired(self, meta: dict[str, Any], now: float | None = None) -> bool:
        ttl = self.s.idle_hours * 3600.0
        used = float(meta.get("used", meta.get("created", 0.0)))
        return ttl > 0 and (time.time() if now is None else now) - used > ttl

    async def expire(self) -> list[str]:
        """Forget the cells idle longer than ``idle_hours`` (not one in use)."""
        gone = []
        for cid in self.ids():
            lock = self.locks.get(cid)
            if lock is None or lock.locked() or not self.idle_expired(self.meta_of(cid)):
                continue
            await self.forget(cid)
            gone.append(cid)
        return gone

    async def forget(self, cid: str) -> None:
        async with self.locks[cid]:
            cell = self.cells.pop(cid, None)
            if cell is None and self.stored.pop(cid, None) is None:
                raise ApiError(404, "unknown cell", "the cell was deleted")
            self.broken.pop(cid, None)

            def remove() -> None:
                remove_cell_files(self.root, cid)
                if cell is not None:
                    cell.picker.close()

            await self.run(remove)
        self.locks.pop(cid, None)
        self.metrics.cells.set(len(self.ids()))

    def save(self, cell: Cell) -> None:
        cell.save(self.root)

    # ----------------------------------------------------------------------- auth
    def caller(self, request: Request) -> str:
        """"operator" or the id of the cell whose token was given; 401 otherwise."""
        header = request.headers.get("authorization", "")
        scheme, _, token = header.partition(" ")
        token = token.strip()
        if scheme.lower() != "bearer" or not token:
            raise ApiError(401, "missing token", "send 'Authorization: Bearer <token>'")
        if same_token(token, self.s.token):
            return "operator"
        for cid in self.ids():
            if same_digest(token, str(self._field(cid, "token_digest"))):
                return cid
        raise ApiError(401, "wrong token", "the token is neither the service's nor a cell's")

    def known(self, request: Request, cell_id: str) -> str:
        who = self.caller(request)
        if who != "operator" and who != cell_id:
            raise ApiError(403, "forbidden", "this token belongs to another cell")
        if cell_id not in self.locks:
            raise ApiError(404, "unknown cell", "no cell with this id")
        return cell_id

    async def cell(self, cid: str) -> Cell:
        """The loaded cell ``cid`` (loaded now if it was not since the start)."""
        if cid not in self.cells:
            async with self.locks[cid]:
                if cid in self.broken:
                    raise ApiError(409, "cell not restored", self.broken[cid])
                if cid not in self.cells:
                    if cid not in self.stored:
                        raise ApiError(404, "unknown cell", "the cell was deleted")
                    await self.run(lambda: self.load(cid))
        return self.cells[cid]


def _status_of(exc: BinPickError) -> int:
    if isinstance(exc, ConflictError):
        return 409
    if isinstance(exc, LimitError):
        return 413 if "pixel cap" in str(exc) else 409
    return 422


# ------------------------------------------------------------------------------- answers
class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")


class Health(BaseModel):
    status: Literal["ok"]
    cells: int = Field(description="cells registered (loaded or not)")
    loaded: int = Field(description="cells whose Picker is in memory (a stored cell loads at its first "
                        "request)")
    broken: int = Field(description="stored cells whose files could not be restored (GET /cells lists them)")
    version: str


class CellBrief(_Open):
    id: str
    name: str | None = None
    part: str
    policy: str
    phase: str
    picks: int
    successes: int
    failures: int
    failed_grasps: int = Field(description="grasps that failed in this bin (not proposed again)")
    last_action: str | None = None
    last_score: float | None = None
    last_reason: str | None = Field(None, description="the last pick's reported reason or why it stopped")
    last_pick_time: float | None = Field(None, description="the last pick's end, Unix seconds")
    used: float = Field(description="the cell's last request, Unix seconds (the idle expiry counts from it)")
    loaded: bool = True
    broken: str | None = Field(None, description="why the cell's files could not be restored")


class CellList(BaseModel):
    cells: list[CellBrief]
    max_cells: int
    idle_hours: float


class View(_Open):
    index: int
    T_world_cam: list[list[float]]
    rule: str
    score: int


class CellView(_Open):
    id: str
    name: str | None = None
    phase: str
    picks: int
    next_view: View | None = None
    last_plan: dict[str, Any] | None = None
    history: list[dict[str, Any]] = Field(description=f"the last {HISTORY_SHOWN} picks (all: .../history)")
    history_total: int


class CellCreated(BaseModel):
    id: str
    token: str = Field(description="the cell's own token (shown once; registering the name again gives a "
                       "new one)")
    existing: bool = Field(description="the name was registered already: the same cell, its state kept")
    cell: CellView


class FrameAck(BaseModel):
    cell: str
    pending_frames: int
    width: int
    height: int


class PushBase(_Open):
    frame: str = Field(description="the robot's base link")
    tcp: dict[str, Any] = Field(description="the stroke's start T_base_tcp: position, quat_xyzw, matrix")
    pre_grasp: dict[str, Any] = Field(description="approach_distance above the start: the descent "
                                      "starts here")
    end: dict[str, Any] = Field(description="the TCP pose at the end of the stroke")
    direction: list[float] = Field(description="the stroke's unit direction in the base frame")
    joints: list[float] | None = Field(description="the picking arm's joints at the start (rad), None: "
                                       "not reachable without collision")


class Push(_Open):
    """The push a controller makes for ``action: "push"``: the fingers closed, the hand descends along
    its tool z from ``T_world_approach`` to ``T_world_tcp`` (it may stop early on a part), moves
    ``distance`` along ``direction`` keeping its orientation (to ``T_world_end``), then rises back;
    then the controller captures again (``next_view``). Poses in the bin's frame; ``base``: in the
    robot's base frame."""

    T_world_tcp: list[list[float]]
    T_world_approach: list[list[float]]
    T_world_end: list[list[float]]
    direction: list[float] = Field(description="unit horizontal vector (world)")
    distance: float = Field(description="the stroke, m")
    approach_distance: float = Field(description="m above the start along -tool z")
    mode: Literal["push", "drag"] = Field(description="push: from beside the part; drag: pressed on its top")
    why: str = Field(description="'target' or 'resting on the target'")
    hypothesis: int = Field(description="the pose hypothesis pushed")
    trigger: Literal["predicted failure", "no feasible grasp"]
    base: PushBase


class Plan(_Open):
    cell: str
    action: Literal["execute", "capture", "push", "skip", "attention", "stop"] = Field(
        description="execute the grasp; capture at next_view; push (views.on_failure 'push'): make the "
        "push, fingers closed, then capture at next_view (the pick's first view again); skip, attention, "
        "stop: the pick ends, nothing to execute")
    grasp: dict[str, Any] | None
    push: Push | None = Field(None, description="with action 'push': the push to make")
    pushes: int = Field(0, description="pushes made in this pick (views.max_pushes at most)")
    pushes_left: int = Field(0, description="pushes this pick may still make")
    views_used: int
    views_left: int
    next_view: View | None = None
    repeated: bool = Field(False, description="the plan of the grasp waiting for its outcome, given again")


class OutcomeAck(BaseModel):
    cell: str
    picks: int
    phase: str
    next_view: View | None = None


class HistoryPage(BaseModel):
    total: int
    offset: int
    limit: int
    items: list[dict[str, Any]]


class Deleted(BaseModel):
    deleted: str


KEY_HEADER = "Idempotency-Key"


def create_app(settings: ServeSettings, restore: bool = True) -> FastAPI:
    """The service's app (module doc); with ``restore`` the stored cells are read first (a
    StaleCellError when one does not match this config or model)."""
    from binpick import __version__

    svc = Service(settings)
    if restore:
        for msg in svc.scan():
            print(f"binpick serve: {msg}", file=sys.stderr, flush=True)

    async def expiry_loop() -> None:
        period = min(max(settings.idle_hours * 360.0, 1.0), 600.0)
        while True:
            await asyncio.sleep(period)
            for cid in await svc.expire():
                print(f"binpick serve: cell {cid} expired (idle over {settings.idle_hours:g} h): removed",
                      file=sys.stderr, flush=True)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        task = asyncio.create_task(expiry_loop()) if settings.idle_hours > 0 else None
        yield
        if task is not None:
            task.cancel()
        svc.pool.shutdown(wait=False, cancel_futures=True)

    app = FastAPI(title="binpick serve", version=__version__, lifespan=lifespan, docs_url=None,
                  redoc_url=None, openapi_url=None,
                  description="The binpick planner as a service: a cell controller registers a cell, posts "
                  "depth frames, asks for the next grasp (or the next sensor pose) and reports each pick's "
                  "outcome. Every endpoint but /health and the operator page's shell needs "
                  "'Authorization: Bearer <token>'. Every error is JSON {error, detail}. A POST with an "
                  f"'{KEY_HEADER}' header that is sent again gets its first answer again; each change is "
                  "on disk before its answer is sent.")
    app.state.service = svc
    app.add_middleware(Guard, max_body=settings.max_body, metrics=svc.metrics)

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
        return JSONResponse({"error": exc.error, "detail": exc.detail}, exc.status, headers=headers)

    @app.exception_handler(BinPickError)
    async def _binpick_error(request: Request, exc: BinPickError) -> JSONResponse:
        return JSONResponse({"error": type(exc).__name__, "detail": _scrub(str(exc))}, _status_of(exc))

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        detail = [{"loc": [str(x) for x in e.get("loc", ())], "msg": _scrub(str(e.get("msg", "")))}
                  for e in exc.errors()][:20]
        return JSONResponse({"error": "invalid request", "detail": detail}, 422)

    @app.exception_handler(HTTPException)  # the framework's own: 404 no route, 405, 400 bad multipart
    async def _http(request: Request, exc: HTTPException) -> JSONResponse:
        import http

        try:
            text = {404: "no such endpoint"}.get(exc.status_code, http.HTTPStatus(exc.status_code).phrase)
        except ValueError:
            text = "http error"
        detail = None if str(exc.detail).lower() == text.lower() else _scrub(str(exc.detail))
        return JSONResponse({"error": text.lower(), "detail": detail}, exc.status_code, headers=exc.headers)

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception) -> JSONResponse:
        log.exception("internal error on %s %s", request.method, request.url.path)
        return JSONResponse({"error": "internal error", "detail": "see the service's log"}, 500)

    async def locked(cell: Cell, fn: Callable[[], T], touch: bool = False) -> T:
        """``fn`` in a worker under the cell's lock; ``touch``: a controller's request (the idle
        expiry counts from it; the operator's reads do not)."""
        async with svc.locks[cell.id]:
            if svc.cells.get(cell.id) is not cell:
                raise ApiError(404, "unknown cell", "the cell was deleted")
            if touch:
                cell.used = time.time()
            return await svc.run(fn)

    def operator(who: str = Depends(svc.caller)) -> None:
        if who != "operator":
            raise ApiError(403, "forbidden", "this endpoint needs the service's token, not a cell's")

    Op = Depends(operator)

    def idem_key(request: Request) -> str | None:
        key = request.headers.get(KEY_HEADER)
        if key is not None and not 1 <= len(key) <= 128:
            raise ApiError(422, "invalid request", f"{KEY_HEADER} must be 1 to 128 characters")
        return key

    Key = Depends(idem_key)

    # ------------------------------------------------------------------------- public
    @app.get("/health", summary="Liveness (no token)", response_model=Health)
    async def health() -> dict[str, Any]:
        return {"status": "ok", "cells": len(svc.ids()), "loaded": len(svc.cells), "broken": len(svc.broken),
                "version": __version__}

    @app.get("/", response_class=HTMLResponse, summary="The operator page (its data needs the token)")
    async def page() -> HTMLResponse:
        from binpick.serve.page import page_html

        csp = ("default-src 'self'; img-src 'self' blob:; style-src 'unsafe-inline'; "
               "script-src 'unsafe-inline'")
        return HTMLResponse(page_html(), headers={"Cache-Control": "no-store",
                                                  "Content-Security-Policy": csp})

    # ------------------------------------------------------------------------- operator
    @app.get("/openapi.json", dependencies=[Op], include_in_schema=False)
    async def openapi() -> JSONResponse:
        return JSONResponse(app.openapi())

    @app.get("/metrics", dependencies=[Op], summary="Prometheus metrics", response_class=Response,
             responses={**ERRORS, 200: {"content": {"text/plain": {}}}})
    async def metrics() -> Response:
        svc.metrics.cells.set(len(svc.ids()))
        return Response(generate_latest(svc.metrics.registry), media_type=CONTENT_TYPE_LATEST)

    def created(cell: Cell, token: str, existing: bool) -> JSONResponse:
        body = {"id": cell.id, "token": token, "existing": existing, "cell": cell.summary()}
        return JSONResponse(body, 200 if existing else 201)

    @app.post("/cells", dependencies=[Op], status_code=201, responses={**ERRORS, 200: {
              "model": CellCreated, "description": "the name was registered already: the same cell"}},
              response_model=CellCreated, summary="Register a cell (or, by its name, find it again)")
    async def create_cell(body: CellCreate) -> JSONResponse:
        token = new_token()
        if body.name is not None and (cid := svc.by_name(body.name)) is not None:
            cell = await svc.cell(cid)
            want = (body.part, svc.resolve_policy(body.policy), dict(body.config))
            if want != (cell.part.name, cell.policy, cell.overrides):
                raise ApiError(409, "name taken", f"cell {body.name!r} exists with part {cell.part.name}, "
                               f"policy {cell.policy}, config {cell.overrides}: DELETE it first to register "
                               "it anew")

            def rotate() -> None:  # the first token was shown once: a new one, the old one stops working
                cell.token_digest = digest(token)
                svc.save(cell)

            await locked(cell, rotate, touch=True)
            return created(cell, token, True)
        if len(svc.ids()) + svc.creating >= settings.max_cells:
            await svc.expire()
        if len(svc.ids()) + svc.creating >= settings.max_cells:
            raise ApiError(409, "cell limit reached",
                           f"the service holds {settings.max_cells} cells at most: DELETE one first (or give "
                           "cells a name: registering a name again returns its cell)")
        cid = new_cell_id()
        svc.creating += 1
        try:
            def build() -> Cell:
                cell = svc.build_cell(cid, digest(token), body.part, body.policy, dict(body.config),
                                      body.name)
                cell.start()
                svc.save(cell)
                return cell

            cell = await svc.run(build)
        finally:
            svc.creating -= 1
        svc.cells[cid] = cell
        svc.locks[cid] = asyncio.Lock()
        svc.metrics.cells.set(len(svc.ids()))
        return created(cell, token, False)

    @app.get("/cells", dependencies=[Op], responses=ERRORS, response_model=CellList, summary="List the cells")
    async def list_cells() -> dict[str, Any]:
        cells = [brief_of(svc.meta_of(cid)) | {"loaded": cid in svc.cells, "broken": svc.broken.get(cid)}
                 for cid in svc.ids()]
        return {"cells": cells, "max_cells": settings.max_cells, "idle_hours": settings.idle_hours}

    # ------------------------------------------------------------------------- one cell
    async def cell_dep(request: Request, cell_id: str) -> Cell:
        return await svc.cell(svc.known(request, cell_id))

    CellDep = Depends(cell_dep)

    @app.get("/cells/{cell_id}", responses=ERRORS, response_model=CellView,
             summary="A cell: phase, next sensor pose, last plan, poses, the last picks")
    async def get_cell(cell: Cell = CellDep) -> dict[str, Any]:
        return await locked(cell, cell.summary)

    @app.get("/cells/{cell_id}/history", responses=ERRORS, response_model=HistoryPage,
             summary="The cell's picks, oldest first, a page at a time")
    async def history(cell: Cell = CellDep, offset: Annotated[int, Query(ge=0)] = 0,
                      limit: Annotated[int, Query(ge=1, le=500)] = 50) -> dict[str, Any]:
        return {"total": len(cell.history), "offset": offset, "limit": limit,
                "items": cell.history[offset:offset + limit]}

    @app.delete("/cells/{cell_id}", responses=ERRORS, response_model=Deleted,
                summary="Forget a cell and its files")
    async def delete_cell(request: Request, cell_id: str) -> dict[str, Any]:
        await svc.forget(svc.known(request, cell_id))
        return {"deleted": cell_id}

    @app.post("/cells/{cell_id}/frames", responses=ERRORS, response_model=FrameAck,
              summary="Post one depth frame (16-bit PNG with depth_scale, float32 NPY or TIFF, and "
              "camera.json); a frame the frame guard refuses (the bin not where the camera model says) is a "
              "422 and is not kept")
    async def post_frame(depth: Annotated[UploadFile, File(description="depth image")],
                         camera: Annotated[UploadFile, File(description="camera.json: K, T_world_cam, width, "
                                                            "height, depth_scale")],
                         cell: Cell = CellDep, key: str | None = Key) -> dict[str, Any]:
        from binpick.perception.guard import guard_frame

        raw_depth, raw_cam = await depth.read(), await camera.read()

        def add() -> dict[str, Any]:
            if (got := cell.replay(key, "frames")) is not None:
                return got
            frame = frame_from_upload(raw_depth, raw_cam, cell.cfg)
            guard_frame(frame, cell.cfg)  # a frame the plan would refuse is never kept (the frame guard)
            cell.add_frame(frame, settings.max_frames)
            doc = cell.remember(key, "frames", {"cell": cell.id, "pending_frames": len(cell.pending),
                                                "width": frame.width, "height": frame.height})
            svc.save(cell)
            return doc

        return await locked(cell, add, touch=True)

    @app.post("/cells/{cell_id}/plan", responses=ERRORS, response_model=Plan,
              summary="Plan on the posted frames: the best grasp (binpick plan's JSON) and the action: "
              "execute, capture (next_view), push (the push, then capture at next_view), skip, attention "
              "or stop. While a grasp waits for its outcome: that plan again")
    async def plan(cell: Cell = CellDep, key: str | None = Key) -> dict[str, Any]:
        def run() -> dict[str, Any]:
            if (got := cell.replay(key, "plan")) is not None:
                return got
            t0 = time.perf_counter()
            doc = cell.plan()
            if not doc.get("repeated"):
                svc.metrics.plan.observe(time.perf_counter() - t0)
            cell.remember(key, "plan", doc)
            svc.save(cell)  # the round, the kept state and this answer: on disk before it is sent
            return doc

        return await locked(cell, run, touch=True)

    @app.post("/cells/{cell_id}/outcome", responses=ERRORS, response_model=OutcomeAck,
              summary="Report the executed grasp's outcome")
    async def outcome(body: Outcome, cell: Cell = CellDep, key: str | None = Key) -> dict[str, Any]:
        def run() -> dict[str, Any]:
            if (got := cell.replay(key, "outcome")) is not None:
                return got
            cell.outcome(body.success, body.valid, body.reason, body.finger_contact)
            doc = cell.remember(key, "outcome", {"cell": cell.id, "picks": cell.picks, "phase": cell.phase,
                                                 "next_view": cell.summary()["next_view"]})
            svc.save(cell)  # applied and on disk before it is acknowledged
            return doc

        return await locked(cell, run, touch=True)

    async def picture(request: Request, cell: Cell, what: str, version: int, view: Callable[[Cell], Any],
                      render: Callable[[Any], bytes]) -> Response:
        """A cell's picture, drawn once per version (what it shows is copied under the cell's lock,
        drawn without it); 304 to a client that holds this version."""
        from binpick.serve.page import keep, kept_picture

        tag = f'"{cell.id[-8:]}-{what}-{version}"'
        headers = {"Cache-Control": "private, no-cache", "ETag": tag}
        if request.headers.get("if-none-match") == tag:
            return Response(status_code=304, headers=headers)
        key = str(version)
        got = await locked(cell, lambda: kept_picture(cell, what, key) or (key, view(cell)))
        if not isinstance(got, bytes):
            key, seen = got
            got = keep(cell, what, key, await svc.run(lambda: render(seen)))
        return Response(got, media_type="image/png", headers=headers)

    PNG = {**ERRORS, 200: {"content": {"image/png": {}}},
           304: {"description": "the client's copy is current"}}

    @app.get("/cells/{cell_id}/depth.png", responses=PNG, response_class=Response,
             summary="The latest depth frame, false colour (ETag: 304 while it has not changed)")
    async def depth_png(request: Request, cell: Cell = CellDep) -> Response:
        from binpick.serve.page import depth_png, depth_view

        if cell.last_frame is None:
            raise ApiError(404, "no frame yet", "POST .../frames first")
        return await picture(request, cell, "depth", cell.frame_no, depth_view, depth_png)

    @app.get("/cells/{cell_id}/scene.png", responses=PNG, response_class=Response,
             summary="Top view: merged cloud by segment, estimated poses, chosen grasp (ETag: 304 while it "
             "has not changed)")
    async def scene_png(request: Request, cell: Cell = CellDep) -> Response:
        from binpick.serve.page import scene_png, scene_view

        return await picture(request, cell, "scene", cell.plan_no, scene_view, scene_png)

    def schema() -> dict[str, Any]:
        if app.openapi_schema is None:
            from fastapi.openapi.utils import get_openapi

            doc = get_openapi(title=app.title, version=app.version, description=app.description,
                              routes=app.routes)
            doc.setdefault("components", {})["securitySchemes"] = {
                "bearer": {"type": "http", "scheme": "bearer",
                           "description": "the service's token (--token-file) or a cell's (POST /cells)"}}
            for path, ops in doc.get("paths", {}).items():
                for op in ops.values():
                    op["security"] = [] if path in ("/", "/health") else [{"bearer": []}]
            app.openapi_schema = doc
        return app.openapi_schema

    app.openapi = schema  # type: ignore[method-assign]
    return app
