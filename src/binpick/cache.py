"""binpick's on-disk cache: ``$BINPICK_CACHE`` if set, else ``~/.cache/binpick``.

Each user keeps its own sub-folder (``grasps`` for grasp databases, ``coacd`` for convex
decompositions, ``demo`` for the demo's discriminator); every entry is keyed by what it was made
from, so a stale entry is never read back. Entries are written through :func:`replacing`, so two
processes that build the same entry at once (test workers, two demos) never leave a torn file;
an entry built in several steps is built under :func:`locked`, by one process at a time.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def cache_dir(name: str) -> Path:
    """The cache sub-folder ``name`` (not created)."""
    root = os.environ.get("BINPICK_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "binpick") / name


@contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """A temporary file beside ``path`` to write; it atomically replaces ``path`` on success.

    The name is unique to this process and thread and keeps ``path``'s suffix, so concurrent
    writers of the same entry each replace it whole and a reader sees the old file or a new one,
    never a partial one. The parent folder is created; on an error the temporary file is removed
    and ``path`` is left as it was. ``np.savez`` appends ``.npz`` to a name without it: for a path
    of another suffix, hand it the opened file.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.stem}.{os.getpid()}-{threading.get_ident()}.tmp{p.suffix}")
    try:
        yield tmp
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)


@contextmanager
def locked(path: str | Path) -> Iterator[None]:
    """Hold an exclusive advisory lock on the file ``path`` (created with its folder) for the block.

    For a cache entry built in several steps (the demo's trials, then its forest): a second
    process waits, then finds the entry built. Where the OS has no ``fcntl`` the block runs
    unlocked.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
