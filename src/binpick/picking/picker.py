"""The Picker: the paper's pick loop with iterative visual recognition (Sections 4-6 and 8).

Follow one pick through :meth:`Picker.pick_once`; every stage is one call:

1. ``robot.park()``: the picking hand leaves the sensor's view.
2. **Choose a sensor pose** (:class:`~binpick.views.ViewPlanner`): the first capture of every pick
   uses the first-trial rule (``views.pick_first_view``: the pose that sees the most of the floor,
   straight down); a later capture of the same pick the pose that would see most of the best
   grasp's *revealable* blue cells (``views.next_view_rule``).
3. ``robot.move_sensor(pose)`` then ``sensor.capture(pose reached)``.
4. **Plan** (:meth:`Picker.plan`, one round): the frame guard refuses a frame that does not show
   the bin where its camera model says (:mod:`binpick.perception.guard`); perception merges the
   frame into what it kept
   (Algorithm 1), segments, estimates poses (reusing those that still fit; segments no frame has
   seen since the last executed pick are not posed), then the policy walks the candidate subsets
   best first: IK and collisions, swept-volume feature, discriminator ``S``, the penalty on blue
   cells split into those another view could reveal and those none can. Segments beyond
   ``max_objects`` are posed when the first ones hold no predicted success.
5. If the best score is a predicted success, go on; if it is a predicted failure and some unused
   pose could reveal its blue cells, back to 2 (at most ``views.max_views`` captures); with no
   grasp at all, look from the other poses (``views.max_search_views``) before giving up.
6. ``robot.execute(grasp)``; a predicted failure after the last useful view is executed anyway and
   recorded as such (``views.on_failure = "execute"``, the paper's confusion tables need it),
   skipped (``"skip"``) or reported as "bin needs attention" (``"attention"``); with ``"push"``
   the robot (a :class:`binpick.faces.Pusher`) pushes the target part, or the part resting on it,
   toward free space (:func:`binpick.grasping.push.choose_push`), the merged memory is forgotten
   (the pile moved) and the pick starts over from 1, at most ``views.max_pushes`` times, then the
   best predicted failure is executed. With ``"push"`` a pick that found no feasible grasp for the
   parts it saw pushes one of them (the top-most that can be pushed: e.g. off a wall) and looks
   again too. A push is not a grasp attempt: :attr:`PickRecord.pushes` holds them.
7. :meth:`Picker.report_outcome`: a grasp that failed is remembered for this bin, and the
   candidates near it (``grasping.retry_distance`` / ``retry_angle_deg``) are not chosen again:
   when the part did not move, the same grasp would fail the same way. A part picked leaves the
   merged memory (:meth:`Perceiver.forget`), so its points cannot return as a ghost.

The Picker sees the cell only through :class:`binpick.faces.Sensor` and
:class:`binpick.faces.Robot`; it never imports the simulator, so a real cell runs it unchanged.
The robot *model* (kinematics for IK and collision checks) is its own planning tool.
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Literal, Protocol

import numpy as np

from binpick.config import Config
from binpick.errors import BinPickError
from binpick.faces import Pusher, Robot, Sensor
from binpick.geometry import FloatArray
from binpick.grasping.candidates import Feasibility, robot_feasibility
from binpick.grasping.database import GraspDatabase, load_or_build
from binpick.grasping.discriminator import Discriminator
from binpick.grasping.policy import (
    LearnedPolicy,
    NaivePolicy,
    PlanningState,
    PlanResult,
    Policy,
    ScoredGrasp,
    sure_threshold,
    top_height,
)
from binpick.grasping.push import PushChoice, choose_push
from binpick.parts import Part
from binpick.perception.guard import guard_frame
from binpick.perception.pipeline import Perceiver, PerceptionResult
from binpick.picking.records import PickRecord, PlanRound, PushRecord, ViewRecord
from binpick.robot import RobotModel, shared_robot_model
from binpick.types import DepthFrame, ObjectHypothesis, PushCommand
from binpick.views import ViewChoice, ViewPlanner


class OutcomeListener(Protocol):
    """Told every executed grasp's outcome by :meth:`Picker.report_outcome` (the online learner,
    :class:`binpick.learning.OnlineLearner`)."""

    def observe(self, grasp: ScoredGrasp | FloatArray, success: bool, valid: bool = True) -> int | None: ...


OnFailure = Literal["execute", "skip", "attention", "push"]
Action = Literal["execute", "capture", "stop", "skip", "attention", "push"]
MOVE_TRIES = 4  # candidate poses tried when the robot cannot reach the chosen one (ours)
PUSH_PARTS = 3  # with no feasible grasp, the top-most parts a push is looked for on (ours)


class Picker:
    """The pick loop (see the module doc). Holds the perceiver, the policy, the view planner and
    the robot model; keeps the merged cloud, segments, poses and grid from pick to pick.

    Build one with :meth:`from_config`. ``max_views`` / ``on_failure`` default to
    ``cfg.views.max_views`` / ``cfg.views.on_failure``; ``feasible``: the arm's IK and collision
    check a push is checked with (:func:`~binpick.grasping.candidates.robot_feasibility` of the
    config's robot when None). Call :meth:`reset` for a new bin and
    :meth:`close` at the end (or use it as a context manager).
    """

    def __init__(self, cfg: Config, part: Part | Sequence[Part], policy: Policy, perceiver: Perceiver,
                 views: ViewPlanner, *, max_views: int | None = None,
                 on_failure: OnFailure | None = None, feasible: Feasibility | None = None) -> None:
        self.parts = (part,) if isinstance(part, Part) else tuple(part)
        self.cfg, self.policy, self.perceiver, self.views = cfg, policy, perceiver, views
        self.part = self.parts[0]
        self.max_views = int(cfg.views.max_views if max_views is None else max_views)
        if self.max_views < 1:
            raise BinPickError(f"max_views must be >= 1 (got {self.max_views})")
        self.on_failure: OnFailure = cfg.views.on_failure if on_failure is None else on_failure
        # captures a pick may make while it has no grasp at all; one view means one capture
        self.search_views = 1 if self.max_views == 1 else max(self.max_views, cfg.views.max_search_views)
        self.learner: OutcomeListener | None = None  # told each outcome (OnlineLearner.attach sets it)
        if self.on_failure not in ("execute", "skip", "attention", "push"):
            raise BinPickError("on_failure must be 'execute', 'skip', 'attention' or 'push' "
                               f"(got {self.on_failure!r})")
        self.max_pushes = int(cfg.views.max_pushes)
        self._feasible = feasible  # the arm's check for a push (the policy's; None: built when needed)
        self.reset()

    @classmethod
    def from_config(cls, cfg: Config, part: Part | Sequence[Part],
                    model: Discriminator | Mapping[str, Discriminator] | None = None, *,
                    use_penalty: bool = True, max_views: int | None = None,
                    on_failure: OnFailure | None = None, robot_model: RobotModel | None = None,
                    db: GraspDatabase | None = None) -> Picker:
        """The paper's Picker for ``part``: the learned policy with ``model`` (the naive policy,
        highest stability index, when None), the grasp database (cached on disk), the robot model
        of ``cfg`` and its view planner. A mixed bin's kinds (a sequence of parts): each segment is
        identified as one of them (:mod:`binpick.perception.identify`) and grasped with its kind's
        grasp database and discriminator (``model``: part name -> discriminator, one per kind;
        :class:`~binpick.grasping.mixed.MixedPolicy`)."""
        parts = (part,) if isinstance(part, Part) else tuple(part)
        views = shared_view_planner(cfg) if robot_model is None else ViewPlanner(cfg, robot_model)
        robot_model = shared_robot_model(cfg) if robot_model is None else robot_model
        feasible = robot_feasibility(robot_model, cfg.hand.approach_distance)
        models = _models_per_kind(parts, model)

        def kind_policy(p: Part, db_p: GraspDatabase | None) -> Policy:
            db_p = load_or_build(p, cfg.hand, cfg.grasping) if db_p is None else db_p
            m = models.get(p.name)
            if m is None:
                return NaivePolicy(db_p, p, cfg, feasible)
            return LearnedPolicy(db_p, p, cfg, feasible, m, use_penalty=use_penalty)

        policy: Policy
        if len(parts) == 1:
            policy = kind_policy(parts[0], db)
        else:
            from binpick.grasping.mixed import MixedPolicy

            policy = MixedPolicy({p.name: kind_policy(p, None) for p in parts}, {p.name: p for p in parts},
                                 cfg, learned=bool(models))
        return cls(cfg, parts, policy, Perceiver(cfg, parts), views, max_views=max_views,
                   on_failure=on_failure, feasible=feasible)

    # ---------------------------------------------------------------------------------- state
    def reset(self) -> None:
        """A new bin: forget the merged cloud, segments, poses and grid, and the views used."""
        self.perceiver.reset()
        self.captures = 0  # captures made in this bin
        self.pick_captures = 0  # captures made in this pick
        self.failed_grasps: list[FloatArray] = []  # (4, 4) TCP poses of the grasps that failed here
        self._used: list[int] = []  # view candidates not to choose again: this pick's, and the last one
        self.pushes_made: list[PushCommand] = []  # this pick's pushes (not repeated; views.max_pushes)

    def close(self) -> None:
        self.perceiver.close()

    def __enter__(self) -> Picker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --------------------------------------------------------------------------- one round
    def plan(self, frame: DepthFrame) -> PlanRound:
        """One planning round on ``frame`` (merged into the kept state; nothing is executed).

        Perception poses the best ``max_objects`` segments; when they hold no predicted success the
        rest are posed and the policy walks again. The occlusion penalty splits the blue cells into
        those a sensor pose not yet used in this pick could reveal and those no view can
        (:meth:`ViewPlanner.revealable`). When the best grasp is a predicted failure, ``next_view``
        is the pose that would see most of the revealable blue cells of the candidates that revealing
        them could turn into predicted successes (``PlanResult.rescuable``; None: no view can; rule
        ``views.next_view_rule``); with no grasp at all, the pose seeing the most occluded cells.

        The frame guard (:func:`~binpick.perception.guard.guard_frame`, ``guard.enabled``) first
        refuses a frame that does not show the bin where its camera model says, with
        :class:`~binpick.perception.guard.FrameGuardError`, before anything is merged; with
        ``bin.localise`` the frame's camera pose is first refined from the bin it shows (the
        round's ``bin_correction``) and the corrected frame is planned on."""
        t0 = time.perf_counter()
        frame, guard, fix = guard_frame(frame, self.cfg)  # with bin.localise: the corrected frame
        seen = self.perceiver.observe(frame)
        failed = np.asarray(self.failed_grasps, dtype=np.float64).reshape(-1, 4, 4)
        revealable = self.views.revealable(seen.grid, exclude=self.used_views)

        def plan_on(p: PerceptionResult) -> PlanResult:
            return self.policy.plan(PlanningState(p.hypotheses, p.points, p.grid, failed, revealable))

        result = plan_on(seen)
        if not (result.best is not None and result.best.predicted_success) and seen.deferred:
            seen = self.perceiver.pose_deferred(seen)
            result = plan_on(seen)
        t1 = time.perf_counter()
        next_view = None
        best = result.best
        focus = result.focus if self.cfg.views.next_view_rule == "focus" else None
        unsure = best is not None and focus is not None and len(focus) > 0 and not self.confident(best)
        if best is None:
            next_view = self.views.next_view(seen.grid, exclude=self.used_views)
        elif not best.predicted_success or unsure:  # a failure, or a success a view could make sure of
            next_view = self.views.next_view(seen.grid, exclude=self.used_views, focus=focus)
        timings = {f"perception.{k}": v for k, v in seen.timings.items()}
        timings.update({f"planning.{k}": v for k, v in result.timings.items()})
        timings["guard_s"] = guard.seconds + (fix.seconds if fix is not None else 0.0)
        timings["plan_s"] = t1 - t0
        timings["view_s"] = time.perf_counter() - t1
        return PlanRound(frame, seen, result, next_view, timings, fix)

    # ---------------------------------------------------------------------------- one pick
    def pick_once(self, sensor: Sensor, robot: Robot,
                  on_round: Callable[[PlanRound], None] | None = None) -> PickRecord:
        """One pick: up to ``max_views`` captures until a predicted success, then execute (with
        ``on_failure = "push"``: push and start over, see the module doc).

        on_round(round) is called after each planning round, before anything is executed (e.g. to
        save pictures of the bin as the planner saw it). BinPickError when ``on_failure`` is
        "push" and ``robot`` cannot push (no ``push``: :class:`binpick.faces.Pusher`)."""
        if self.on_failure == "push" and not isinstance(robot, Pusher):
            raise BinPickError(f"views.on_failure = 'push' needs a robot that can push (binpick.faces."
                               f"Pusher); {type(robot).__name__} has no push(): use 'execute', 'skip' or "
                               "'attention'")
        t0 = time.perf_counter()
        robot.park()
        self.begin_pick()
        pushes: list[PushRecord] = []
        while True:
            views, rounds, action = self._look_and_plan(sensor, robot, on_round)
            action, rnd, choice = self.decide(rounds, action)
            if choice is None:
                break
            assert isinstance(robot, Pusher)
            tp = time.perf_counter()
            outcome = robot.push(choice.command)
            pushes.append(PushRecord(tuple(views), choice, outcome, self.push_trigger(rnd),
                                     time.perf_counter() - tp))
            if not outcome.valid:  # nothing was pushed: decide on what was seen
                action = self.without_push(rnd)
                break
            self.after_push(choice.command)
            robot.park()
        best = rnd.best
        kind = self.kind_of(rnd, best)
        first_failed = not views[0].predicted_success
        every = [v for p in pushes for v in p.views] + views
        timings = {"plan_s": sum(v.plan_s for v in every), "capture_s": sum(v.capture_s for v in every)}
        if pushes:
            timings["push_s"] = sum(p.seconds for p in pushes)
        if best is None or action != "execute":
            stop = self.stop_reason(rnd, len(views))
            return PickRecord(tuple(views), None, None, False, first_failed, stop, tuple(rounds), timings,
                              pushes=tuple(pushes))
        te = time.perf_counter()
        outcome_g = robot.execute(best.command(self.cfg.hand.approach_distance))
        self.report_outcome(best, outcome_g.success, outcome_g.valid)
        timings["execute_s"] = time.perf_counter() - te
        timings["total_s"] = time.perf_counter() - t0
        return PickRecord(tuple(views), best, outcome_g, best.predicted_success, first_failed, "",
                          tuple(rounds), timings, *kind, pushes=tuple(pushes))

    def _look_and_plan(self, sensor: Sensor, robot: Robot, on_round: Callable[[PlanRound], None] | None
                       ) -> tuple[list[ViewRecord], list[PlanRound], Action]:
        """Steps 2-5 of the module doc: capture and plan until :meth:`next_action` says something else
        than "capture" (or no pose is left); the captures, the rounds and that action."""
        views: list[ViewRecord] = []
        rounds: list[PlanRound] = []
        rnd: PlanRound | None = None
        action: Action = "stop"
        while True:
            tc = time.perf_counter()
            looked = self.look(sensor, robot, rnd)
            if looked is None:
                break  # no reachable sensor pose left
            choice, frame = looked
            capture_s = time.perf_counter() - tc
            rnd = self.plan(frame)
            rounds.append(rnd)
            views.append(ViewRecord.of(choice, rnd, capture_s))
            if on_round is not None:
                on_round(rnd)
            action = self.next_action(rnd, len(views))
            if action != "capture":
                break
        if rnd is None:
            raise BinPickError("no sensor pose candidate is reachable by the sensing arm")
        if action == "capture":  # it wanted to look again but no pose was left
            action = self.next_action(rnd, len(views), can_look=False)
        return views, rounds, action

    @staticmethod
    def last_seen(rounds: Sequence[PlanRound]) -> PlanRound:
        """The round a pick's verdict rests on: the last, unless it posed no part while an earlier
        one did (a search view, looking for hidden parts, lost those a view had found no feasible
        grasp for, a wall hiding them: the pick then ends on what that earlier view saw, not on
        "no part seen")."""
        if not rounds[-1].perception.hypotheses:
            for r in reversed(rounds[:-1]):
                if r.perception.hypotheses:
                    return r
        return rounds[-1]

    def choose_push(self, rnd: PlanRound, avoid: Sequence[PushCommand] = ()) -> PushChoice | None:
        """The push after round ``rnd`` (:func:`~binpick.grasping.push.choose_push`, from the
        planner's hypotheses and merged cloud): on the best grasp's part (or the part resting on
        it); with no grasp at all, on the first of the :data:`PUSH_PARTS` top-most parts that can be
        pushed; not one of the ``avoid`` pushes made already in this pick. None when none can."""
        hyps = rnd.perception.hypotheses
        if not hyps:
            return None
        if self._feasible is None:
            self._feasible = robot_feasibility(shared_robot_model(self.cfg), self.cfg.hand.approach_distance)
        by_name = {p.name: p for p in self.parts}
        parts = [by_name.get(h.part, self.part) for h in hyps]
        best = rnd.best
        if best is not None and 0 <= best.candidate.hypothesis < len(hyps):
            order = [best.candidate.hypothesis]
        else:
            tops = np.array([top_height(parts[i], h) for i, h in enumerate(hyps)])
            order = [int(i) for i in np.argsort(-tops, kind="stable")[:PUSH_PARTS]]
        for j in order:
            choice = choose_push(j, hyps, parts, rnd.perception.points, self.cfg, self._feasible, avoid=avoid)
            if choice is not None:
                return choice
        return None

    def decide(self, rounds: Sequence[PlanRound], action: Action
               ) -> tuple[Action, PlanRound, PushChoice | None]:
        """The pick's decision after its ``rounds`` (those since it started or since its last push)
        ended on :meth:`next_action`'s ``action`` (steps 5-6 of the module doc; :meth:`pick_once`
        and ``binpick serve``/``binpick plan`` decide with it): ``(action, round, push)``, the round
        the verdict rests on (:meth:`last_seen`) and, when ``action`` is "push", the push chosen
        (:meth:`choose_push`, not one of :attr:`pushes_made`). With ``on_failure`` "push" a pick whose
        search views lost the parts an earlier round found no grasp for pushes too; with no push
        left (``views.max_pushes`` made) or none feasible, :meth:`without_push` decides."""
        rnd = self.last_seen(rounds)
        if action == "stop" and rnd is not rounds[-1] and self.on_failure == "push":
            action = "push"  # the search views lost the parts an earlier view found no grasp for
        if action != "push":
            return action, rnd, None
        choice = (self.choose_push(rnd, self.pushes_made) if len(self.pushes_made) < self.max_pushes
                  else None)
        if choice is None:
            return self.without_push(rnd), rnd, None
        return "push", rnd, choice

    @staticmethod
    def without_push(rnd: PlanRound) -> Action:
        """What a pick that cannot push after ``rnd`` does: "execute" its best grasp (a predicted
        failure), or "stop" when it has none."""
        return "execute" if rnd.best is not None else "stop"

    @staticmethod
    def push_trigger(rnd: PlanRound) -> str:
        """Why a pick pushes after ``rnd``: "predicted failure" or "no feasible grasp"."""
        return "predicted failure" if rnd.best is not None else "no feasible grasp"

    def after_push(self, command: PushCommand | None = None) -> None:
        """The pile was pushed (by ``command``: counted in :attr:`pushes_made`, not repeated in this
        pick): everything kept of it may have moved, so the merged cloud, segments, poses and grid
        are forgotten, and the pick starts over with the first-trial view (any pose may be used
        again)."""
        if command is not None:
            self.pushes_made.append(command)
        self.perceiver.reset()
        self._used = []
        self.pick_captures = 0

    @staticmethod
    def kind_of(rnd: PlanRound, grasp: ScoredGrasp | None) -> tuple[str | None, float | None]:
        """The kind of part ``grasp`` (of round ``rnd``) grasps, as perception identified it, and the
        identification's margin (None: one kind was posed); (None, None) without a grasp."""
        hyps = rnd.perception.hypotheses
        if grasp is None or not 0 <= grasp.candidate.hypothesis < len(hyps):
            return None, None
        h = hyps[grasp.candidate.hypothesis]
        return h.part, h.identity_margin

    def next_action(self, rnd: PlanRound, captures: int, can_look: bool = True) -> Action:
        """What to do after round ``rnd``, the ``captures``-th of this pick: "execute" a predicted
        success (unless it clears the threshold by less than ``views.confident_margin`` and a view
        could make sure of a candidate: then "capture"); "capture" again while a predicted failure
        could be rescued (some unused pose could
        reveal the blue cells of a candidate it would turn into a success, within ``max_views``) or
        while there is no grasp at all (up to ``views.max_search_views`` captures: the parts may be
        hidden from here; with ``max_views`` 1 a pick makes exactly one capture); otherwise "stop"
        with no grasp (with ``on_failure`` "push" and parts seen: "push"), and with a predicted
        failure what ``on_failure`` says ("execute", "skip", "attention" or "push"; :meth:`pick_once`
        executes once ``views.max_pushes`` pushes were made). ``binpick serve`` asks the same."""
        if rnd.predicted_success:
            unsure = rnd.best is not None and not self.confident(rnd.best)
            if can_look and unsure and captures < self.max_views and rnd.next_view is not None:
                return "capture"  # a success by a small margin that a view could make sure of
            return "execute"
        if can_look:
            if rnd.best is not None and captures < self.max_views and rnd.next_view is not None:
                return "capture"
            if rnd.best is None and captures < self.search_views:
                return "capture"
        if rnd.best is None:  # with "push": push a part seen (one against a wall, say) and look again
            return "push" if self.on_failure == "push" and rnd.perception.hypotheses else "stop"
        return self.on_failure

    def confident(self, grasp: ScoredGrasp) -> bool:
        """``grasp`` is a predicted success by at least ``views.confident_margin``: no later view
        is spent on it."""
        return grasp.predicted_success and not grasp.score < sure_threshold(self.cfg)

    def stop_reason(self, rnd: PlanRound, captures: int) -> str:
        """Why a pick ending on ``rnd`` executed nothing (see :meth:`next_action`)."""
        best = rnd.best
        if best is None:
            return "no part seen" if not rnd.perception.hypotheses else "no feasible grasp"
        if self.on_failure == "skip":
            return "predicted failure (skipped)"
        return (f"bin needs attention: the best grasp is a predicted failure after {captures} view(s) "
                f"(S {best.S:.2f}, {best.n_b} blue cells, {best.n_b - best.n_r} of them hidden from every "
                f"reachable view, score {best.score:.2f})")

    def report_outcome(self, grasp: ScoredGrasp | FloatArray, success: bool, valid: bool = True) -> None:
        """The executed ``grasp``'s outcome (:meth:`pick_once` calls it; a caller driving the cell
        itself, e.g. ``binpick serve``, calls it after ``robot.execute``, with the grasp or its
        (4, 4) ``T_world_tcp`` as it was kept on disk): a grasp that failed is not chosen again in
        this bin (see ``grasping.retry_distance``); a part picked leaves the merged memory (its
        hypothesis: the grasp's, or for a bare pose the one nearest its TCP); every execution makes
        perception trust only what it sees again. An attempt that does not count (``valid``
        False: nothing was executed, or the run broke) is not held against it. With a
        :attr:`learner` (online learning) the outcome is its next training row."""
        T = grasp.candidate.T_world_tcp if isinstance(grasp, ScoredGrasp) else np.asarray(grasp)
        hyps = self.perceiver.hypotheses
        j = grasp.candidate.hypothesis if isinstance(grasp, ScoredGrasp) else _nearest(hyps, T, self.parts)
        if valid and success and 0 <= j < len(hyps):
            self.perceiver.forget(hyps[j])  # its points must not come back as a ghost
        self.perceiver.mark_executed()
        if valid and not success:
            self.failed_grasps.append(np.asarray(T, dtype=np.float64).reshape(4, 4).copy())
        if self.learner is not None:  # online learning: the executed grasp is a training row
            self.learner.observe(grasp, success, valid)

    # ------------------------------------------------- the view rule, for callers driving a cell
    def begin_pick(self) -> None:
        """A new pick: it may return to any sensor pose but the one the last pick ended on (fixed
        cameras: to any, each pick captures from them again)."""
        self._used = [] if self.cfg.sensor.mount == "fixed" else self._used[-1:]
        self.pick_captures = 0
        self.pushes_made = []

    def choose_view(self, last: PlanRound | None = None) -> ViewChoice | None:
        """Where the next capture should be made (the rule of :meth:`look`): ``last``'s suggestion
        (the previous round of this pick); else the first-trial rule for the first capture of a bin
        and, with ``views.pick_first_view = "first"``, of every pick; else the most occluded cells,
        never a pose in :attr:`used_views`."""
        if last is not None and last.next_view is not None:
            return last.next_view
        if self.captures == 0 or (self.pick_captures == 0 and self.cfg.views.pick_first_view == "first"):
            return self.views.first_view()
        return self.views.next_view(self.perceiver.grid, exclude=list(self._used))

    def mark_used(self, index: int) -> None:
        """View candidate ``index`` was captured from: not to be chosen again in this pick."""
        self._used.append(int(index))
        self.pick_captures += 1

    @property
    def used_views(self) -> tuple[int, ...]:
        """Candidate indices not to choose again (this pick's, and the last pick's final one)."""
        return tuple(self._used)

    @used_views.setter
    def used_views(self, indices: tuple[int, ...] | list[int]) -> None:
        self._used = [int(i) for i in indices]

    def look(self, sensor: Sensor, robot: Robot,
             last: PlanRound | None = None) -> tuple[ViewChoice, DepthFrame] | None:
        """Choose the next sensor pose, move the camera there and capture. The first capture of a
        bin uses the first-trial rule; later ones the most occluded cells (the last round's
        suggestion when it has one), never a pose this pick already used nor the previous pick's
        last one. A pose the robot cannot reach is excluded and the next best tried. None when no
        candidate is reachable."""
        exclude = list(self._used)
        choice = self.choose_view(last)
        for _ in range(MOVE_TRIES):
            if choice is None:
                return None
            T: FloatArray | None = robot.move_sensor(choice.T_world_cam)
            if T is not None:
                frame = sensor.capture(np.asarray(T, dtype=np.float64))
                self.captures += 1
                self.mark_used(choice.index)
                return choice, frame
            exclude.append(choice.index)
            choice = self.views.next_view(self.perceiver.grid, exclude=exclude)
        return None


