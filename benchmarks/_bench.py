"""What every benchmark shares: its run sizes on the command line and its closing JSON line.

Three sizes: the full run (the figures the README quotes), ``--quick`` (a reduced run whose
figures are still indicative) and ``--smoke`` (a tiny config that runs in seconds through the same
code path; its figures are noise). CI runs every ``benchmarks/*.py`` with ``--smoke``
(tests/test_benchmarks.py), so a benchmark that stops running fails CI. Not a benchmark itself
(the leading underscore keeps it out of that glob).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")

#: naive trials behind the demo's forest, by run size (full, --quick, --smoke): the forest is
#: cached (binpick.experiments.demo.demo_model), so the benchmarks of one size share one
DEMO_TRIALS = (40, 40, 8)


def parser(doc: str | None, quick: str, smoke: str) -> argparse.ArgumentParser:
    """An argument parser described by the first line of ``doc``, with ``--quick`` and ``--smoke``
    (exclusive); ``quick`` and ``smoke`` say what each size runs."""
    ap = argparse.ArgumentParser(description=(doc or "").strip().splitlines()[0])
    run = ap.add_mutually_exclusive_group()
    run.add_argument("--quick", action="store_true", help=quick)
    run.add_argument("--smoke", action="store_true",
                     help=f"{smoke}: seconds, what CI runs; the figures are noise")
    return ap


def size(args: argparse.Namespace, full: T, quick: T, smoke: T) -> T:
    """The value of a size-dependent setting for this run (``args`` from :func:`parser`)."""
    return smoke if args.smoke else quick if args.quick else full


def run_size(args: argparse.Namespace) -> str:
    """``"smoke"``, ``"quick"`` or ``"full"``."""
    return size(args, "full", "quick", "smoke")


def _strict(v: Any) -> Any:
    """Non-finite floats (a ratio over zero, a median of nothing) as null, numpy scalars as Python
    numbers, so the line is strict JSON."""
    if isinstance(v, Mapping):
        return {str(k): _strict(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_strict(x) for x in v]
    if hasattr(v, "item") and callable(v.item) and getattr(v, "ndim", None) == 0:
        v = v.item()  # numpy scalar
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def emit(result: Mapping[str, Any], args: argparse.Namespace, sort_keys: bool = False) -> None:
    """Print ``result`` as the run's last stdout line: one strict JSON object, with ``run_size``
    added (after flushing the human-readable figures printed before it)."""
    sys.stdout.flush()
    print(json.dumps(_strict({**result, "run_size": run_size(args)}), sort_keys=sort_keys,
                     allow_nan=False), flush=True)
