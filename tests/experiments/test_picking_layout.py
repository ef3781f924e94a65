"""The reproduce runner builds its bins in the configured layout (never a fixed one): the pick
trials and the pose-detection table's scenes."""

import pytest

import binpick.sim.world as world_mod
from binpick.config import Config, replace
from binpick.experiments.picking import PlannerSpec, run_pick_trial


@pytest.fixture
def built_layouts(monkeypatch):
    """The layout of every SimWorld built while the test runs."""
    built = []
    real = world_mod.SimWorld.build.__func__

    def spy(cls, *a, **k):
        w = real(cls, *a, **k)
        built.append(w.layout)
        return w

    monkeypatch.setattr(world_mod.SimWorld, "build", classmethod(spy))
    return built


def test_pick_trials_honour_the_configured_layout(built_layouts):
    cfg = replace(Config(), **{"scene.count": 3, "scene.layout": "tight"})
    rec = run_pick_trial(cfg, "rect", 5, PlannerSpec(name="naive", policy="naive", max_views=1))
    assert built_layouts == ["tight"] and rec.seed == 5


def test_pose_table_scenes_honour_the_configured_layout(built_layouts):
    from binpick.experiments.pose_timing import table_frames

    frames = table_frames(replace(Config(), **{"scene.layout": "tight"}), ["rect"], [2], 1)
    assert built_layouts == ["tight"] and len(frames[2]) == 1