def _nearest(hyps: tuple[ObjectHypothesis, ...], T_world_tcp: FloatArray, parts: tuple[Part, ...]) -> int:
    """Index of the hypothesis whose part the TCP at ``T_world_tcp (4, 4)`` lies in (nearest
    origin within half its kind's largest extent), -1 for none."""
    if not hyps:
        return -1
    d = [float(np.linalg.norm(h.T_world_obj[:3, 3] - np.asarray(T_world_tcp)[:3, 3])) for h in hyps]
    j = int(np.argmin(d))
    reach = {p.name: 0.5 * float(np.max(p.extents)) for p in parts}
    return j if d[j] <= reach.get(hyps[j].part, max(reach.values())) else -1


def _models_per_kind(parts: tuple[Part, ...],
                     model: Discriminator | Mapping[str, Discriminator] | None) -> dict[str, Discriminator]:
    """Part name -> discriminator: ``model`` for a single kind, a mapping with every kind (or none)
    for a mixed bin; BinPickError naming what is missing."""
    if model is None:
        return {}
    if not isinstance(model, Mapping):
        if len(parts) > 1:
            raise BinPickError(f"a mixed bin ({', '.join(p.name for p in parts)}) needs one discriminator "
                               "per kind: give them by part name")
        return {parts[0].name: model}
    missing = [p.name for p in parts if p.name not in model]
    if missing:
        raise BinPickError(f"no discriminator for {', '.join(missing)}: a mixed bin needs one per kind "
                           "(or none, the naive policy)")
    return {p.name: model[p.name] for p in parts}


@functools.lru_cache(maxsize=4)
def _view_planner(cfg_json: str) -> ViewPlanner:
    from binpick.config import config_from_dict

    cfg = config_from_dict(json.loads(cfg_json))
    return ViewPlanner(cfg, shared_robot_model(cfg))


def shared_view_planner(cfg: Config) -> ViewPlanner:
    """One :class:`ViewPlanner` per process and config: its candidates (IK for every polyhedron pose,
    0.2-1.6 s) are computed once; the planner keeps no other state, so Pickers share it."""
    return _view_planner(cfg.model_copy(update={"seed": 0}).model_dump_json())
