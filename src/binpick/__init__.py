"""binpick: learning-based industrial bin picking with iterative visual recognition.

The names below are imported on first use (PEP 562), so ``import binpick.x`` does not pay for
the mesh and kinematics libraries a part pulls in (trimesh: most of the package's import time;
``binpick serve`` answers ``/health`` before any part is needed)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from binpick.lazy import lazy_exports

__version__ = "0.1.0"

_LAZY = {
    "BinPickError": "binpick.errors", "Config": "binpick.config", "load_config": "binpick.config",
    "Robot": "binpick.faces", "Sensor": "binpick.faces", "Part": "binpick.parts", "get_part": "binpick.parts",
    "DepthFrame": "binpick.types", "GraspCommand": "binpick.types", "ObjectHypothesis": "binpick.types",
    "PickOutcome": "binpick.types",
}

if TYPE_CHECKING:
    from binpick.config import Config, load_config
    from binpick.errors import BinPickError
    from binpick.faces import Robot, Sensor
    from binpick.parts import Part, get_part
    from binpick.types import DepthFrame, GraspCommand, ObjectHypothesis, PickOutcome

__getattr__ = lazy_exports(__name__, _LAZY)


__all__ = [
    "BinPickError",
    "Config",
    "DepthFrame",
    "GraspCommand",
    "ObjectHypothesis",
    "Part",
    "PickOutcome",
    "Robot",
    "Sensor",
    "__version__",
    "get_part",
    "load_config",
]
