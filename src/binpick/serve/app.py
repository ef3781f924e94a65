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

from fastapi import Depends, FastAPI, File, Request, UploadFile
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
from binpick.serve.cells import Cell, ConflictError, LimitError, frame_from_upload, remove_cell_files
from binpick.serve.security import digest, new_cell_id, new_token, same_digest, same_token

log = logging.getLogger("binpick.serve")
T = TypeVar("T")
_PATH = re.compile(r"(?<![\w.])/(?:[\w.+-]+/)+[\w.+-]*")


@dataclass(frozen=True)
class ServeSettings:
    """What ``binpick serve`` runs with. token: the operator's; state_dir: one folder per cell;
    model: the discriminator for ``"learned"`` cells (None: cells plan with the naive policy);
    workers: planning threads (default: the cores); max_body: bytes per request; max_cells;
    max_frames: frames a cell holds before a plan."""

    cfg: Config
    token: str
    state_dir: Path
    model: Path | None = None
    workers: int | None = None
    max_body: int = 16 * 2**20
    max_cells: int = 16
    max_frames: int = 8


# ------------------------------------------------------------------------------- requests
class CellCreate(BaseModel):
    """POST /cells: the part (built-in name), the policy and config overrides for this cell."""

    model_config = ConfigDict(extra="forbid")
    part: Literal["rect", "cyl"] = Field("rect", description="built-in part")
    policy: Literal["learned", "naive"] | None = Field(
        None, description="learned: the service's --model; naive: highest stability index (default: learned "
        "when the service has a model)")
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
        (401, "no or wrong token"), (403, "a token of another cell"), (404, "unknown cell"),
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
class Service:
    """The cells, their locks, the planning pool and the files (module doc)."""

    def __init__(self, settings: ServeSettings) -> None:
        self.s = settings
        self.cells: dict[str, Cell] = {}
        self.locks: dict[str, asyncio.Lock] = {}
        self.pool = ThreadPoolExecutor(max_workers=settings.workers or os.cpu_count() or 1,
                                       thread_name_prefix="binpick-plan")
        self.metrics = Metrics()
        self.root = settings.state_dir / "cells"
        self._forests: dict[tuple[str, str], Any] = {}
        self.creating = 0

    async def run(self, fn: Callable[[], T]) -> T:
        return await asyncio.get_running_loop().run_in_executor(self.pool, fn)

    # ----------------------------------------------------------------------- cells
    def _forest(self, cfg: Config, part: Any) -> Any:
        from binpick.grasping.discriminator import Discriminator
        from binpick.grasping.swept import FeatureParams

        assert self.s.model is not None
        key = (cfg.model_dump_json(), part.name)
        if key not in self._forests:
            params = FeatureParams.from_config(cfg.grasping, cfg.hand)
            self._forests[key] = Discriminator.load(self.s.model, params, part.name)
        return self._forests[key]

    def build_cell(self, cell_id: str, token_digest: str, part_name: str, policy: str | None,
                   overrides: dict[str, Any]) -> Cell:
        """A new Cell with its own Picker and robot model (in a worker thread)."""
        from binpick.config import replace
        from binpick.io.frames import check_part
        from binpick.parts import get_part
        from binpick.picking import Picker
        from binpick.robot import RobotModel

        cfg = replace(self.s.cfg, **overrides) if overrides else self.s.cfg
        part = get_part(part_name)
        check_part(part, cfg.bin)
        policy = policy or ("learned" if self.s.model is not None else "naive")
        if policy == "learned" and self.s.model is None:
            raise ConfigError("policy 'learned' needs a discriminator: start binpick serve with "
                              "--model M.skops")
        forest = self._forest(cfg, part) if policy == "learned" else None
        picker = Picker.from_config(cfg, part, forest, robot_model=RobotModel.from_config(cfg))
        return Cell(cell_id, token_digest, part, policy, dict(overrides), cfg, picker)

    def restore_all(self) -> list[str]:
        """Every cell in the state folder as it was after its last change; messages for the
        cells that could not be restored (their folders are left as they are)."""
        problems: list[str] = []
        if not self.root.is_dir():
            return problems
        for d in sorted(self.root.iterdir()):
            f = d / "cell.json"
            if not f.is_file():
                continue
            try:
                meta = json.loads(f.read_text())
                cell = self.build_cell(str(meta["id"]), str(meta["token_digest"]), str(meta["part"]),
                                       str(meta["policy"]), dict(meta.get("overrides", {})))
                cell.restore(d, meta)
            except (BinPickError, OSError, ValueError, KeyError, TypeError) as exc:
                problems.append(f"cell {d.name} not restored: {_scrub(str(exc))}")
                continue
            self.cells[cell.id] = cell
            self.locks[cell.id] = asyncio.Lock()
        self.metrics.cells.set(len(self.cells))
        return problems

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
        for cid, cell in list(self.cells.items()):
            if same_digest(token, cell.token_digest):
                return cid
        raise ApiError(401, "wrong token", "the token is neither the service's nor a cell's")

    def cell_for(self, request: Request, cell_id: str) -> Cell:
        who = self.caller(request)
        if who != "operator" and who != cell_id:
            raise ApiError(403, "forbidden", "this token belongs to another cell")
        cell = self.cells.get(cell_id)
        if cell is None:
            raise ApiError(404, "unknown cell", "no cell with this id")
        return cell


