"""The Picker's typed records: one :class:`PlanRound` per capture, one :class:`PickRecord` per pick.

They hold only what the planner knew and what the cell reported (:class:`~binpick.types.PickOutcome`).
What a simulator alone knows (true target, parts touched) is not here: experiments read it from
the simulated world's evaluation-only handle.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from binpick.geometry import FloatArray
from binpick.grasping.policy import PlanResult, ScoredGrasp
from binpick.grasping.push import PushChoice
from binpick.perception.guard import BinCorrection
from binpick.perception.pipeline import PerceptionResult
from binpick.types import DepthFrame, PickOutcome, PushOutcome
from binpick.views import ViewChoice


@dataclass(frozen=True)
class PlanRound:
    """One planning round on one captured frame, in the paper's order: merge (Algorithm 1),
    segment, pose (with reuse), candidates subset by subset, IK and collisions, feature,
    discriminator, ``S - alpha * n_b``.

    frame: the frame planned on. perception: what perception made of it (merged cloud, segments,
    hypotheses, grid). plan: the policy's result (best grasp, counts, funnel). next_view: where the
    view planner would look next (only computed when the best grasp is a predicted failure, a
    success by less than ``views.confident_margin``, or there is none). timings: seconds per stage
    (perception and planning), ``plan_s`` the whole round from frame to chosen grasp.
    bin_correction: with ``bin.localise``, the correction of the frame's camera pose (``frame`` is
    then the corrected frame).
    """

    frame: DepthFrame
    perception: PerceptionResult
    plan: PlanResult
    next_view: ViewChoice | None
    timings: dict[str, float] = field(default_factory=dict)
    bin_correction: BinCorrection | None = None  # bin.localise's refinement of the frame's camera pose

    @property
    def best(self) -> ScoredGrasp | None:
        return self.plan.best

    @property
    def predicted_success(self) -> bool:
        return self.best is not None and self.best.predicted_success

    @property
    def funnel(self) -> dict[str, int]:
        """Subset size -> IK-feasible -> predicted success (the paper's 453 -> 98 -> 50)."""
        return dict(self.plan.funnel)

    @property
    def plan_s(self) -> float:
        return float(self.timings.get("plan_s", 0.0))


@dataclass(frozen=True)
class ViewRecord:
    """One capture of a pick and the round planned on it.

    T_world_cam: ``(4, 4)`` pose the camera was at. choice: the view planner's choice (candidate
    index, the pose it asked for, its score and rule: "first" for the first capture of a bin,
    "occluded" for the most occluded cells revealed). S, n_b, score: of the best
    grasp (None when there was none; S is None for the naive policy); n_r: its blue cells another
    view could reveal. detected / reused: poses
    estimated / carried over. capture_s: seconds moving and capturing; plan_s: the planning round.
    """

    T_world_cam: FloatArray
    choice: ViewChoice
    S: float | None
    n_b: int | None
    score: float | None
    predicted_success: bool
    detected: int
    reused: int
    funnel: dict[str, int]
    capture_s: float
    plan_s: float
    timings: dict[str, float] = field(default_factory=dict)
    n_r: int | None = None

    @property
    def rule(self) -> str:
        return self.choice.rule

    @classmethod
    def of(cls, choice: ViewChoice, rnd: PlanRound, capture_s: float) -> ViewRecord:
        b = rnd.best
        hyps = rnd.perception.hypotheses
        return cls(np.asarray(rnd.frame.T_world_cam, dtype=np.float64).copy(), choice,
                   None if b is None or np.isnan(b.S) else float(b.S),
                   None if b is None else int(b.n_b), None if b is None else float(b.score),
                   rnd.predicted_success, len(hyps), sum(h.reused for h in hyps), rnd.funnel,
                   float(capture_s), rnd.plan_s, dict(rnd.timings), None if b is None else int(b.n_r))

    def as_dict(self) -> dict[str, Any]:
        return {"T_world_cam": np.round(self.T_world_cam, 6).tolist(), "rule": self.rule,
                "view": self.choice.index, "view_score": self.choice.score,
                "S": self.S, "n_b": self.n_b, "n_r": self.n_r, "score": self.score,
                "predicted_success": self.predicted_success, "detected": self.detected,
                "reused": self.reused, "funnel": self.funnel, "capture_s": round(self.capture_s, 4),
                "plan_s": round(self.plan_s, 4)}


@dataclass(frozen=True)
class PushRecord:
    """One push of a pick (``views.on_failure = "push"``): an action, not a grasp attempt.

    views: the captures that led to it (their rounds ended on a predicted failure, or on no feasible
    grasp: ``trigger``). choice: what was pushed, which way and why
    (:class:`~binpick.grasping.push.PushChoice`). outcome: the robot's report (its ``extras`` may
    hold a simulator's evaluation-only ``truth_*`` figures: the planner never reads them).
    seconds: wall time of the push.
    """

    views: tuple[ViewRecord, ...]
    choice: PushChoice
    outcome: PushOutcome
    trigger: str
    seconds: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        o = self.outcome
        return {"views": [v.as_dict() for v in self.views], "trigger": self.trigger, **self.choice.as_dict(),
                "outcome": {"valid": o.valid, "reason": o.reason, "sim_time": round(o.sim_time, 3),
                            "wall_time": round(o.wall_time, 3),
                            "extras": {k: round(float(v), 5) for k, v in o.extras.items()}},
                "seconds": round(self.seconds, 3)}


@dataclass(frozen=True)
class PickRecord:
    """One pick: its captures, the grasp executed and what the cell reported.

    views: one :class:`ViewRecord` per capture (at most ``views.max_views``). executed: the grasp
    sent to the robot, None when nothing was executed (``stop`` says why: "no part seen",
    "no feasible grasp", "predicted failure (skipped)"). outcome: the robot's report, None when
    nothing was executed. predicted_success: the executed (or best) grasp's label;
    initially_predicted_failure: the first view's best grasp was a predicted failure (or there was
    none). rounds: the planning round of each view (frames, perception, plans); the last one's
    perception is what the next pick builds on. part: the kind of part the executed grasp takes, as
    perception identified it (a mixed bin; a single kind: its name), None when nothing was executed;
    identity_margin: that identification's lead over the runner-up kind (None: one kind was posed).
    pushes: the pushes made before the last captures (``views.on_failure = "push"``): ``views``,
    ``rounds`` and the first-view figures are those after the last push, on the pile as it then
    lay; a push is not an attempt (:attr:`attempted` is about the grasp only).
    """

    views: tuple[ViewRecord, ...]
    executed: ScoredGrasp | None
    outcome: PickOutcome | None
    predicted_success: bool
    initially_predicted_failure: bool
    stop: str = ""
    rounds: tuple[PlanRound, ...] = ()
    timings: dict[str, float] = field(default_factory=dict)
    part: str | None = None
    identity_margin: float | None = None
    pushes: tuple[PushRecord, ...] = ()

    @property
    def last_round(self) -> PlanRound | None:
        return self.rounds[-1] if self.rounds else None

    @property
    def attempted(self) -> bool:
        """A grasp was executed and the attempt counts (valid)."""
        return self.outcome is not None and self.outcome.valid

    @property
    def success(self) -> bool:
        return self.outcome is not None and self.outcome.valid and self.outcome.success

    @property
    def rescued(self) -> bool:
        """A predicted success that the first view had predicted failure: more views rescued it."""
        return self.predicted_success and self.initially_predicted_failure

    @property
    def plan_s(self) -> list[float]:
        return [v.plan_s for v in self.views]

    def as_dict(self) -> dict[str, Any]:
        ex = self.executed
        out = self.outcome
        return {
            "views": [v.as_dict() for v in self.views],
            "executed": None if ex is None else {
                "T_world_tcp": np.round(ex.candidate.T_world_tcp, 6).tolist(),
                "opening": round(ex.candidate.opening, 5), "stability": round(ex.stability, 4),
                "S": None if np.isnan(ex.S) else round(ex.S, 4), "n_b": ex.n_b,
                "score": round(ex.score, 4), "grasp": ex.candidate.grasp,
                "hypothesis": ex.candidate.hypothesis, "part": self.part,
                "identity_margin": self.identity_margin},
            "outcome": None if out is None else {
                "success": out.success, "valid": out.valid, "finger_contact": out.finger_contact,
                "reason": out.reason, "sim_time": round(out.sim_time, 3),
                "wall_time": round(out.wall_time, 3)},
            "predicted_success": self.predicted_success,
            "initially_predicted_failure": self.initially_predicted_failure,
            "rescued": self.rescued, "stop": self.stop,
            "pushes": [p.as_dict() for p in self.pushes],
            "timings": {k: round(v, 4) for k, v in self.timings.items()},
        }
