"""Shared test helpers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(SRC) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("MUJOCO_GL", "egl")
    return env


def _run_cli(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "binpick", *args], capture_output=True, text=True,
                          timeout=timeout, env=_env())


def _start_cli(*args: str) -> subprocess.Popen[str]:
    # Ctrl-C reaches the child even from a pytest-xdist worker, which ignores SIGINT (and an
    # ignored signal stays ignored across exec)
    return subprocess.Popen([sys.executable, "-m", "binpick", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=_env(),
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


@pytest.fixture
def run_cli():
    """Run ``python -m binpick ARGS`` against this checkout's sources; returns CompletedProcess."""
    return _run_cli


@pytest.fixture
def start_cli():
    """Start ``python -m binpick ARGS`` in the background; returns the Popen (stdout/stderr piped)."""
    procs: list[subprocess.Popen[str]] = []

    def start(*args: str) -> subprocess.Popen[str]:
        procs.append(_start_cli(*args))
        return procs[-1]

    yield start
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.communicate()
