"""Perception: depth frame -> cloud, occupancy grid, merging across picks (Algorithm 1),
convexity segmentation, per-segment pose estimation with reuse.

The entry point for the pick loop is :class:`Perceiver` (``observe(frame) -> PerceptionResult``);
the stages are usable alone: :func:`frame_to_cloud`, :func:`make_grid` / :func:`update_grid` /
:func:`predict_visible`, :func:`merge_clouds`, :func:`segment_frame`, :class:`PosePool`.
:mod:`binpick.perception.evaluate` is for experiments only (it takes ground truth).
"""

from typing import TYPE_CHECKING

from binpick.lazy import lazy_exports

_LAZY = {
    "Cloud": ".cloud", "frame_to_cloud": ".cloud", "validate_frame": ".cloud",
    "MergeResult": ".merge", "merge_clouds": ".merge",
    "make_grid": ".occupancy", "predict_visible": ".occupancy", "update_grid": ".occupancy",
    "Perceiver": ".pipeline", "PerceptionResult": ".pipeline",
    "PoseEstimator": ".pose", "PosePool": ".pose", "SegmentInput": ".pose",
    "Segmentation": ".segment", "segment_frame": ".segment",
}
__getattr__ = lazy_exports(__name__, _LAZY)

if TYPE_CHECKING:
    from binpick.perception.cloud import Cloud, frame_to_cloud, validate_frame
    from binpick.perception.merge import MergeResult, merge_clouds
    from binpick.perception.occupancy import make_grid, predict_visible, update_grid
    from binpick.perception.pipeline import Perceiver, PerceptionResult
    from binpick.perception.pose import PoseEstimator, PosePool, SegmentInput
    from binpick.perception.segment import Segmentation, segment_frame

__all__ = [
    "Cloud",
    "MergeResult",
    "Perceiver",
    "PerceptionResult",
    "PoseEstimator",
    "PosePool",
    "SegmentInput",
    "Segmentation",
    "frame_to_cloud",
    "make_grid",
    "merge_clouds",
    "predict_visible",
    "segment_frame",
    "update_grid",
    "validate_frame",
]
