"""What a bin holds: bin_mix resolves --part or the config's scene.parts."""

import pytest

from binpick.config import Config, load_config
from binpick.errors import ConfigError, PartError
from binpick.mix import bin_mix, require_one_kind

MIX = {"scene.parts": [{"part": "rect", "count": 4}, {"part": "cyl", "count": 5}]}


def test_one_part_or_the_configs_mix():
    one = bin_mix(Config(), "cyl")
    assert one.names == ("cyl",) and one.counts == (9,) and not one.mixed
    mix = bin_mix(load_config(None, **MIX))
    assert mix.mixed and mix.names == ("rect", "cyl") and mix.counts == (4, 5) and mix.total == 9
    assert mix.describe() == "4 x rect + 5 x cyl" and mix.part("cyl").kind == "cylinder"
    with pytest.raises(ConfigError, match="no part 'tee'"):
        mix.part("tee")


def test_part_and_mix_together_or_neither_are_refused():
    with pytest.raises(ConfigError, match=r"--part rect and the config's scene\.parts"):
        bin_mix(load_config(None, **MIX), "rect")
    with pytest.raises(ConfigError, match="no part given"):
        bin_mix(Config(), None)
    with pytest.raises(ConfigError, match="count 7 contradicts"):
        bin_mix(load_config(None, **MIX), None, count=7)


def test_a_missing_mesh_in_a_mix_names_the_file(tmp_path):
    cfg = load_config(None, **{"scene.parts": [{"part": "rect", "count": 2},
                                               {"part": str(tmp_path / "nope.stl"), "count": 2}]})
    with pytest.raises(PartError, match="mesh file not found"):
        bin_mix(cfg)


def test_two_meshes_of_one_name_are_refused(tmp_path):
    from binpick.shapes import write_example

    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    pa = write_example("tee", a)
    pb = write_example("tee", b)
    cfg = load_config(None, **{"scene.parts": [{"part": str(pa), "count": 1}, {"part": str(pb), "count": 1}]})
    with pytest.raises(ConfigError, match="both called 'tee'"):
        bin_mix(cfg)


def test_a_one_kind_command_refuses_a_mixed_config():
    require_one_kind(Config(), "binpick plan")  # one kind: fine
    with pytest.raises(ConfigError, match="binpick plan works on one kind of part"):
        require_one_kind(load_config(None, **MIX), "binpick plan")
