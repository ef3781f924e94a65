"""``binpick plan``: the same grasp as the in-process Picker, from a frame folder, a bag and BOP;
``--state`` across two picks; bad input is a message."""

from __future__ import annotations

import json

import numpy as np
import pytest

from binpick.config import Config, replace
from binpick.errors import DataError
from binpick.io.frames import load_frame_dir
from binpick.io.plan import round_json
from binpick.parts import get_part
from binpick.picking import Picker
from binpick.sim.snapshot import capture_scene

SEED = 3


def _last(r) -> dict:
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("plan")
    cfg = replace(Config(), seed=SEED)
    capture_scene(cfg, "rect", d / "a", layout="flat", count=5)
    # a second view of the same settled bin (same seed): the camera moved along +y
    side = replace(cfg, **{"sensor.default_eye": (-0.08, 0.06, 0.58)})
    capture_scene(side, "rect", d / "b", layout="flat", count=5)
    return d


def _same(doc: dict, ref: dict) -> None:
    assert (doc["grasp"] is None) == (ref["grasp"] is None)
    assert doc["funnel"] == ref["funnel"] and doc["detected"] == ref["detected"]
    assert doc["predicted_success"] == ref["predicted_success"]
    if ref["grasp"] is not None:
        g, h = doc["grasp"], ref["grasp"]
        np.testing.assert_allclose(g["T_world_tcp"], h["T_world_tcp"], atol=1e-9)
        np.testing.assert_allclose(g["T_world_approach"], h["T_world_approach"], atol=1e-9)
        np.testing.assert_allclose(g["target"]["T_world_obj"], h["target"]["T_world_obj"], atol=1e-9)
        assert g["n_b"] == h["n_b"] and g["predicted_success"] == h["predicted_success"]
        assert g["opening"] == pytest.approx(h["opening"], abs=1e-12)
        assert g["score"] == pytest.approx(h["score"], abs=1e-9)
        assert (g["S"] is None and h["S"] is None) or g["S"] == pytest.approx(h["S"], abs=1e-9)
    if ref["next_sensor_pose"] is None:
        assert doc["next_sensor_pose"] is None
    else:
        np.testing.assert_allclose(doc["next_sensor_pose"], ref["next_sensor_pose"], atol=1e-9)


def _in_process(cfg: Config, frames) -> list[dict]:
    with Picker.from_config(cfg, get_part("rect")) as picker:
        return [round_json(picker.plan(f), cfg) for f in frames]


def test_frame_bag_and_bop_give_the_in_process_grasp(scene, tmp_path, run_cli):
    pytest.importorskip("rosbags")
    from binpick.experiments.bop import export_bop
    from binpick.io.bag import write_bag

    cfg = Config()
    frame = load_frame_dir(scene / "a", cfg.bin)
    ref = _in_process(cfg, [frame])[0]
    assert ref["grasp"] is not None and ref["detected"] >= 3
    g = ref["grasp"]
    assert np.asarray(g["T_world_tcp"]).shape == (4, 4) and g["opening"] > 0 and g["S"] is None  # naive

    doc = _last(run_cli("plan", "--frame", str(scene / "a"), "--part", "rect", "--out", str(tmp_path / "o"),
                        "--json"))
    _same(doc, ref)
    # the grasp in the robot's base frame, with the joints a controller is sent (FK reaches it)
    b = doc["grasp"]["base"]
    assert b["frame"] == "base" and len(b["joints"]) == 6 and len(b["tcp"]["quat_xyzw"]) == 4
    from binpick.robot import shared_robot_model

    robot = shared_robot_model(cfg)
    fk = robot.T_base_world @ robot.fk("left", np.array(b["joints"]))
    np.testing.assert_allclose(fk[:3, 3], b["tcp"]["position"], atol=2e-4)
    np.testing.assert_allclose(robot.T_world_base @ np.array(b["tcp"]["matrix"]),
                               np.asarray(doc["grasp"]["T_world_tcp"]) @ (
                                   np.diag([-1.0, -1, 1, 1]) if b["turned_180"] else np.eye(4)), atol=1e-6)
    for name in ("plan.json", "grasp_cloud.png", "grasp_swept.png", "grasp_feature.png"):
        assert (tmp_path / "o" / name).is_file(), name
    assert doc["timings"]["plan_s"] > 0 and doc["timings"]["startup_s"] > 0

    write_bag(tmp_path / "bag", [frame])  # 16UC1 mm: the same counts as depth.png
    _same(_last(run_cli("plan", "--bag", str(tmp_path / "bag"), "--json")), ref)

    export_bop(replace(Config(), seed=SEED), "rect", 1, tmp_path / "bop", layout="flat", count=5)
    _same(_last(run_cli("plan", "--bop", str(tmp_path / "bop"), "--scene-id", "0", "--im-id", "0",
                        "--json")), ref)


