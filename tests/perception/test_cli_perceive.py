import json

import pytest


@pytest.mark.slow
def test_perceive_writes_figures_and_json(run_cli, tmp_path):
    r = run_cli("perceive", "--part", "cyl", "--seed", "1", "--out", str(tmp_path), "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(res) == {"detected", "parts", "median_t_err_mm", "median_r_err_deg", "seconds", "posed",
                        "segments", "max_objects"}
    # max_objects (8, the paper's) are posed first, the rest after: all 9 are reported
    assert res["parts"] == 9 and res["detected"] == 9 and res["max_objects"] == 8 and res["posed"] == 9
    assert res["median_t_err_mm"] < 1.5 and res["median_r_err_deg"] < 2.0
    assert "max_objects = 8" in r.stdout
    doc = json.loads((tmp_path / "hypotheses.json").read_text())
    assert len(doc["hypotheses"]) == 9 and all("t_err_mm" in h for h in doc["hypotheses"])
    for name in ("segments.png", "grid.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_perceive_bad_views(run_cli):
    r = run_cli("perceive", "--views", "0")
    assert r.returncode == 2 and "--views" in r.stderr


def test_a_refused_part_leaves_no_output_folder(run_cli, tmp_path):
    bad = tmp_path / "empty.stl"
    bad.write_bytes(b"")
    r = run_cli("perceive", "--part", str(bad), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "empty" in r.stderr
    assert not (tmp_path / "o").exists()


def test_json_is_strict():
    """NaN (a median of nothing) is written as null, never as Python's NaN."""
    from binpick.io.strict import dumps

    assert json.loads(dumps({"a": float("nan"), "b": [1.0, float("inf")], "c": (2, None)})) == {
        "a": None, "b": [1.0, None], "c": [2, None]}
