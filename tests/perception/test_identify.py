"""Which kind each segment is, in a mixed bin (binpick.perception.identify)."""

from __future__ import annotations

import numpy as np
import pytest

from binpick.config import Config, replace
from binpick.mix import bin_mix
from binpick.perception.identify import IdentifyingPool, identification_counts
from binpick.perception.pipeline import Perceiver

MIX = [{"part": "rect", "count": 4}, {"part": "cyl", "count": 5}]


@pytest.fixture(scope="module")
def mixed_frame():
    """A seeded flat tray of 4 rects and 5 cylinders seen from the first-trial view: the frame,
    and (evaluation only) the true poses and kinds."""
    from binpick.picking.picker import shared_view_planner
    from binpick.sim.world import SimWorld

    cfg = replace(Config(), seed=31, **{"scene.parts": MIX})
    with SimWorld.build(cfg, None) as world:
        world.robot.park()
        T = world.robot.move_sensor(shared_view_planner(cfg).first_view().T_world_cam)
        frame = world.sensor.capture(T)
        return cfg, frame, world.truth.poses(), world.truth.kinds()


def _kinds_of(hyps, truth, kinds):
    """(identified, true) kind of each hypothesis within 1 cm of a true part."""
    out = []
    for h in hyps:
        d = np.linalg.norm(truth[:, :3, 3] - h.T_world_obj[:3, 3], axis=1)
        if d.min() < 0.01:
            out.append((h.part, kinds[int(np.argmin(d))]))
    return out


def _perceive(cfg, frame, parts):
    with Perceiver(cfg, parts) as per:
        return per.pose_deferred(per.observe(frame)).hypotheses


def test_each_kind_is_identified_on_a_seeded_mixed_bin(mixed_frame):
    cfg, frame, truth, kinds = mixed_frame
    hyps = _perceive(cfg, frame, bin_mix(cfg).parts)
    pairs = _kinds_of(hyps, truth, kinds)
    assert len(pairs) >= 8  # found nearly every part
    assert {t for _, t in pairs} == {"rect", "cyl"}  # both kinds among them
    assert all(a == t for a, t in pairs), pairs  # and each one's kind right
    # both kinds' gates let these segments by (same 60 x 30 mm footprint): each was posed as both
    # and the margin says by how much the winner verified better
    assert sum(h.identity_margin is not None and h.identity_margin > 0 for h in hyps) >= 8


def test_the_kind_is_the_one_that_verifies_best_not_the_first_tried(mixed_frame):
    cfg, frame, truth, kinds = mixed_frame
    parts = bin_mix(cfg).parts
    forward = _kinds_of(_perceive(cfg, frame, parts), truth, kinds)
    backward = _kinds_of(_perceive(cfg, frame, parts[::-1]), truth, kinds)
    assert sorted(forward) == sorted(backward) and all(a == t for a, t in backward)
    # one kind alone poses every segment as itself: the check above is not vacuous
    alone = _kinds_of(_perceive(cfg, frame, parts[:1]), truth, kinds)
    assert any(a != t for a, t in alone)


def test_a_single_kind_perceiver_keeps_its_one_pool():
    from binpick.parts import get_part
    from binpick.perception.pose import PosePool

    with Perceiver(Config(), get_part("rect")) as per:
        assert isinstance(per.pool, PosePool) and per.parts == (per.part,)
    with Perceiver(Config(), (get_part("rect"), get_part("cyl"))) as per:
        assert isinstance(per.pool, IdentifyingPool) and per.pool.parts[1].name == "cyl"


def test_identification_counts():
    c = identification_counts(["rect", "cyl", "rect"], ["rect", "cyl", "cyl"])
    assert (c["right"], c["wrong"], c["accuracy"]) == (2, 1, 0.6667)
    assert c["confusion"] == {"rect": {"rect": 1}, "cyl": {"cyl": 1, "rect": 1}}
    assert identification_counts([], [])["accuracy"] is None
