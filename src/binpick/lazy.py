"""Package exports imported on first use (PEP 562 module ``__getattr__``).

``binpick`` and ``binpick.perception`` re-export names from their modules; importing those eagerly
pulled in trimesh and Open3D for any ``import binpick.x`` (most of ``binpick serve``'s start-up)."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_exports(package: str, names: dict[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``package``: ``names`` maps an exported name to the module
    (absolute, or relative to ``package`` when it starts with a dot) that defines it."""

    def __getattr__(name: str) -> Any:
        module = names.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(module, package), name)

    return __getattr__
