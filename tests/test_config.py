import pytest

from binpick.config import Config, load_config, replace, to_toml
from binpick.errors import ConfigError


def test_defaults_are_the_papers():
    cfg = Config()
    assert cfg.scene.count == 9
    assert (cfg.grasping.b_y, cfg.grasping.b_z) == (5, 5)
    assert (cfg.grasping.w_y, cfg.grasping.w_z) == (0.01, 0.01)
    assert cfg.grasping.swept_margin == 0.002
    assert cfg.grasping.subsets == 3
    d = cfg.discriminator
    assert (d.n_estimators, d.max_depth, d.max_samples, d.criterion) == (200, 5, 0.7, "gini")
    assert cfg.perception.max_objects == 8
    assert cfg.views.max_views == 3


def test_toml_round_trip(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(to_toml(Config()).replace("count = 9", "count = 4"))
    assert load_config(p).scene.count == 4


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("[scene]\ncount = -1\n", "scene.count"),
        ("[scene]\ncolour = 3\n", "scene.colour"),
        ("[sensor]\nwidth = 'wide'\n", "sensor.width"),
        ("[typo]\nx = 1\n", "typo"),
    ],
)
def test_bad_values_name_the_field(tmp_path, text, field):
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_config(p)


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")
    p = tmp_path / "bad.toml"
    p.write_text("[scene\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(p)


def test_replace_validates():
    cfg = replace(Config(), **{"scene.count": 3})
    assert cfg.scene.count == 3
    with pytest.raises(ConfigError, match=r"scene\.count"):
        replace(cfg, **{"scene.count": 0})


def test_replace_refuses_keys_outside_the_schema_and_non_finite_numbers():
    for key in ("nosuch.key", "scene.count.x", ".", "scene.", "nosuch"):
        with pytest.raises(ConfigError, match="unknown key"):
            replace(Config(), **{key: 1})
    for key, value in (("grasping.alpha", float("inf")), ("grasping.alpha", float("nan")),
                       ("bin.inner_size", (0.3, float("nan"), 0.06))):
        with pytest.raises(ConfigError, match="finite"):
            replace(Config(), **{key: value})
    with pytest.raises(ConfigError, match=r"grid_cell 1e-07 m gives a grid of 4.32e\+18 cells") as err:
        replace(Config(), **{"perception.grid_cell": 1e-7})
    assert "got" not in str(err.value)  # not the whole config echoed back
    assert replace(Config(), **{"perception.grid_cell": 0.001}).perception.grid_cell == 0.001


def test_bin_preset_sets_the_inner_size_and_the_deep_cells_robot_placement():
    tray, deep = Config(), load_config(**{"bin.preset": "deep"})
    assert tray.bin.preset == "tray" and tray.bin.inner_size == (0.30, 0.24, 0.06)
    assert deep.bin.inner_size == (0.30, 0.24, 0.15)
    assert deep.robot.base_xyz == (-0.35, 0.0, -0.86) and deep.robot.hand_mount_length == 0.10
    assert tray.robot.base_xyz == (-0.35, 0.0, -0.92) and tray.robot.hand_mount_length == 0.05
    # an explicit robot value wins over the preset's
    mounted = load_config(**{"bin.preset": "deep", "robot.hand_mount_length": 0.2})
    assert mounted.robot.hand_mount_length == 0.2
    # replacing the preset re-derives what it sets, both ways
    assert replace(deep, **{"bin.preset": "tray"}).bin.inner_size == (0.30, 0.24, 0.06)
    assert replace(deep, **{"bin.preset": "tray"}).robot.hand_mount_length == 0.05
    assert replace(tray, **{"bin.preset": "deep"}).bin.inner_size == (0.30, 0.24, 0.15)
    # an inner size alone names its preset
    assert replace(tray, **{"bin.inner_size": (0.4, 0.3, 0.1)}).bin.preset == "custom"
    assert replace(tray, **{"bin.inner_size": (0.30, 0.24, 0.15)}).bin.preset == "deep"


def test_bin_preset_and_inner_size_must_agree(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[bin]\npreset = "deep"\ninner_size = [0.30, 0.24, 0.06]\n')
    with pytest.raises(ConfigError, match=r"contradicts preset 'deep'"):
        load_config(p)
    p.write_text('[bin]\npreset = "custom"\n')
    with pytest.raises(ConfigError, match="needs an inner_size"):
        load_config(p)
    p.write_text('[bin]\ninner_size = [0.30, 0.0, 0.06]\n')
    with pytest.raises(ConfigError, match="positive"):
        load_config(p)


def test_deep_config_round_trips(tmp_path):
    deep = load_config(**{"bin.preset": "deep", "scene.count": 30})
    p = tmp_path / "c.toml"
    p.write_text(to_toml(deep))
    assert load_config(p) == deep


def test_example_deep_pile_config_loads_and_fits_its_parts():
    from pathlib import Path

    import numpy as np

    from binpick.parts import get_part
    from binpick.sim.piles import pile_capacity, scene_poses

    cfg = load_config(Path(__file__).resolve().parents[1] / "configs" / "deep-pile.toml")
    assert (cfg.bin.preset, cfg.scene.layout, cfg.scene.count) == ("deep", "pile", 30)
    for name in ("rect", "cyl"):
        assert pile_capacity(cfg, get_part(name)) >= 30
        assert scene_poses(cfg, get_part(name), np.random.default_rng(0)).shape == (30, 4, 4)


# --- mixed bins (scene.parts) ------------------------------------------------------------------

MIX = [{"part": "rect", "count": 4}, {"part": "cyl", "count": 5}]


def test_a_mix_sets_the_count_and_a_single_part_config_is_unchanged():
    cfg = load_config(None, **{"scene.parts": MIX})
    assert cfg.scene.count == 9 and [(p.part, p.count) for p in cfg.scene.parts] == [("rect", 4), ("cyl", 5)]
    assert Config().scene.parts == () and Config().scene.count == 9  # no mix: --part, scene.count
    assert load_config(None, **{"scene.count": 4}).scene.parts == ()
    again = replace(cfg, **{"scene.parts": [{"part": "rect", "count": 2}]})
    assert again.scene.count == 2  # a new mix sets its own count
    assert load_config(to_toml_file(cfg)).scene == cfg.scene  # round trip


def to_toml_file(cfg, name="mix.toml"):
    import tempfile
    from pathlib import Path

    p = Path(tempfile.mkdtemp()) / name
    p.write_text(to_toml(cfg))
    return p


def test_the_example_mixed_config_loads():
    from pathlib import Path

    cfg = load_config(Path(__file__).resolve().parents[1] / "configs" / "mixed.toml")
    assert len(cfg.scene.parts) == 2 and cfg.scene.count == sum(p.count for p in cfg.scene.parts)


@pytest.mark.parametrize(("parts", "extra", "says"), [
    ([{"part": "gear", "count": 2}], {}, "unknown part 'gear'"),
    ([{"part": "rect", "count": 2}, {"part": "rect", "count": 3}], {}, "more than once"),
    ([{"part": "rect", "count": 0}], {}, "scene.parts.0.count"),
    ([{"part": "rect"}], {}, "scene.parts.0.count"),
    ([{"part": "rect", "count": 2, "colour": 1}], {}, "unknown key"),
    (MIX, {"count": 4}, "contradicts parts"),
])
def test_a_bad_mix_is_a_config_error(parts, extra, says):
    with pytest.raises(ConfigError, match=says):
        from binpick.config import config_from_dict

        config_from_dict({"scene": {"parts": parts, **extra}})
