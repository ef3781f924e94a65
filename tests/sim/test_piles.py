"""Seeded scene generation."""

from __future__ import annotations

import numpy as np
import pytest

from binpick.config import Config, replace
from binpick.errors import PartError, SceneError
from binpick.parts import get_part
from binpick.sim.piles import _minkowski_diff, _point_poly_distance, build_scene, footprint, scene_poses

from .helpers import REST_HEIGHT


def _inside_bin(cfg: Config, poses: np.ndarray, radius: float) -> bool:
    lx, ly, _ = cfg.bin.inner_size
    return bool(np.all(np.abs(poses[:, 0, 3]) < lx / 2) and np.all(np.abs(poses[:, 1, 3]) < ly / 2))


@pytest.mark.parametrize("name", ["rect", "cyl"])
def test_same_seed_same_scene_different_seed_different(name):
    cfg = Config()
    part = get_part(name)
    a = build_scene(cfg, part, np.random.default_rng(5)).truth_poses()
    b = build_scene(cfg, part, np.random.default_rng(5)).truth_poses()
    c = build_scene(cfg, part, np.random.default_rng(6)).truth_poses()
    assert np.array_equal(a, b)
    assert not np.allclose(a, c, atol=1e-3)


@pytest.mark.parametrize("name", ["rect", "cyl"])
@pytest.mark.parametrize("layout", ["flat", "tight"])
def test_flat_layouts_lie_on_the_floor_close_together(name, layout):
    cfg = Config()
    part = get_part(name)
    lo, hi = (0.0, 0.002) if layout == "tight" else cfg.scene.gap_range
    for seed in range(3):
        init = scene_poses(cfg, part, np.random.default_rng(seed), layout)
        assert init.shape == (9, 4, 4)
        # nearest-neighbour footprint gaps follow the layout's gap range
        polys = [footprint(part, T[:3, :3])[0] + T[:2, 3] for T in init]
        for i, P in enumerate(polys):
            gaps = [_point_poly_distance(np.zeros((1, 2)), _minkowski_diff(Q, P))[0]
                    for j, Q in enumerate(polys) if j != i]
            assert lo - 1e-4 <= min(gaps) <= hi + 1e-3
        settled = build_scene(cfg, part, np.random.default_rng(seed), layout).truth_poses()
        assert np.allclose(settled[:, 2, 3], REST_HEIGHT[name], atol=1.5e-3)  # lying, not stacked
        assert _inside_bin(cfg, settled, 0.0)


def test_pile_drops_parts_in_random_orientations_into_the_bin():
    cfg = Config()
    part = get_part("rect")
    init = scene_poses(cfg, part, np.random.default_rng(1), "pile", 12)
    assert init[:, 2, 3].max() > 0.05  # stacked drop heights
    settled = build_scene(cfg, part, np.random.default_rng(1), "pile", 12).truth_poses()
    assert _inside_bin(cfg, settled, 0.0)
    assert np.all(settled[:, 2, 3] > 0.0) and np.all(settled[:, 2, 3] < cfg.bin.inner_size[2])
    # not all lying flat in the same orientation
    assert np.std(settled[:, 2, 2]) > 0.0


@pytest.mark.parametrize("count", [0, -3])
def test_bad_count(count):
    with pytest.raises(SceneError, match="at least 1"):
        build_scene(Config(), get_part("rect"), np.random.default_rng(0), count=count)


@pytest.mark.parametrize("layout", ["flat", "pile"])
def test_too_many_parts_says_how_many_fit(layout):
    with pytest.raises(SceneError, match=r"at most \d+ fit"):
        build_scene(Config(), get_part("rect"), np.random.default_rng(0), layout=layout, count=200)


def test_small_bin_refuses_nine_parts():
    cfg = replace(Config(), **{"bin.inner_size": (0.10, 0.08, 0.1)})
    with pytest.raises(SceneError, match="at most"):
        build_scene(cfg, get_part("rect"), np.random.default_rng(0))


def test_unknown_layout_and_part():
    with pytest.raises(SceneError, match="layout"):
        build_scene(Config(), get_part("rect"), np.random.default_rng(0), layout="heap")
    with pytest.raises(PartError, match="unknown part"):
        get_part("sprocket")


def test_bad_gap_range_is_a_config_error():
    from binpick.errors import ConfigError

    with pytest.raises(ConfigError, match="gap_range"):
        replace(Config(), **{"scene.gap_range": (0.01, 0.002)})


