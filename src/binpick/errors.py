"""One root error class for everything binpick refuses.

The CLI catches :class:`BinPickError`, prints its message and exits non-zero, without a
traceback. Every stage validates its inputs at the edges and raises one of these children
with a message that names the bad value and says what was expected.
"""

from __future__ import annotations


class BinPickError(Exception):
    """Root of every error binpick raises on purpose."""


class ConfigError(BinPickError):
    """A config value, key or file is invalid."""


class PartError(BinPickError):
    """An unknown part name, or a mesh that cannot be used as a part."""


class SceneError(BinPickError):
    """A scene cannot be built as asked (bad count, parts do not fit the bin, ...)."""


class SceneSeedError(SceneError):
    """This seed's scene could not be built (parts left the bin while it settled); another seed of
    the same config may: a run over many seeds records it and goes on."""


class DepthError(BinPickError):
    """A depth image or camera model that perception cannot use."""


class KinematicsError(BinPickError):
    """A robot model or kinematic query that is invalid."""


class ViewError(BinPickError):
    """A sensor-pose planning query that is invalid (a grid of another bin, a bad candidate index)."""


class SimulationError(BinPickError):
    """The simulator could not be built or stepped."""


class ModelFileError(BinPickError):
    """A saved model file that is missing, foreign, tampered with or incompatible."""


class DataError(BinPickError):
    """A run folder, trial store or data file that is missing or malformed."""


class MissingExtraError(BinPickError):
    """An optional dependency is not installed."""


def require_extra(module: str, extra: str) -> object:
    """Import an optional module or raise a clear :class:`MissingExtraError`.

    Example: ``ray = require_extra("ray", "ray")`` raises
    "install binpick[ray] to use this feature" when ray is missing.
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingExtraError(
            f"the optional package {module!r} is not installed: "
            f"install binpick[{extra}] (pip install 'binpick[{extra}]') to use this feature"
        ) from exc
