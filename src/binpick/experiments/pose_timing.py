"""The paper's pose-detection table: seconds from depth image to poses, objects x workers.

Rows are seeded ``flat`` scenes of ``n`` parts (n = the number of objects), captured once from the
default sensor pose by the right arm with the simulated sensor (noise on); columns are pose
workers (a process pool of that many ICP workers; 1 = serial). Each frame is perceived
``repeats`` times and the fastest run counts (the machine is shared); a cell is the median over
its frames. More workers than cores are measured too, and the core count is reported beside the
table: on 2 cores, 4 and 8 workers can only show the cost of oversubscription.

Used by ``binpick reproduce`` (step 4) and by ``benchmarks/pose_timing.py``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from binpick.config import Config, replace
from binpick.parts import Part, get_part
from binpick.types import DepthFrame

TABLE_SEED = 2000  # the table's scenes: seed TABLE_SEED + 100 n + s (as the benchmark, ours)


def default_view_capture(world: Any) -> DepthFrame:
    """One capture of ``world`` (a :class:`~binpick.sim.world.SimWorld`) from the default sensor
    pose, placed by the right arm."""
    from binpick.errors import BinPickError
    from binpick.sim.sensor import default_sensor_pose

    T = world.robot.move_sensor(default_sensor_pose(world.cfg))
    if T is None:
        raise BinPickError("the default sensor pose is not reachable by the right arm")
    return world.sensor.capture(T)


def capture_frame(cfg: Config, part: Part, seed: int, layout: str | None = None, count: int | None = None
                  ) -> DepthFrame:
    """One capture from the default sensor pose of the seeded scene ``seed`` (``count`` parts, in
    ``layout``, default ``cfg.scene.layout``)."""
    from binpick.sim.world import SimWorld

    with SimWorld.build(cfg, part, int(seed), layout=layout, count=count) as world:
        return default_view_capture(world)


def table_frames(cfg: Config, parts: Sequence[str], objects: Sequence[int], scenes: int
                 ) -> dict[int, list[tuple[Part, DepthFrame]]]:
    """``{n: [(part, frame), ...]}``: ``scenes`` seeded scenes (``cfg.scene.layout``) of ``n`` parts
    per part."""
    out: dict[int, list[tuple[Part, DepthFrame]]] = {}
    for n in objects:
        out[int(n)] = []
        for name in parts:
            part = get_part(name)
            for s in range(scenes):
                seed = TABLE_SEED + 100 * int(n) + s
                out[int(n)].append((part, capture_frame(cfg, part, seed, count=int(n))))
    return out


def _pin(cpus: set[int]) -> None:
    try:
        os.sched_setaffinity(0, cpus)
    except (AttributeError, OSError):  # pragma: no cover - not every OS allows it
        pass


def time_table(cfg: Config, frames: dict[int, list[tuple[Part, DepthFrame]]], workers: Sequence[int],
               repeats: int = 1, backend: str = "process") -> dict[str, Any]:
    """Median seconds from depth image to poses for each (objects, workers).

    One worker runs pinned to one core (where the OS allows it), as a 1-thread column should;
    more workers may use every core this process may use. ``backend``: "process" or "thread".
    Returns ``{"workers": [w], "objects": [n], "seconds": [[s]]}`` with ``seconds[i][j]`` the
    median over the frames of ``objects[i]`` with ``workers[j]`` pose workers.
    """
    from binpick.perception.pipeline import Perceiver
    from binpick.perception.pose import PosePool

    cfg = replace(cfg, **{"perception.max_objects": max(max(frames, default=1), cfg.perception.max_objects)})
    objects = sorted(frames)
    cells: dict[tuple[int, int], list[float]] = {}
    all_cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
    for w in workers:
        pools: dict[str, PosePool] = {}
        if all_cpus:
            _pin(all_cpus if int(w) > 1 else {min(all_cpus)})
        try:
            for n in objects:
                for part, frame in frames[n]:
                    if part.name not in pools:
                        pools[part.name] = PosePool(part, cfg.perception, workers=int(w), backend=backend)
                    with Perceiver(cfg, part, pool=pools[part.name]) as per:
                        ts = []
                        for _ in range(max(1, repeats)):
                            per.reset()
                            ts.append(per.observe(frame).timings["total"])
                    cells.setdefault((n, int(w)), []).append(min(ts))
        finally:
            for p in pools.values():
                p.close()
            if all_cpus:
                _pin(all_cpus)
    seconds = [[round(float(np.median(cells[(n, int(w))])), 5) for w in workers] for n in objects]
    return {"workers": [int(w) for w in workers], "objects": objects, "seconds": seconds}