def test_mesh_part_scene_lies_on_its_largest_stable_face(tmp_path, monkeypatch):
    import trimesh

    monkeypatch.setenv("BINPICK_CACHE", str(tmp_path / "cache"))
    a = trimesh.creation.box(extents=(0.05, 0.015, 0.012))
    b = trimesh.creation.box(extents=(0.015, 0.04, 0.012))
    b.apply_translation((0.0175, 0.0125, 0.0))
    path = tmp_path / "bracket.stl"
    a.union(b).export(path)
    part = get_part(path)
    cell = build_scene(Config(), part, np.random.default_rng(0), count=5)
    poses = cell.truth_poses()
    assert np.allclose(np.abs(poses[:, 2, 2]), 1.0, atol=0.02)  # 12 mm axis vertical: lying flat
    lowest = np.array([(part.mesh.vertices @ T[:3, :3].T + T[:3, 3])[:, 2].min() for T in poses])
    assert np.allclose(lowest, 0.0, atol=1e-3)  # resting on the floor
    assert len(cell.ids.part_geoms[0]) >= 2  # convex pieces


def _deep(count: int = 30) -> Config:
    return replace(Config(), **{"bin.preset": "deep", "scene.layout": "pile", "scene.count": count,
                                "scene.settle_until_rest": True})


@pytest.mark.parametrize(("name", "seed"), [("rect", 901), ("cyl", 903)])
def test_deep_pile_of_30_settles_inside_the_bin_at_rest(name, seed):
    from binpick.sim.piles import REST_SPEED, REST_SPIN, part_speeds

    cfg = _deep()
    cell = build_scene(cfg, get_part(name), np.random.default_rng(seed))
    P = cell.truth_poses()
    lz = cfg.bin.inner_size[2]
    assert len(P) == 30 and _inside_bin(cfg, P, 0.0)
    assert np.all(P[:, 2, 3] > 0.0) and np.all(P[:, 2, 3] < lz)
    assert P[:, 2, 3].max() > 0.035  # stacked: a lying part's centre is at most 15 mm up
    lin, ang = part_speeds(cell)
    assert np.all(lin < REST_SPEED) and np.all(ang < REST_SPIN)
    d = cell.data
    assert max([-d.contact[i].dist for i in range(d.ncon)] + [0.0]) < 1e-3  # no interpenetration


def test_big_piles_drop_in_layers_from_a_bounded_height():
    from binpick.sim.piles import LAYER_HEIGHT, _initial

    part = get_part("rect")
    _, rel, layers = _initial(_deep(74), part, np.random.default_rng(900), "pile", 74)
    assert layers.max() >= 2  # the 74-part pile needs several layers
    radius = float(np.max(np.linalg.norm(part.mesh.vertices, axis=1)))
    assert rel[:, 2, 3].max() <= LAYER_HEIGHT and rel[:, 2, 3].min() >= radius
    # nine parts in the tray stay one layer: the paper's scenes are unchanged
    _, _, nine = _initial(Config(), part, np.random.default_rng(900), "pile", 9)
    assert nine.max() == 0


def test_pile_capacity_follows_the_bin_volume_and_is_named_when_exceeded():
    from binpick.sim.piles import pile_capacity

    for name, tray_cap, deep_cap in (("rect", 29, 74), ("cyl", 19, 49)):
        part = get_part(name)
        assert pile_capacity(Config(), part) == tray_cap and pile_capacity(_deep(), part) == deep_cap
        with pytest.raises(SceneError, match=rf"{deep_cap + 1} parts do not fit .* at most {deep_cap} fit"
                                             r" \(bin.preset 'deep'"):
            scene_poses(_deep(), part, np.random.default_rng(0), "pile", deep_cap + 1)
        scene_poses(_deep(), part, np.random.default_rng(0), "pile", deep_cap)  # at capacity: fine


def test_settle_until_rest_takes_effect():
    from binpick.sim.piles import REST_SPEED, REST_SPIN, part_speeds

    cfg = replace(Config(), **{"scene.layout": "pile"})
    off = build_scene(cfg, get_part("cyl"), np.random.default_rng(900))
    lin, ang = part_speeds(off)
    assert np.any(lin > REST_SPEED) or np.any(ang > REST_SPIN)  # still rolling after settle_time
    on_cfg = replace(cfg, **{"scene.settle_until_rest": True})
    on = build_scene(on_cfg, get_part("cyl"), np.random.default_rng(900))
    lin, ang = part_speeds(on)
    assert np.all(lin < REST_SPEED) and np.all(ang < REST_SPIN)
    assert on.settle_time_used > off.settle_time_used