def test_state_across_two_picks_equals_the_in_process_picker(scene, tmp_path, run_cli):
    cfg = Config()
    frames = [load_frame_dir(scene / n, cfg.bin) for n in ("a", "b")]
    ref = _in_process(cfg, frames)
    state = tmp_path / "state.npz"
    first = _last(run_cli("plan", "--frame", str(scene / "a"), "--state", str(state), "--json"))
    assert state.is_file() and first["pick"] == 1
    _same(first, ref[0])
    second = _last(run_cli("plan", "--frame", str(scene / "b"), "--state", str(state), "--json"))
    assert second["pick"] == 2
    _same(second, ref[1])
    # the state took effect: poses carried over from the first call were reused (a fresh look reuses none)
    assert second["reused"] > 0 and _in_process(cfg, frames[1:])[0]["reused"] == 0
    # two frames in one call merge in order, as the two calls did
    both = _last(run_cli("plan", "--frame", str(scene / "a"), "--frame", str(scene / "b"), "--json"))
    _same(both, ref[1])


def test_a_state_of_another_part_config_or_version_is_refused(scene, tmp_path, run_cli):
    from binpick.io.state import save_state

    cfg = Config()
    state = tmp_path / "state.npz"
    with Picker.from_config(cfg, get_part("rect")) as picker:
        picker.plan(load_frame_dir(scene / "a", cfg.bin))
        save_state(state, picker, cfg, get_part("rect"), 1)
    r = run_cli("plan", "--frame", str(scene / "a"), "--state", str(state), "--part", "cyl")
    assert r.returncode == 2 and "belongs to part 'rect'" in r.stderr
    toml = tmp_path / "c.toml"
    toml.write_text("[perception]\nvoxel_size = 0.004\n")
    r = run_cli("plan", "--frame", str(scene / "a"), "--state", str(state), "--config", str(toml))
    assert r.returncode == 2 and "another config" in r.stderr
    with np.load(state) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    meta["version"] = "0.0.1"
    arrays["meta"] = np.array(json.dumps(meta))
    old = tmp_path / "old.npz"
    np.savez(old, **arrays)
    r = run_cli("plan", "--frame", str(scene / "a"), "--state", str(old))
    assert r.returncode == 2 and "written by binpick 0.0.1" in r.stderr
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    r = run_cli("plan", "--frame", str(scene / "a"), "--state", str(tmp_path / "foreign.npz"))
    assert r.returncode == 2 and "not a binpick state file" in r.stderr and "Traceback" not in r.stderr


def test_replayed_sequence_through_pick_once_plans_like_the_cli(scene, run_cli):
    """RecordedSensor + DryRunRobot drive the Picker's own loop over the recorded views."""
    from binpick.io.recorded import DryRunRobot, RecordedSensor

    cfg = Config()
    sensor = RecordedSensor.from_folders([scene / "a", scene / "b"], cfg.bin)
    with Picker.from_config(cfg, get_part("rect"), max_views=1) as picker:
        recs = [picker.pick_once(sensor, DryRunRobot()) for _ in range(2)]
    assert sensor.remaining == 0
    docs = [round_json(r.rounds[-1], cfg) for r in recs]
    cli = _last(run_cli("plan", "--frame", str(scene / "a"), "--frame", str(scene / "b"), "--json"))
    _same(cli, docs[1])


@pytest.mark.parametrize(("args", "match"), [
    ((), "exactly one input"),
    (("--frame", "A", "--bag", "B"), "exactly one input"),
    (("--frame", "A", "--scene-id", "1"), "go with --bop"),
    (("--frame", "A", "--depth-topic", "/d"), "go with --bag"),
    (("--bop", "B", "--scene-id", "1"), "needs --scene-id K and --im-id J"),
    (("--frame", "A", "--camera-pose", "p.json"), "goes with --bag or --bop"),
    (("--frame", "NOWHERE"), "recording folder not found"),
    (("--frame", "A", "--model", "none.skops"), "model file not found"),
    (("--bag", "NOWHERE"), "bag not found"),
    (("--bop", "NOWHERE", "--scene-id", "0", "--im-id", "0"), "BOP folder not found"),
])
def test_bad_plan_input_is_a_message(scene, run_cli, args, match):
    args = tuple(str(scene / "a") if a == "A" else a for a in args)
    r = run_cli("plan", *args)
    assert r.returncode == 2, r.stdout
    assert match in r.stderr and "Traceback" not in r.stderr


def test_without_a_grasp_the_next_sensor_pose_is_proposed(tmp_path):
    """An empty bin: no grasp, so the view planner's next pose is in the answer (a rigid 4x4)."""
    from helpers import floor_frame

    from binpick.io.plan import run_plan

    cfg = Config()
    doc = run_plan(cfg, get_part("rect"), [floor_frame(cfg, box=False)], out=tmp_path / "o")
    assert doc["grasp"] is None and not doc["predicted_success"] and doc["detected"] == 0
    T = np.asarray(doc["next_sensor_pose"])
    assert T.shape == (4, 4) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    assert (tmp_path / "o" / "grasp_cloud.png").is_file() and (tmp_path / "o" / "plan.json").is_file()


