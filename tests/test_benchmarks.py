"""Every benchmark runs: each ``benchmarks/*.py`` in its ``--smoke`` form (a tiny config, seconds).

Found by glob, so a new benchmark is covered without editing this file, and one without
``--smoke`` fails here (argparse refuses the option). Only that it runs and ends with one JSON
object is checked: timings are never asserted in tests. Helper modules (``benchmarks/_*.py``)
are not benchmarks.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = sorted(p for p in (ROOT / "benchmarks").glob("*.py") if not p.name.startswith("_"))


def _strict(token: str) -> float:
    raise ValueError(f"{token} is not JSON")


def test_the_benchmarks_are_found():
    assert len(BENCHMARKS) >= 10 and ROOT / "benchmarks" / "scoring.py" in BENCHMARKS


@pytest.mark.slow
@pytest.mark.parametrize("script", BENCHMARKS, ids=lambda p: p.stem)
def test_benchmark_smoke_form_runs_and_prints_json(script: Path):
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("PYOPENGL_PLATFORM", "egl")
    r = subprocess.run([sys.executable, str(script), "--smoke"], capture_output=True, text=True, cwd=ROOT,
                       env=env, timeout=900, stdin=subprocess.DEVNULL, check=False)
    assert r.returncode == 0, f"{script.name} --smoke exited {r.returncode}:\n{r.stderr[-3000:]}"
    lines = r.stdout.strip().splitlines()
    assert lines, f"{script.name} --smoke printed nothing"
    doc = json.loads(lines[-1], parse_constant=_strict)
    assert isinstance(doc, dict) and doc, f"{script.name}: the last line is no JSON object: {lines[-1][:200]}"
