"""EVALUATION ONLY - never used by the planner: what truly surrounded a grasp before it ran.

Read from the simulated cell's ground truth just before a grasp is executed, to say why picks
fail (docs/piles.md): which part the grasp is for (the part nearest the TCP, as the physics trial
judges it), how many surface points of the *other* parts lie at their true poses inside the
fingers' swept volume ``V`` (:func:`binpick.grasping.swept.volume_dh`, at the feature's margin and
wider ones), which parts touch the target and which rest on it (a MuJoCo contact whose normal is
more than :data:`RESTING_NORMAL_Z` from horizontal, above the target's centre, from a part whose
centre is higher: a neighbour lying across its top, which pins it and which the swept volume,
the fingers' path, does not cover beyond the fingers' width).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from binpick.geometry import FloatArray
from binpick.grasping.swept import FeatureParams, to_tcp, volume_dh
from binpick.parts import Part
from binpick.sim.cell import SimCell
from binpick.sim.execute import nearest_part
from binpick.types import GraspCommand

#: a contact whose normal's vertical component is at least this counts as resting (cos 60 deg)
RESTING_NORMAL_Z = 0.5
#: surface points sampled per part (evenly, fixed seed) for the swept-volume count
SURFACE_SAMPLES = 2000


@dataclass(frozen=True)
class GraspSurroundings:
    """Around one grasp, at the parts' true poses.

    target: the part the trial judges (nearest the TCP). in_volume: per margin of ``margins`` (m),
    surface points of other parts inside ``V`` (of :data:`SURFACE_SAMPLES` per part).
    touching / resting_on: other parts in contact with the target / resting on it.
    """

    target: int
    margins: tuple[float, ...]
    in_volume: tuple[int, ...]
    touching: tuple[int, ...]
    resting_on: tuple[int, ...]

    def as_dict(self) -> dict[str, Any]:
        return {"target": self.target,
                "in_volume": {f"{m * 1e3:g}mm": n for m, n in zip(self.margins, self.in_volume, strict=True)},
                "touching": list(self.touching), "resting_on": list(self.resting_on)}


_SURFACES: dict[str, FloatArray] = {}


def _surface(part: Part) -> FloatArray:
    """``(SURFACE_SAMPLES, 3)`` points on the part's surface, part frame (seeded; kept per part)."""
    import trimesh

    if part.fingerprint not in _SURFACES:
        pts, _ = trimesh.sample.sample_surface_even(part.mesh, SURFACE_SAMPLES, seed=0)
        _SURFACES[part.fingerprint] = np.asarray(pts, dtype=np.float64)
    return _SURFACES[part.fingerprint]


def grasp_surroundings(cell: SimCell, grasp: GraspCommand, fp: FeatureParams,
                       margins: tuple[float, ...] = (0.002, 0.005)) -> GraspSurroundings:
    """What surrounds ``grasp`` in ``cell`` now (call it before executing; nothing moves)."""
    import mujoco

    T = np.asarray(grasp.T_world_tcp, dtype=np.float64)
    target = nearest_part(cell, T[:3, 3])
    poses = cell.truth_poses()
    others = [j for j in cell.present() if j != target]
    counts = []
    if others:  # each neighbour's own kind's surface (a mixed bin holds several)
        world = np.concatenate([_surface(cell.parts[j]) @ poses[j, :3, :3].T + poses[j, :3, 3]
                                for j in others])
        local = to_tcp(world, np.broadcast_to(T, (len(world), 4, 4)))
        opening = np.full(len(world), float(grasp.opening))
        for m in margins:
            counts.append(int(volume_dh(local, opening, replace(fp, margin=float(m)))[0].sum()))
    else:
        counts = [0] * len(margins)
    m_, d = cell.model, cell.data
    mujoco.mj_forward(m_, d)  # contacts of the current state (no time step)
    touching, resting = set(), set()
    cz = poses[target, 2, 3]
    for k in range(d.ncon):
        c = d.contact[k]
        a, b = int(cell.geom_part[c.geom1]), int(cell.geom_part[c.geom2])
        if target not in (a, b) or a < 0 or b < 0 or a == b:
            continue
        o = b if a == target else a
        touching.add(o)
        if abs(float(c.frame[2])) >= RESTING_NORMAL_Z and c.pos[2] > cz and poses[o, 2, 3] > cz:
            resting.add(o)
    return GraspSurroundings(target, tuple(float(m) for m in margins), tuple(counts),
                             tuple(sorted(touching)), tuple(sorted(resting)))
