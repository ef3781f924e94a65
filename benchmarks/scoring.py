"""Benchmark: full grasp scoring (bin pruning + feasibility + feature + forest + penalty).

Scene (``--scene``): ``sim`` (default) is a seeded 9-part ``flat`` scene of the MuJoCo cell,
captured by the simulated sensor from the default pose (placed by the right arm) and perceived by
:class:`~binpick.perception.pipeline.Perceiver` (8 hypotheses, the paper's cap): exactly what the
planner scores in a pick. ``synthetic`` (``binpick.grasping.synthetic.flat_scene``) needs no
renderer: hand-placed parts, their visible surface points, noisy hypotheses, a simple grid.
Feasibility (``--ik``): ``robot`` (default) is the robot stage's ``RobotModel.grasp_feasible``
(batch IK + collision checks, including the approach pose); ``stub`` costs what the robot
helper announced for its batch IK (0.2 ms per candidate) and accepts approaches within 60 deg of
straight down. The forest has the paper's size (200 trees, depth 5),
trained on synthetic features.

Measured in the same run:
* batched: one call per stage for a whole set of candidates (what the planner does);
* one at a time: the same stages called per candidate (the baseline).

``seconds_453``: full scoring of one candidate subset (d * e / f = 172 * 8 / 3 ~ 459, the paper's
453); ``candidates_per_s``: all of G_c (d * e) scored with no early stop, divided by the time.
Targets: >= 5,000 candidates/s on one core, 453 candidates in <= 0.1 s.

    python benchmarks/scoring.py [--quick | --smoke]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import time  # noqa: E402

import numpy as np  # noqa: E402

from _bench import emit, parser, size  # noqa: E402
from binpick.config import Config  # noqa: E402
from binpick.grasping.candidates import Candidates, bin_prune_mask, make_candidates, split_subsets  # noqa: E402
from binpick.grasping.database import load_or_build  # noqa: E402
from binpick.grasping.discriminator import Discriminator  # noqa: E402
from binpick.grasping.policy import GraspScorer, PlanningState  # noqa: E402
from binpick.grasping.swept import FeatureParams  # noqa: E402
from binpick.grasping.synthetic import approach_cone_feasible, flat_scene  # noqa: E402
from binpick.parts import get_part  # noqa: E402

IK_COST_S = 0.0002  # per candidate: the robot helper's batch IK throughput (5k/s) and loop cost


def _busy(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def stub_feasible(T: np.ndarray, opening: np.ndarray) -> np.ndarray:
    _busy(IK_COST_S * len(T))
    return approach_cone_feasible(60.0)(T, opening)


FEASIBLE = stub_feasible


def score(cfg: Config, scorer: GraspScorer, state: PlanningState, c: Candidates, stages: dict[str, float]):
    """Full scoring of candidates ``c``; returns the scores of the feasible ones."""
    t0 = time.perf_counter()
    feat, pen = scorer.prepare(state)
    keep = bin_prune_mask(c.T_world_tcp, c.opening, cfg.hand, cfg.bin, cfg.grasping.floor_clearance)
    t1 = time.perf_counter()
    c = c.take(keep)
    ok = FEASIBLE(c.T_world_tcp, c.opening) if len(c) else np.zeros(0, bool)
    t2 = time.perf_counter()
    c = c.take(ok)
    stages["prune"] = stages.get("prune", 0.0) + t1 - t0
    stages["ik"] = stages.get("ik", 0.0) + t2 - t1
    if len(c) == 0:
        return np.zeros(0)
    return scorer.score(feat, pen, c, stages).score


def one_at_a_time(cfg: Config, scorer: GraspScorer, state: PlanningState, c: Candidates) -> float:
    """Seconds to score ``c`` calling every stage per candidate (state prepared once)."""
    feat, pen = scorer.prepare(state)
    t0 = time.perf_counter()
    for i in range(len(c)):
        one = c.take(np.array([i]))
        if not bin_prune_mask(one.T_world_tcp, one.opening, cfg.hand, cfg.bin, cfg.grasping.floor_clearance)[
            0
        ]:
            continue
        if not FEASIBLE(one.T_world_tcp, one.opening)[0]:
            continue
        scorer.score(feat, pen, one, {})
    return time.perf_counter() - t0


def sim_state(cfg: Config, part) -> PlanningState:
    """The planning state of a perceived seeded scene (one capture from the default pose)."""
    from binpick.perception.pipeline import Perceiver
    from binpick.sim.sensor import default_sensor_pose
    from binpick.sim.world import SimWorld

    with SimWorld.build(cfg, part, 0) as world, Perceiver(cfg, part) as perceiver:
        seen = perceiver.observe(world.sensor.capture(world.robot.move_sensor(default_sensor_pose(cfg))))
    return PlanningState(seen.hypotheses, seen.points, seen.grid)


def main() -> None:
    ap = parser(__doc__, quick="fewer repeats", smoke="1 repeat, 20 candidates one at a time")
    ap.add_argument("--part", default="rect")
    ap.add_argument("--ik", choices=("robot", "stub"), default="robot", help="feasibility check")
    ap.add_argument("--scene", choices=("sim", "synthetic"), default="sim", help="scene to score")
    args = ap.parse_args()
    global FEASIBLE
    reps = size(args, 10, 3, 1)
    cfg = Config()
    ik_label = "stub 0.2 ms/candidate"
    if args.ik == "robot":
        from binpick.grasping.candidates import robot_feasibility
        from binpick.robot.model import RobotModel

        FEASIBLE = robot_feasibility(RobotModel.from_config(cfg), cfg.hand.approach_distance)
        ik_label = "RobotModel.grasp_feasible (IK + collisions, approach pose too)"
    part = get_part(args.part)
    db = load_or_build(part, cfg.hand, cfg.grasping)
    rng = np.random.default_rng(0)
    if args.scene == "sim":
        state = sim_state(cfg, part)
    else:
        sc = flat_scene(part, cfg, rng)
        state = PlanningState(sc.hypotheses, sc.points, sc.grid)
    fp = FeatureParams.from_config(cfg.grasping, cfg.hand)
    X = rng.poisson(1.5, (150, fp.size)).astype(float)
    y = (X[:, :10].sum(axis=1) < 15).astype(int)
    model = Discriminator.train(X, y, cfg.discriminator, fp, part.name)
    scorer = GraspScorer(part, cfg, model)
    cands = make_candidates(db, state.hypotheses)
    subsets, _ = split_subsets(cands.stability, cfg.grasping.subsets)
    first = cands.take(subsets[0])
    score(cfg, scorer, state, first, {})  # warm-up (imports, caches)

    t_sub, t_all, stages = [], [], {}
    n_feasible = 0
    for _ in range(reps):
        st: dict[str, float] = {}
        t0 = time.perf_counter()
        s = score(cfg, scorer, state, first, st)
        t_sub.append(time.perf_counter() - t0)
        n_feasible = len(s)
        for k, v in st.items():
            stages[k] = stages.get(k, 0.0) + v / reps
        t0 = time.perf_counter()
        score(cfg, scorer, state, cands, {})
        t_all.append(time.perf_counter() - t0)
    sec_sub = float(np.median(t_sub))
    per_s = len(cands) / float(np.median(t_all))
    n_one = min(len(first), size(args, len(first), 120, 20))
    sample = first.take(np.random.default_rng(1).choice(len(first), n_one, replace=False))
    t_one = one_at_a_time(cfg, scorer, state, sample)
    one_per_s = n_one / t_one
    print(
        f"scene: {args.scene} flat, 9 x {part.name}, {len(state.points)} cloud points, "
        f"{len(state.hypotheses)} hypotheses"
    )
    print(
        f"G_c: {len(cands)} candidates (d={len(db)}, e={len(state.hypotheses)}); first subset {len(first)}, "
        f"{n_feasible} feasible after pruning + {ik_label}"
    )
    print(
        f"one subset ({len(first)} candidates): {sec_sub * 1e3:.1f} ms (target <= 100 ms); stages ms: "
        + ", ".join(f"{k} {v * 1e3:.1f}" for k, v in stages.items())
    )
    print(f"all of G_c, batched: {per_s:,.0f} candidates/s (target >= 5,000)")
    print(
        f"one at a time ({n_one} candidates): {one_per_s:,.0f} candidates/s -> batched is "
        f"{per_s / one_per_s:.1f}x faster"
    )
    print("(shared 2-core machine: absolute times are noisy; the ratio is measured in this run)")
    emit(
        {
            "candidates_per_s": round(per_s, 1),
            "seconds_453": round(sec_sub, 5),
            "subset_size": len(first),
            "candidates": len(cands),
            "feasible_in_subset": n_feasible,
            "one_at_a_time_per_s": round(one_per_s, 1),
            "speedup": round(per_s / one_per_s, 2),
            "stages_ms": {k: round(v * 1e3, 2) for k, v in stages.items()},
            "scene": args.scene,
            "ik": ik_label,
        },
        args,
        sort_keys=True,
    )


if __name__ == "__main__":
    main()
