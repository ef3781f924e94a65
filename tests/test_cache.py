"""The on-disk cache: atomic replacement and the build lock (two test workers or two demos at once)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from binpick.cache import cache_dir, locked, replacing


def test_cache_dir_follows_binpick_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path))
    assert cache_dir("grasps") == tmp_path / "grasps"


def test_replacing_writes_the_whole_file_or_leaves_the_old_one(tmp_path):
    path = tmp_path / "sub" / "entry.npz"
    with replacing(path) as tmp:
        assert tmp.parent == path.parent and tmp.suffix == ".npz" and tmp != path
        np.savez(tmp, a=np.arange(3))  # savez keeps a name ending in .npz as it is
        assert not path.exists()  # nothing is visible before the block ends
    assert np.load(path)["a"].tolist() == [0, 1, 2]
    with pytest.raises(RuntimeError), replacing(path) as tmp:
        np.savez(tmp, a=np.arange(5))
        raise RuntimeError("interrupted")
    assert np.load(path)["a"].tolist() == [0, 1, 2]  # the old entry, whole
    assert sorted(p.name for p in path.parent.iterdir()) == ["entry.npz"]  # no temporary left


def test_concurrent_writers_use_their_own_temporary_files(tmp_path):
    path = tmp_path / "entry.json"
    names: list[str] = []
    both = threading.Barrier(2)

    def write(text: str) -> None:
        with replacing(path) as tmp:
            names.append(tmp.name)
            tmp.write_text(text)
            both.wait(timeout=10)  # both are writing at once

    threads = [threading.Thread(target=write, args=(t,)) for t in ("a" * 1000, "b" * 1000)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(names)) == 2
    assert path.read_text() in ("a" * 1000, "b" * 1000)


def test_locked_lets_one_builder_in_at_a_time(tmp_path):
    lock = tmp_path / "entry.lock"
    events: list[str] = []
    inside = threading.Event()

    def first() -> None:
        with locked(lock):
            events.append("first in")
            inside.set()
            time.sleep(0.3)
            events.append("first out")

    def second() -> None:
        inside.wait(timeout=10)
        with locked(lock):
            events.append("second in")

    threads = [threading.Thread(target=first), threading.Thread(target=second)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert events == ["first in", "first out", "second in"]

