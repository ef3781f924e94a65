"""Strict JSON out: ``null`` where Python's ``json`` would write ``NaN`` or ``Infinity`` (which no
JSON parser but Python's reads)."""

from __future__ import annotations

import json
import math
from typing import Any


def strict(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, inf) replaced by None, in nested dicts, lists and
    tuples."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict(v) for v in value]
    return value


def dumps(value: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`strict` ``(value)``; refuses any NaN left (``allow_nan=False``)."""
    return json.dumps(strict(value), allow_nan=False, **kwargs)
