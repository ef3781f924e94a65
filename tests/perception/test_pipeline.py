"""The Perceiver across picks on ray-cast scenes (no MuJoCo): no ghosts where a picked part lay, and
no part left unposed for want of a slot."""

from __future__ import annotations

from dataclasses import replace as dc_replace

import numpy as np
import pytest
import raycast_scenes as rs
import trimesh

from binpick.config import Config, replace
from binpick.parts import get_part
from binpick.perception.pipeline import Perceiver


@pytest.fixture(scope="module")
def bin4():
    cfg = replace(Config(), **{"scene.count": 4})
    part = get_part("rect")
    poses = rs.make_layout(part, np.random.default_rng(5), count=4)
    return cfg, part, poses


def _frame(cfg, part, poses, seed=0):
    return rs.add_noise(rs.render(cfg, part, poses), np.random.default_rng(seed))


def _near(hyps, P, d=0.01):
    return [h for h in hyps if np.linalg.norm(h.T_world_obj[:3, 3] - P[:3, 3]) < d]


def _hide(frame, cfg, part, P):
    """``frame`` with every pixel whose ray passes within 2 cm of where a part at ``P`` lay made
    invalid: the spot is hidden from this view (as a wall hides it from an oblique one), so its
    grid cells are neither seen free nor seen full."""
    box = trimesh.creation.box(extents=np.asarray(part.extents) + 0.04)
    box.apply_transform(P)
    shadow = rs.render_meshes(cfg, [box], frame.T_world_cam)
    depth = np.where(shadow > 0, 0.0, frame.depth).astype(np.float32)
    return dc_replace(frame, depth=depth)


def test_a_spot_unseen_since_the_pick_is_not_posed(bin4):
    """Part 0 is picked; the next frame does not see its spot (nothing there to see: its cells are
    neither seen free nor seen full). Algorithm 1 keeps its points, and before this rule the kept
    pose came back as a ghost. A part the next frame does see is posed as usual."""
    cfg, part, poses = bin4
    gone, rest = poses[0], poses[1:]
    for executed in (False, True):
        with Perceiver(cfg, part) as per:
            first = per.observe(_frame(cfg, part, poses))
            assert len(_near(first.hypotheses, gone)) == 1
            if executed:
                per.mark_executed()
            after = per.observe(_hide(_frame(cfg, part, rest, seed=1), cfg, part, gone))
            ghosts = _near(after.hypotheses, gone)
            if executed:
                assert ghosts == [] and after.unconfirmed
            else:  # no pick in between (a second view of the same pick): the kept pose stays
                assert len(ghosts) == 1 and ghosts[0].reused
            assert all(len(_near(after.hypotheses, P)) == 1 for P in rest)


def test_a_picked_part_leaves_the_memory(bin4):
    cfg, part, poses = bin4
    with Perceiver(cfg, part) as per:
        seen = per.observe(_frame(cfg, part, poses))
        (h,) = _near(seen.hypotheses, poses[0])
        n = len(per.points)
        per.forget(h)
        assert len(per.points) < n and not np.any(per.labels == h.segment)
        assert _near(per.hypotheses, poses[0]) == [] and len(per.hypotheses) == len(seen.hypotheses) - 1
        assert np.linalg.norm(per.points[:, :2] - poses[0][:2, 3], axis=1).min() > 0.005


def test_segments_beyond_max_objects_are_posed_on_demand(bin4):
    cfg, part, poses = bin4
    cfg = replace(cfg, **{"perception.max_objects": 2})
    with Perceiver(cfg, part) as per:
        seen = per.observe(_frame(cfg, part, poses))
        assert len(seen.hypotheses) == 2 and seen.deferred == 2
        more = per.pose_deferred(seen)
        assert len(more.hypotheses) == 4 and more.deferred == 0 and per.hypotheses == more.hypotheses
        assert all(len(_near(more.hypotheses, P)) == 1 for P in poses)
        assert per.pose_deferred(more) is more
    with Perceiver(replace(cfg, **{"perception.max_objects": 0}), part) as per:
        assert len(per.observe(_frame(cfg, part, poses)).hypotheses) == 4
