import numpy as np

from binpick.geometry import make_pose, rotation_from_euler
from binpick.parts import get_part
from binpick.perception.evaluate import detection_counts, match_poses, pose_error, segmentation_errors
from binpick.types import ObjectHypothesis


def test_pose_error_modulo_symmetry():
    rect, cyl = get_part("rect"), get_part("cyl")
    T = make_pose(rotation_from_euler("z", [0.3]), np.array([0.01, 0.0, 0.01]))
    flipped = T.copy()
    flipped[:3, :3] = T[:3, :3] @ rotation_from_euler("x", [np.pi])  # a box symmetry
    t, r = pose_error(rect, flipped, T)
    assert t == 0 and r < 1e-6
    spun = T.copy()
    spun[:3, :3] = T[:3, :3] @ rotation_from_euler("x", [0.7])  # about the cylinder's axis
    assert pose_error(cyl, spun, T)[1] < 1e-6
    assert abs(pose_error(rect, spun, T)[1] - 0.7) < 1e-6
    moved = T.copy()
    moved[:3, 3] += [0.003, 0.004, 0.0]
    assert abs(pose_error(rect, moved, T)[0] - 0.005) < 1e-12


def test_matching_and_detection():
    rect = get_part("rect")
    truths = [make_pose(t=np.array([x, 0.0, 0.01])) for x in (-0.07, 0.0, 0.07)]
    hyps = [ObjectHypothesis("rect", make_pose(t=np.array([0.001, 0.0, 0.01])), 1.0, 0.0),
            ObjectHypothesis("rect", make_pose(rotation_from_euler("z", [0.5]), np.array([0.07, 0, 0.01])),
                             1.0, 0.0),
            ObjectHypothesis("rect", make_pose(t=np.array([0.0, 0.1, 0.01])), 1.0, 0.0)]
    m = match_poses(rect, hyps, truths)
    assert [x.hypothesis for x in m] == [-1, 0, 1]
    d = detection_counts(m, len(hyps))
    assert d["detected"] == 1 and d["recall"] == 1 / 3 and d["precision"] == 1 / 3


def test_over_and_under_segmentation_by_hand():
    truth = np.array([0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, -1])
    labels = np.array([0, 0, 0, 0, 1, 1, 2, 2, 1, 1, 1, 1, 0])
    e = segmentation_errors(labels, truth)
    # Segment 1 holds parts 1 and 2 (under); part 1 is split over segments 1 and 2 (over).
    assert e["undersegmented"] == 1 and e["oversegmented"] == 1
    assert e["segments"] == 3 and e["parts"] == 3


def test_pose_error_modulo_symmetry_of_user_meshes(tmp_path):
    from binpick.shapes import write_example

    T = make_pose(rotation_from_euler("xyz", [0.2, -0.4, 1.1]), np.array([0.02, -0.01, 0.03]))

    def turned(axis, angle):  # T turned in the part frame
        out = T.copy()
        out[:3, :3] = T[:3, :3] @ rotation_from_euler(axis, [angle])
        return out

    tri = get_part(write_example("triprism", tmp_path))  # D3 about its z axis
    assert pose_error(tri, turned("z", 2 * np.pi / 3), T)[1] < 1e-6
    assert abs(np.degrees(pose_error(tri, turned("z", np.pi / 3), T)[1]) - 60.0) < 1e-4
    assert abs(np.degrees(pose_error(tri, turned("z", np.radians(130)), T)[1]) - 10.0) < 1e-4
    ring = get_part(write_example("ring", tmp_path))  # revolution about z, with flips
    assert pose_error(ring, turned("z", 1.234), T)[1] < 1e-6
    assert pose_error(ring, turned("x", np.pi), T)[1] < 1e-6
    assert abs(pose_error(ring, turned("x", 0.1), T)[1] - 0.1) < 1e-6
    bracket = get_part(write_example("bracket", tmp_path))  # no symmetry: a flip is 180 degrees off
    assert abs(pose_error(bracket, turned("x", np.pi), T)[1] - np.pi) < 1e-6
    assert abs(pose_error(bracket, turned("z", 0.05), T)[1] - 0.05) < 1e-6
