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


def test_piles_benchmark_leaves_a_spilled_seed_out_of_its_row(monkeypatch):
    """A bin whose own seed's pile spilled (no bin to clear) is counted apart, not as a bin."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import piles

    def bin_(picked: int, left: int) -> dict:
        return {"parts": 3, "left": left, "attempts": 3, "picked": picked, "views": [1, 1, 1],
                "rescued": 0, "predicted_failure_executed": 0, "plan_s": [0.1], "sim_s": 1.0,
                "failures": {}}

    row = piles._summarise([bin_(3, 0), {"key": "k", "spilled": "2 of 30 parts left the bin"}, bin_(2, 1)])
    assert (row["bins"], row["bins_spilled"], row["bins_cleared"]) == (2, 1, 1)
    assert row["success_rate"] == round(5 / 6, 4)
    assert piles._summarise([{"key": "k", "spilled": "all"}])["bins"] == 0