def test_flat_layouts_draw_resting_poses_by_their_probability(tmp_path):
    """``scene.rest_pose = "drawn"``: over 90 rects the shares of the three resting poses follow
    trimesh's probabilities (58 / 33 / 9 %); ``"most_probable"`` lays every part on its largest face."""
    from binpick.sim.piles import rest_orientations

    part = get_part("rect")
    Rs, p = rest_orientations(part)
    up = [R.T @ np.array([0.0, 0.0, 1.0]) for R in Rs]  # each pose's up, part frame

    def shares(cfg):
        counts = np.zeros(len(p))
        for seed in range(10):
            for T in scene_poses(cfg, part, np.random.default_rng(seed), "flat"):
                u = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
                counts[int(np.argmax([abs(u @ v) for v in up]))] += 1
        return counts / counts.sum()

    drawn = shares(replace(Config(), **{"scene.rest_pose": "drawn"}))
    assert np.all(np.abs(drawn - p) < 0.15) and drawn[1] > 0.15 and drawn[2] > 0.0, (drawn, p)
    assert np.array_equal(shares(Config()), [1.0, 0.0, 0.0])


def test_a_mesh_lies_in_its_most_probable_pose_not_on_its_largest_facet(tmp_path):
    """A stepped pin's largest convex-hull facet is its collar (8 % by trimesh's estimate); its most
    probable pose is on its side (92 %): the flat layout lays it there, as documented."""
    from binpick.shapes import write_example

    part = get_part(write_example("pin", tmp_path))
    init = scene_poses(Config(), part, np.random.default_rng(0), "flat")
    assert np.all(np.abs(init[:, 2, 2]) < 0.2)  # the axis (part z) horizontal: lying
    drawn = scene_poses(replace(Config(), **{"scene.rest_pose": "drawn", "scene.count": 9}), part,
                        np.random.default_rng(0), "flat")
    assert drawn.shape == (9, 4, 4)


# --- mixed bins ---------------------------------------------------------------------------------

def _mixed(preset: str = "tray", layout: str = "flat", rect: int = 4, cyl: int = 5) -> Config:
    mix = [{"part": "rect", "count": rect}, {"part": "cyl", "count": cyl}]
    return replace(Config(), **{"bin.preset": preset, "scene.layout": layout, "scene.parts": mix})


@pytest.mark.parametrize("preset", ["tray", "deep"])
@pytest.mark.parametrize("layout", ["flat", "tight", "pile"])
def test_a_mixed_layout_holds_each_kind_its_count_inside_the_bin(preset, layout):
    from binpick.mix import bin_mix
    from binpick.sim.piles import lay_out

    cfg = _mixed(preset, layout)
    mix = bin_mix(cfg)
    name, parts, poses, _ = lay_out(cfg, mix, np.random.default_rng(3), None, None)
    kinds = [p.name for p in parts]
    assert name == layout and poses.shape == (9, 4, 4)
    assert kinds.count("rect") == 4 and kinds.count("cyl") == 5
    assert kinds != sorted(kinds, reverse=True)  # the kinds are mixed, not laid one block after the other
    _, again, _, _ = lay_out(cfg, mix, np.random.default_rng(3), None, None)
    assert [p.name for p in again] == kinds  # seeded
    if layout != "pile":
        assert _inside_bin(cfg, poses, 0.0)
        for part, T in zip(parts, poses, strict=True):  # each on the floor at its own kind's height
            assert T[2, 3] == pytest.approx(REST_HEIGHT[part.name], abs=0.001)


def test_a_settled_mixed_scene_records_each_parts_kind():
    from binpick.sim.world import SimWorld

    with SimWorld.build(_mixed(), None, seed=7) as world:
        kinds = world.truth.kinds()
        assert sorted(kinds) == ["cyl"] * 5 + ["rect"] * 4
        assert [world.cell.parts[i].name for i in world.truth.present()] == kinds
        z = world.truth.poses()[:, 2, 3]
        for kind, h in zip(kinds, z, strict=True):  # the simulator built each kind's own geometry
            assert h == pytest.approx(REST_HEIGHT[kind], abs=0.002)


def test_a_mix_too_large_for_the_bin_says_each_kinds_share():
    with pytest.raises(SceneError, match=r"scene.parts \(20 x rect \+ 20 x cyl\) do not fit .*pile"):
        scene_poses(_mixed(layout="pile", rect=20, cyl=20), _mixed_mix(20, 20), np.random.default_rng(0))
    with pytest.raises(SceneError, match="do not fit the bin as layout 'flat'"):
        scene_poses(_mixed(rect=30, cyl=30), _mixed_mix(30, 30), np.random.default_rng(0))


def _mixed_mix(rect: int, cyl: int):
    from binpick.mix import bin_mix

    return bin_mix(_mixed(rect=rect, cyl=cyl))
