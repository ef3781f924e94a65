"""Per-segment pose estimation: bounding-box gate, reuse, initial guess, point-to-plane ICP.

One module per path, each readable alone:

* :mod:`.model`: the part's model (:class:`PoseModel`: model cloud, exact mesh, resting poses),
  the scores (fitness, RMS error against the exact posed mesh) and the registrations (ICP,
  FPFH + RANSAC) every path uses;
* :mod:`.box`: the box fast path (the dominant face, its side faces);
* :mod:`.cylinder`: the cylinder fast path (the mantle, the end face);
* :mod:`.general`: the general path for any mesh (resting-pose and principal-axis hypotheses,
  batched pre-scores, ICP, finalists' refinement);
* :mod:`.verify`: verification against the frame's measured depth (:class:`FreeSpace`);
* :mod:`.estimator`: :class:`PoseEstimator`, the gates, reuse and the choice of path;
* :mod:`.pool`: :class:`PosePool`, one cycle's segments (:class:`SegmentInput`), serial or on a
  pool of workers.
"""

from binpick.perception.pose.estimator import PoseEstimator
from binpick.perception.pose.model import PoseModel
from binpick.perception.pose.pool import PosePool, SegmentInput
from binpick.perception.pose.verify import FreeSpace

__all__ = ["FreeSpace", "PoseEstimator", "PoseModel", "PosePool", "SegmentInput"]