def _status_of(exc: BinPickError) -> int:
    if isinstance(exc, ConflictError):
        return 409
    if isinstance(exc, LimitError):
        return 413 if "pixel cap" in str(exc) else 409
    return 422


def create_app(settings: ServeSettings, restore: bool = True) -> FastAPI:
    """The service's app (module doc); with ``restore`` the cells in ``state_dir`` come back first."""
    from binpick import __version__

    svc = Service(settings)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if restore:
            for msg in await svc.run(svc.restore_all):
                print(f"binpick serve: {msg}", file=sys.stderr, flush=True)
        yield
        svc.pool.shutdown(wait=False, cancel_futures=True)

    app = FastAPI(title="binpick serve", version=__version__, lifespan=lifespan, docs_url=None,
                  redoc_url=None, openapi_url=None,
                  description="The binpick planner as a service: a cell controller registers a cell, posts "
                  "depth frames, asks for the next grasp (or the next sensor pose) and reports each pick's "
                  "outcome. Every endpoint but /health and the operator page's shell needs "
                  "'Authorization: Bearer <token>'.")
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

    async def locked(cell: Cell, fn: Callable[[], T]) -> T:
        async with svc.locks[cell.id]:
            if svc.cells.get(cell.id) is not cell:
                raise ApiError(404, "unknown cell", "the cell was deleted")
            return await svc.run(fn)

    def operator(who: str = Depends(svc.caller)) -> None:
        if who != "operator":
            raise ApiError(403, "forbidden", "this endpoint needs the service's token, not a cell's")

    Op = Depends(operator)

    # ------------------------------------------------------------------------- public
    @app.get("/health", summary="Liveness (no token)")
    async def health() -> dict[str, Any]:
        return {"status": "ok", "cells": len(svc.cells), "version": __version__}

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
        svc.metrics.cells.set(len(svc.cells))
        return Response(generate_latest(svc.metrics.registry), media_type=CONTENT_TYPE_LATEST)

    @app.post("/cells", dependencies=[Op], status_code=201, responses=ERRORS, summary="Register a cell")
    async def create_cell(body: CellCreate) -> dict[str, Any]:
        if len(svc.cells) + svc.creating >= settings.max_cells:
            raise ApiError(409, "cell limit reached",
                           f"the service holds {settings.max_cells} cells at most: DELETE one first")
        cid, token = new_cell_id(), new_token()
        svc.creating += 1
        try:
            def build() -> Cell:
                cell = svc.build_cell(cid, digest(token), body.part, body.policy, dict(body.config))
                cell.start()
                svc.save(cell)
                return cell

            cell = await svc.run(build)
        finally:
            svc.creating -= 1
        svc.cells[cid] = cell
        svc.locks[cid] = asyncio.Lock()
        svc.metrics.cells.set(len(svc.cells))
        return {"id": cid, "token": token, "cell": cell.summary()}

    @app.get("/cells", dependencies=[Op], responses=ERRORS, summary="List the cells")
    async def list_cells() -> dict[str, Any]:
        return {"cells": [c.brief() for c in svc.cells.values()], "max_cells": settings.max_cells}

    # ------------------------------------------------------------------------- one cell
    def cell_dep(request: Request, cell_id: str) -> Cell:
        return svc.cell_for(request, cell_id)

    CellDep = Depends(cell_dep)

    @app.get("/cells/{cell_id}", responses=ERRORS, summary="A cell: phase, next sensor pose, last plan, "
             "poses, history")
    async def get_cell(cell: Cell = CellDep) -> dict[str, Any]:
        return await locked(cell, cell.summary)

    @app.delete("/cells/{cell_id}", responses=ERRORS, summary="Forget a cell and its files")
    async def delete_cell(cell: Cell = CellDep) -> dict[str, Any]:
        async with svc.locks[cell.id]:
            if svc.cells.pop(cell.id, None) is None:
                raise ApiError(404, "unknown cell", "the cell was deleted")
            def forget() -> None:
                remove_cell_files(svc.root, cell.id)
                cell.picker.close()

            await svc.run(forget)
        svc.locks.pop(cell.id, None)
        svc.metrics.cells.set(len(svc.cells))
        return {"deleted": cell.id}

    @app.post("/cells/{cell_id}/frames", responses=ERRORS, summary="Post one depth frame (16-bit PNG with "
              "depth_scale, float32 NPY or TIFF, and camera.json)")
    async def post_frame(depth: Annotated[UploadFile, File(description="depth image")],
                         camera: Annotated[UploadFile, File(description="camera.json: K, T_world_cam, width, "
                                                            "height, depth_scale")],
                         cell: Cell = CellDep) -> dict[str, Any]:
        raw_depth, raw_cam = await depth.read(), await camera.read()

        def add() -> dict[str, Any]:
            frame = frame_from_upload(raw_depth, raw_cam, cell.cfg)
            cell.add_frame(frame, settings.max_frames)
            svc.save(cell)
            return {"cell": cell.id, "pending_frames": len(cell.pending), "width": frame.width,
                    "height": frame.height}

        return await locked(cell, add)

    @app.post("/cells/{cell_id}/plan", responses=ERRORS, summary="Plan on the posted frames: the best grasp "
              "(binpick plan's JSON) and the action: execute, capture (next_view), skip or stop")
    async def plan(cell: Cell = CellDep) -> dict[str, Any]:
        def run() -> dict[str, Any]:
            t0 = time.perf_counter()
            doc = cell.plan()
            svc.metrics.plan.observe(time.perf_counter() - t0)
            svc.save(cell)
            return doc

        return await locked(cell, run)

    @app.post("/cells/{cell_id}/outcome", responses=ERRORS, summary="Report the executed grasp's outcome")
    async def outcome(body: Outcome, cell: Cell = CellDep) -> dict[str, Any]:
        def run() -> dict[str, Any]:
            cell.outcome(body.success, body.valid, body.reason, body.finger_contact)
            svc.save(cell)
            return {"cell": cell.id, "picks": cell.picks, "phase": cell.phase,
                    "next_view": cell.summary()["next_view"]}

        return await locked(cell, run)

    @app.get("/cells/{cell_id}/depth.png", responses={**ERRORS, 200: {"content": {"image/png": {}}}},
             response_class=Response, summary="The latest depth frame, false colour")
    async def depth_png(cell: Cell = CellDep) -> Response:
        from binpick.serve.page import depth_png as render

        if cell.last_frame is None:
            raise ApiError(404, "no frame yet", "POST .../frames first")
        return Response(await locked(cell, lambda: render(cell)), media_type="image/png")

    @app.get("/cells/{cell_id}/scene.png", responses={**ERRORS, 200: {"content": {"image/png": {}}}},
             response_class=Response,
             summary="Top view: merged cloud by segment, estimated poses, chosen grasp")
    async def scene_png(cell: Cell = CellDep) -> Response:
        from binpick.serve.page import scene_png as render

        return Response(await locked(cell, lambda: render(cell)), media_type="image/png")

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