def test_the_state_file_keeps_the_grasps_that_failed(tmp_path):
    from binpick.io.state import load_state, save_state

    cfg, part = Config(), get_part("rect")
    T = np.eye(4)
    T[:3, 3] = [0.01, 0.02, 0.03]
    with Picker.from_config(cfg, part) as a, Picker.from_config(cfg, part) as b:
        a.failed_grasps = [T]
        save_state(tmp_path / "s.npz", a, cfg, part)
        load_state(tmp_path / "s.npz", b, cfg, part)
        assert len(b.failed_grasps) == 1 and np.allclose(b.failed_grasps[0], T)


def test_a_reported_failure_is_not_proposed_again(scene, tmp_path, run_cli):
    """plan, outcome failure, plan again on the same frame: another grasp (the failed one is kept
    in the state file); a second outcome for the same plan is refused."""
    from binpick.io.plan import run_plan
    from binpick.io.state import record_outcome

    cfg, part = Config(), get_part("rect")
    frame = load_frame_dir(scene / "a", cfg.bin)
    s = tmp_path / "s.npz"
    first = run_plan(cfg, part, [frame], state=s)
    assert first["grasp"] is not None
    r = run_cli("outcome", "failure", "--state", str(s), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["failed_grasps"] == 1
    np.testing.assert_allclose(doc["grasp"], first["grasp"]["T_world_tcp"])
    with pytest.raises(DataError, match="no proposed grasp waiting"):
        record_outcome(s, False)
    again = run_plan(cfg, part, [frame], state=s)
    assert again["grasp"] is not None
    A, B = np.asarray(again["grasp"]["T_world_tcp"]), np.asarray(first["grasp"]["T_world_tcp"])
    moved = np.linalg.norm(A[:3, 3] - B[:3, 3])
    R = A[:3, :3].T @ B[:3, :3]
    turned = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    assert moved > cfg.grasping.retry_distance or turned > cfg.grasping.retry_angle_deg
    assert record_outcome(s, True)["failed_grasps"] == 1  # a success adds nothing
    r = run_cli("outcome", "maybe", "--state", str(s))
    assert r.returncode == 2 and "success or failure" in r.stderr


def test_timings_are_summed_over_the_rounds(scene):
    from binpick.io.plan import plan_document

    cfg, part = Config(), get_part("rect")
    frames = [load_frame_dir(scene / n, cfg.bin) for n in ("a", "b")]
    with Picker.from_config(cfg, part) as picker:
        rounds = [picker.plan(f) for f in frames]
    doc = plan_document(rounds, cfg, part, "naive", 1)
    for k in ("plan_s", "guard_s", "view_s"):
        assert doc["timings"][k] == pytest.approx(sum(r.timings[k] for r in rounds), abs=2e-4)
        assert [r["timings"][k] for r in doc["rounds"]] == [round(r.timings[k], 4) for r in rounds]


def test_plan_and_outcome_with_learn_store_the_row_and_refit(scene, tmp_path, run_cli):
    """binpick plan --learn keeps the chosen grasp's feature and version in the state; binpick
    outcome --learn appends it to the store (its first row with initial_trials 1 is a refit: a
    failure and then a success make version 1, which the next plan uses)."""
    from binpick.experiments.store import TrialStore
    from binpick.learning import EXPERIMENT

    toml = tmp_path / "c.toml"
    toml.write_text("[learning]\ninitial_trials = 1\n[discriminator]\nn_estimators = 10\n")
    s, learn = tmp_path / "s.npz", tmp_path / "learn"

    def plan() -> dict:
        r = run_cli("plan", "--frame", str(scene / "a"), "--state", str(s), "--learn", str(learn), "-c",
                    str(toml), "--json")
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout.strip().splitlines()[-1])

    def outcome(result: str) -> dict:
        r = run_cli("outcome", result, "--state", str(s), "--learn", str(learn), "-c", str(toml), "--json")
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout.strip().splitlines()[-1])

    first = plan()
    assert first["policy"] == "online" and first["learning"]["mode"] == "naive"
    assert outcome("failure")["learning"]["model_version"] == 0  # one outcome: no forest yet
    plan()
    assert outcome("success")["learning"]["model_version"] == 1
    third = plan()
    assert third["learning"]["model_version"] == 1 and third["learning"]["mode"] == "explore"
    with TrialStore(learn, experiment=EXPERIMENT) as st:
        recs = st.records()
    assert [r.success for r in recs] == [False, True] and [r.extras["mode"] for r in recs] == ["naive"] * 2
    assert recs[0].feature == tuple(first["grasp"]["feature"])
    r = run_cli("plan", "--frame", str(scene / "a"), "--learn", str(learn), "--model", str(toml))
    assert r.returncode == 2 and "not both" in r.stderr


