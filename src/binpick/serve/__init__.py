"""``binpick serve``: the planner as an HTTP service that a cell controller calls pick after pick.

A controller (robot program, PLC, ROS node) registers a cell (``POST /cells``: part, policy, config
overrides; the answer holds the cell's id and its own token), then, per pick: moves the camera to
the cell's ``next_view``, posts the frame (``POST /cells/{id}/frames``: a depth image and its
``camera.json``, validated as ``binpick plan --frame`` validates a folder), asks for a plan (``POST
/cells/{id}/plan``: ``binpick plan``'s JSON plus ``action``: execute, capture again, push (then
capture again), skip, attention or stop) and, after executing, reports the outcome (``POST
/cells/{id}/outcome``). Each cell's Picker keeps its merged cloud, segments, poses and grid between
picks, on disk too (``--state-dir``, owner-only, written atomically and flushed after every change
and before its answer; read at start, each cell's Picker built at its first request). A retried
POST with an ``Idempotency-Key`` gets its first answer again; a start under another config or model
than a stored cell's is refused naming the cell.

Modules: :mod:`~binpick.serve.app` (the FastAPI app), :mod:`~binpick.serve.cells` (one cell and
its files), :mod:`~binpick.serve.security` (tokens), :mod:`~binpick.serve.page` (operator page),
:mod:`~binpick.serve.openapi` (the schema written to ``docs/openapi.json``). FastAPI, uvicorn and
prometheus-client come with the optional extra ``binpick[serve]``.
"""

from __future__ import annotations

from binpick.errors import require_extra


def require_serve() -> None:
    """Raise a clear MissingExtraError when the ``serve`` extra is not installed."""
    for module in ("fastapi", "uvicorn", "prometheus_client", "multipart"):
        require_extra(module, "serve")
