import numpy as np

from binpick.geometry import make_pose, rotation_from_euler
from binpick.parts import get_part
from binpick.perception.evaluate import (
    detection_counts,
    found_mask,
    match_poses,
    pose_error,
    segmentation_errors,
    segmented_right,
    visible_fractions,
)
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


def test_found_mask_agrees_with_the_detection_count():
    rect = get_part("rect")
    truths = [make_pose(t=np.array([x, 0.0, 0.01])) for x in (-0.07, 0.0, 0.07)]
    hyps = [ObjectHypothesis("rect", make_pose(t=np.array([0.001, 0.0, 0.01])), 1.0, 0.0),
            ObjectHypothesis("rect", make_pose(rotation_from_euler("z", [0.5]), np.array([0.07, 0, 0.01])),
                             1.0, 0.0)]
    m = match_poses(rect, hyps, truths)
    assert found_mask(m).tolist() == [False, True, False]  # the second is turned by 29 degrees
    assert found_mask(m, r_tol=np.radians(30)).tolist() == [False, True, True]
    assert detection_counts(m, 2)["detected"] == int(found_mask(m).sum())


def test_segmented_right_by_hand():
    truth = np.array([0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 2, 2, 2, 2, 2, -1])
    # part 0: all in segment 0, which is all part 0; part 1: 4 of 5 in segment 1, which also holds
    # two of part 2's points (4/6 < 0.8); part 2: split 3 / 2 over segments 1 and 2
    labels = np.array([0, 0, 0, 0, 0, 1, 1, 1, 1, 3, 1, 1, 2, 2, 2, 0])
    assert segmented_right(labels, truth, 4).tolist() == [True, False, False, False]
    assert segmented_right(labels, truth, 4, share=0.6).tolist() == [True, True, True, False]


def test_visible_fractions_of_a_part_under_another():
    import trimesh

    rect = get_part("rect")  # 60 x 30 x 20 mm
    K = np.array([[570.0, 0, 160], [0, 570.0, 120], [0, 0, 1]])
    T_cam = make_pose(rotation_from_euler("x", [np.pi]), np.array([0.0, 0.0, 0.6]))  # looking down
    low = make_pose(t=np.array([0.0, 0.0, 0.01]))
    high = make_pose(rotation_from_euler("z", [np.pi / 2]), np.array([0.0, 0.0, 0.05]))  # across it
    far = make_pose(t=np.array([1.0, 0.0, 0.01]))  # outside the image
    v = visible_fractions(rect, [low, high, far], K, T_cam, (240, 320), stride=1)
    # from above, the crossing box hides the middle 30 mm of the lower box's 60: about half
    assert v[1] == 1.0 and abs(v[0] - 0.5) < 0.08 and v[2] == 0.0, v
    lid = trimesh.creation.box(extents=(0.2, 0.2, 0.002))
    lid.apply_translation((0.0, 0.0, 0.1))
    v = visible_fractions(rect, [low, high], K, T_cam, (240, 320),
                          [(np.asarray(lid.vertices), np.asarray(lid.faces))], stride=1)
    assert np.all(v == 0.0), v
