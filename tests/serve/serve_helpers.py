"""Helpers for the service tests: a token, frames as uploads, a server process (``import serve_helpers``)."""

from __future__ import annotations

import io
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

TOKEN = "operator-token-0123456789abcdef"
SRC = Path(__file__).resolve().parents[2] / "src"


def upload(frame, fmt: str = "npy") -> dict:
    """The multipart files of a frame: float32 .npy (lossless) or 16-bit PNG in millimetres."""
    from binpick.io.frames import camera_doc

    buf = io.BytesIO()
    if fmt == "npy":
        np.save(buf, np.asarray(frame.depth, dtype=np.float32))
        cam = camera_doc(frame)
    else:
        from PIL import Image

        Image.fromarray(np.clip(np.rint(frame.depth / 0.001), 0, 65535).astype(np.uint16)).save(buf, "PNG")
        cam = camera_doc(frame, 0.001)
    return {"depth": ("depth." + fmt, buf.getvalue()), "camera": ("camera.json", json.dumps(cam).encode())}


def auth(token: str = TOKEN) -> dict:
    return {"Authorization": f"Bearer {token}"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def token_file(folder: Path, mode: int = 0o600) -> Path:
    p = folder / "token"
    p.write_text(TOKEN + "\n")
    os.chmod(p, mode)
    return p


def start_server(state_dir: Path, port: int, *extra: str) -> subprocess.Popen:
    """``python -m binpick serve`` in the background; returns once /health answers (or it died)."""
    import httpx

    env = dict(os.environ, PYTHONPATH=str(SRC), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = subprocess.Popen([sys.executable, "-m", "binpick", "serve", "--port", str(port), "--state-dir",
                             str(state_dir), *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    scheme = "https" if "--ssl-certfile" in extra else "http"
    t0 = time.monotonic()
    while time.monotonic() - t0 < 120:
        if proc.poll() is not None:
            return proc
        try:
            if httpx.get(f"{scheme}://127.0.0.1:{port}/health", timeout=1, verify=False).status_code == 200:
                return proc
        except httpx.HTTPError:
            time.sleep(0.2)
    proc.kill()
    proc.communicate()
    raise AssertionError("binpick serve did not answer /health in 120 s")
