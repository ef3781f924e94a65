"""binpick.grasping: grasp database, candidates, swept-volume feature, discriminator, penalty, policies.

One plan, in order (paper Secs. 3 and 6)::

    db = load_or_build(part, cfg.hand, cfg.grasping)            # G, cached on disk
    policy = LearnedPolicy(db, part, cfg, feasible, Discriminator.load(path, fp, part.name))
    best = policy(PlanningState(hypotheses, merged_points, grid))  # ScoredGrasp | None
    robot.execute(best.command(cfg.hand.approach_distance))

``feasible`` is ``(T (N, 4, 4), opening (N,)) -> (N,) bool`` (IK-solvable and collision-free), e.g.
``robot_feasibility(RobotModel.from_config(cfg), cfg.hand.approach_distance)``.
"""

from binpick.grasping.candidates import (
    Candidates,
    GraspCandidate,
    bin_prune_mask,
    make_candidates,
    robot_feasibility,
    split_subsets,
    walk_subsets,
)
from binpick.grasping.database import GraspDatabase, build_database, load_or_build
from binpick.grasping.discriminator import Discriminator, cross_val_accuracy
from binpick.grasping.penalty import OcclusionPenalty
from binpick.grasping.policy import (
    GraspScorer,
    LearnedPolicy,
    NaivePolicy,
    PlanningState,
    PlanResult,
    ScoredGrasp,
)
from binpick.grasping.push import PushChoice, choose_push
from binpick.grasping.swept import FeatureParams, SweptFeaturizer, TargetMasks

__all__ = [
    "Candidates",
    "Discriminator",
    "FeatureParams",
    "GraspCandidate",
    "GraspDatabase",
    "GraspScorer",
    "LearnedPolicy",
    "NaivePolicy",
    "OcclusionPenalty",
    "PlanResult",
    "PlanningState",
    "PushChoice",
    "ScoredGrasp",
    "SweptFeaturizer",
    "TargetMasks",
    "bin_prune_mask",
    "build_database",
    "choose_push",
    "cross_val_accuracy",
    "load_or_build",
    "make_candidates",
    "robot_feasibility",
    "split_subsets",
    "walk_subsets",
]