def test_plan_and_outcome_with_learn_on_a_user_mesh(tmp_path, run_cli):
    """binpick plan/outcome --learn --part my.stl: the row goes to the store under the mesh's name,
    bound to its geometry; another mesh file of the same name cannot plan with that store's forest
    nor append to it."""
    from binpick.experiments.store import TrialStore
    from binpick.learning import EXPERIMENT
    from binpick.shapes import example_mesh

    mesh, edited = tmp_path / "hexprism.stl", tmp_path / "edited" / "hexprism.stl"
    example_mesh("hexprism").export(mesh)
    edited.parent.mkdir()
    example_mesh("tee").export(edited)
    capture_scene(replace(Config(), seed=SEED), str(mesh), tmp_path / "f", layout="flat", count=3)
    toml = tmp_path / "c.toml"
    toml.write_text("[learning]\ninitial_trials = 1\n[discriminator]\nn_estimators = 10\n")
    s, learn = tmp_path / "s.npz", tmp_path / "learn"
    common = ("--learn", str(learn), "-c", str(toml), "--json")
    plan = _last(run_cli("plan", "--frame", str(tmp_path / "f"), "--part", str(mesh), "--state", str(s),
                         *common))
    assert plan["policy"] == "online" and plan["grasp"] is not None
    done = _last(run_cli("outcome", "failure", "--state", str(s), "--part", str(mesh), *common))
    assert done["learning"]["row"] == 1
    with TrialStore(learn, experiment=EXPERIMENT) as st:
        rec, = st.records()
        assert rec.part == "hexprism" and rec.feature == tuple(plan["grasp"]["feature"])
        assert st.get_meta(f"{EXPERIMENT}:mesh") == get_part(mesh).fingerprint
    bad = run_cli("plan", "--frame", str(tmp_path / "f"), "--part", str(edited), "--state",
                  str(tmp_path / "s2.npz"), *common)
    assert bad.returncode == 2 and "another part named 'hexprism'" in bad.stderr, bad.stderr


class _Failing:
    """A discriminator stand-in predicting failure (S 0.2) for every candidate."""

    def success_probability(self, X):
        return np.full(len(X), 0.2)


def test_a_push_decision_is_in_the_plan_document_and_kept_in_the_state(tmp_path):
    """binpick plan decides as binpick serve does (binpick.io.plan.decide): a predicted failure on the
    last view gives action 'push' with the push (world and base frame); the push is counted, the pile
    forgotten, and both survive the state file (the next call is the same pick's fresh look)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "perception"))
    import raycast_scenes as rs

    from binpick.grasping.policy import LearnedPolicy
    from binpick.io.plan import decide, plan_document, plan_rounds
    from binpick.io.state import load_state, save_state

    cfg = replace(Config(), **{"grasping.alpha": 0.0, "views.max_views": 1, "views.max_pushes": 1})
    part = get_part("rect")
    poses = rs.make_layout(part, np.random.default_rng(3), count=4)
    with Picker.from_config(cfg, part) as picker:
        naive = picker.policy
        picker.policy = LearnedPolicy(naive.db, part, cfg, naive.feasible, _Failing())  # type: ignore[attr-defined]
        frame = rs.add_noise(rs.render(cfg, part, poses, picker.views.first_view().T_world_cam),
                             np.random.default_rng(0))
        rounds = plan_rounds(picker, [frame])
        d = decide(picker, rounds, 1)
        doc = plan_document(rounds, cfg, part, "learned", 1, decision=d)
        assert doc["action"] == "push" and doc["push"]["trigger"] == "predicted failure"
        assert doc["push"]["base"]["reachable"] and len(doc["push"]["base"]["direction"]) == 3
        assert len(picker.pushes_made) == 1 and picker.perceiver.hypotheses == ()  # counted, forgotten
        assert d.next_view is not None and d.next_view.index == picker.views.first_view().index
        save_state(tmp_path / "s.npz", picker, cfg, part, 1)
    with Picker.from_config(cfg, part) as again:
        load_state(tmp_path / "s.npz", again, cfg, part)
        assert len(again.pushes_made) == 1
        np.testing.assert_allclose(again.pushes_made[0].T_world_tcp, doc["push"]["T_world_tcp"], atol=1e-6)
        naive = again.policy
        again.policy = LearnedPolicy(naive.db, part, cfg, naive.feasible, _Failing())  # type: ignore[attr-defined]
        rounds = plan_rounds(again, [frame])
        assert decide(again, rounds, 1).action == "execute"  # views.max_pushes 1 made: the fallback
