"""What a bin holds: one kind of part, or a mix of several (``scene.parts``).

:func:`bin_mix` resolves a command's ``--part`` and the config's ``scene.parts`` into one
:class:`BinMix`: the kinds (loaded :class:`~binpick.parts.Part` objects, in the config's order) and
how many of each. The simulator lays them out; the planner is given only the kinds (a cell's
operator knows which part numbers a bin may hold), never which segment is which.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from binpick.config import Config
from binpick.errors import ConfigError
from binpick.parts import Part, get_part


@dataclass(frozen=True)
class BinMix:
    """The kinds of part in a bin and their counts.

    parts: distinct kinds, in the config's order (one for a single-kind bin); counts: ``(K,)``
    parts of each kind (a single kind: ``scene.count``).
    """

    parts: tuple[Part, ...]
    counts: tuple[int, ...]

    @classmethod
    def of(cls, part: Part | BinMix, count: int) -> BinMix:
        """``part`` itself when it is a mix, else a bin of ``count`` of that one part."""
        return part if isinstance(part, BinMix) else cls((part,), (int(count),))

    @property
    def mixed(self) -> bool:
        """More than one kind."""
        return len(self.parts) > 1

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parts)

    @property
    def total(self) -> int:
        return int(sum(self.counts))

    def describe(self) -> str:
        """``"4 x rect + 5 x cyl"``."""
        return " + ".join(f"{n} x {p.name}" for p, n in zip(self.parts, self.counts, strict=True))

    def part(self, name: str) -> Part:
        """The kind called ``name`` (ConfigError naming the kinds when there is none)."""
        for p in self.parts:
            if p.name == name:
                return p
        raise ConfigError(f"no part {name!r} in this bin (it holds {', '.join(self.names)})")


def bin_mix(cfg: Config, part: str | Part | None = None, count: int | None = None) -> BinMix:
    """The bin of ``cfg``: ``scene.parts`` when the config gives a mix (then ``part`` must be None),
    else ``count`` (default ``scene.count``) of ``part`` (a built-in name, a mesh path or a Part).

    Two kinds that load to the same name (two meshes ``a/bolt.stl`` and ``b/bolt.stl``) are refused:
    records and reports name a kind by its name."""
    mix = cfg.scene.parts
    if not mix:
        if part is None:
            raise ConfigError("no part given: name one (--part rect, cyl or a mesh path) or give the "
                              "config's scene.parts")
        p = get_part(part) if not isinstance(part, Part) else part
        return BinMix.of(p, cfg.scene.count if count is None else count)
    if part is not None:
        given = part.name if isinstance(part, Part) else str(part)
        raise ConfigError(f"--part {given} and the config's scene.parts ("
                          f"{', '.join(p.part for p in mix)}) both say what the bin holds: give one of them")
    if count is not None and int(count) != cfg.scene.count:
        raise ConfigError(f"count {count} contradicts scene.parts (their counts sum to {cfg.scene.count})")
    parts = tuple(get_part(p.part) for p in mix)
    names = [p.name for p in parts]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(f"scene.parts: two kinds are both called {twice[0]!r} (meshes of the same file "
                          "name): rename one file, records name a kind by its name")
    return BinMix(parts, tuple(int(p.count) for p in mix))


def require_one_kind(cfg: Config, what: str) -> None:
    """ConfigError when ``cfg`` is a mixed bin (``scene.parts``) and ``what`` (a command, a service)
    works on one kind of part: the mix would not take effect there."""
    if cfg.scene.parts:
        kinds = ", ".join(p.part for p in cfg.scene.parts)
        raise ConfigError(f"{what} works on one kind of part (--part); the config's scene.parts is a mixed "
                          f"bin ({kinds}): use binpick scene, perceive or demo, or a config without "
                          "scene.parts")


def largest_extent(parts: Sequence[Part]) -> float:
    """The largest extent (m) of any of ``parts``."""
    return max(float(max(p.extents)) for p in parts)
