"""Batch IK throughput of the left arm on reachable targets, against a one-at-a-time loop.

    python benchmarks/ik.py [--quick | --smoke]

Targets are the tool poses of seeded random collision-free arm configurations (reachable by
construction). The batch form (vectorised damped least squares, ``RobotModel.ik_batch``) and the
plain loop (Pinocchio, ``RobotModel.ik`` per target, same seeds and tolerances) run in the same
process on one core. Also timed: ``grasp_feasible`` (IK + collision check) on a grid of top-down
grasps over the bin floor, and on grasps in random orientations over the bin (mostly infeasible).
The last line is one JSON object.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import time  # noqa: E402

import numpy as np  # noqa: E402

from _bench import emit, parser, size  # noqa: E402
from binpick.config import load_config  # noqa: E402
from binpick.geometry import rotation_angle  # noqa: E402
from binpick.robot import RobotModel  # noqa: E402
from binpick.robot.reach import floor_grasp_grid  # noqa: E402


def _best_of(fn, repeats: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = parser(__doc__, quick="fewer targets and repeats", smoke="100 targets, 20 in the loop, 1 repeat")
    ap.add_argument("--arm", default="left", choices=["left", "right"])
    args = ap.parse_args()
    n_batch, n_loop, repeats = size(args, (5000, 1000, 5), (1000, 200, 3), (100, 20, 1))

    robot = RobotModel.from_config(load_config())
    rng = np.random.default_rng(2024)  # not the seed-table's generator: targets must be new poses
    lo, hi = robot.arm_limits(args.arm)
    q = rng.uniform(lo, hi, size=(3 * n_batch, 6))
    q = q[~robot.arm_in_collision(args.arm, q)][:n_batch]
    T = robot.fk(args.arm, q)

    t_batch, (qb, ok) = _best_of(lambda: robot.ik_batch(args.arm, T), repeats)
    Tb = robot.fk(args.arm, qb[ok])
    pos = np.linalg.norm(Tb[:, :3, 3] - T[ok][:, :3, 3], axis=1)
    rot = [rotation_angle(a[:3, :3] @ b[:3, :3].T) for a, b in zip(Tb, T[ok], strict=True)]

    loop_T = T[:n_loop]
    t_loop, sols = _best_of(lambda: [robot.ik(args.arm, t) for t in loop_T], max(1, repeats // 2))
    loop_ok = np.mean([s is not None for s in sols])

    G = floor_grasp_grid(robot.cfg, nx=9, ny=7, n_yaw=8)
    t_grasp, feas = _best_of(lambda: robot.grasp_feasible(G), repeats)
    # grasp candidates in any orientation over the bin floor: most are infeasible (worst case)
    from scipy.spatial.transform import Rotation

    n_rand = n_batch
    Rr = Rotation.random(n_rand, random_state=rng).as_matrix()
    pr = rng.uniform([-0.08, -0.05, 0.01], [0.08, 0.05, 0.05], size=(n_rand, 3))
    Gr = np.tile(np.eye(4), (n_rand, 1, 1))
    Gr[:, :3, :3], Gr[:, :3, 3] = Rr, pr
    t_rand, feas_r = _best_of(lambda: robot.grasp_feasible(Gr), repeats)

    res = {
        "arm": args.arm,
        "n_targets": len(T),
        "solves_per_s": len(T) / t_batch,
        "success_rate": float(ok.mean()),
        "max_pos_err_m": float(pos.max()),
        "max_rot_err_deg": float(np.degrees(max(rot))),
        "loop_n": len(loop_T),
        "loop_solves_per_s": len(loop_T) / t_loop,
        "loop_success_rate": float(loop_ok),
        "ratio": (len(T) / t_batch) / (len(loop_T) / t_loop),
        "grasp_feasible_n": len(G),
        "grasp_feasible_per_s": len(G) / t_grasp,
        "grasp_feasible_rate": float(feas.mean()),
        "grasp_feasible_random_n": n_rand,
        "grasp_feasible_random_per_s": n_rand / t_rand,
        "grasp_feasible_random_rate": float(feas_r.mean()),
        "quick": args.quick,
    }
    print(f"batch IK : {res['solves_per_s']:9.0f} solves/s  success {res['success_rate']:.4f}  "
          f"(max err {res['max_pos_err_m'] * 1e3:.3f} mm, {res['max_rot_err_deg']:.3f} deg, n={len(T)})")
    print(f"loop IK  : {res['loop_solves_per_s']:9.0f} solves/s  success {res['loop_success_rate']:.4f}  "
          f"(Pinocchio, one target at a time, n={len(loop_T)})")
    print(f"ratio    : {res['ratio']:.1f}x")
    print(f"grasp_feasible: {res['grasp_feasible_per_s']:.0f} candidates/s on {len(G)} top-down grasps "
          f"(IK + collision), feasible {res['grasp_feasible_rate']:.3f}")
    print(f"grasp_feasible: {res['grasp_feasible_random_per_s']:.0f} candidates/s on {n_rand} grasps in "
          f"random orientations over the bin, feasible {res['grasp_feasible_random_rate']:.3f}")
    emit(res, args, sort_keys=True)


if __name__ == "__main__":
    main()
