"""Learning on the job: the online learner that refits the discriminator from every executed pick
(:mod:`binpick.learning.online`). Planner side: it never imports the simulator."""

from binpick.learning.online import EXPERIMENT, ModelVersion, OnlineLearner, calibration, fit_version

__all__ = ["EXPERIMENT", "ModelVersion", "OnlineLearner", "calibration", "fit_version"]
