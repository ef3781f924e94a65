"""One pick trial of the reproduction, for any planner configuration (the ablations).

A trial is a fresh seeded bin (``flat``, ``cfg.scene.count`` parts), one pick by the Picker
(captures up to the spec's ``max_views``; the grasp is executed even when predicted failure, so
the confusion table has its lower row), judged by MuJoCo physics. The planner configurations
are plain data (:class:`PlannerSpec`); the same trial function runs all of them on the same seeds.

Evaluation only, after the pick: the simulator's outcome (parts the fingers touched) and the true
poses, for the pose error of what the planner saw. The oracle ablation is the one exception, and
it lives here, not in the planner: its perceiver replaces the estimated poses by the true ones
before planning (an upper bound, never a policy).

A trial is a pure function of ``(config, part, seed, spec, model)``; its record is a
:class:`~binpick.experiments.store.TrialRecord` (the store's row), whose ``extras`` keep what the
tables need: predicted success, first-view prediction, views used, finger contact, pose error.
"""

from __future__ import annotations

import functools
import json
import time
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from binpick.config import Config, config_hash
from binpick.errors import DataError
from binpick.experiments.store import TrialRecord, record_from
from binpick.parts import Part, get_part

TrainOn = Literal["self", "other", "pooled"]


@dataclass(frozen=True)
class PlannerSpec:
    """A planner configuration given to the same runner.

    policy: "learned" (discriminator, ``S - alpha * n_b``) or "naive" (highest stability index).
    classifier: rf, gbdt or svm. use_penalty: the occlusion penalty. max_views: captures per pick
    at most (1 = no iterative recognition). oracle: plan on the true poses (evaluation only).
    train_on: the discriminator's training trials: this part ("self"), the other built-in
    ("other") or the pooled trials of every other part ("pooled"). first_view: the view
    candidate of the bin's first capture instead of the first-trial rule's (the first-view study;
    later captures follow the Picker's own rule).
    """

    name: str
    policy: Literal["learned", "naive"] = "learned"
    classifier: Literal["rf", "gbdt", "svm"] = "rf"
    use_penalty: bool = True
    max_views: int = 3
    oracle: bool = False
    train_on: TrainOn = "self"
    forced_views: bool = False
    first_view: int | None = None

    def as_dict(self) -> dict[str, Any]:
        d = {"name": self.name, "policy": self.policy, "classifier": self.classifier,
             "use_penalty": self.use_penalty, "max_views": self.max_views, "oracle": self.oracle,
             "train_on": self.train_on, "forced_views": self.forced_views}
        if self.first_view is not None:  # only then: the stores of earlier runs keep their keys
            d["first_view"] = self.first_view
        return d


#: the full method (the paper's) and its ablations, in report order
FULL = PlannerSpec("full")
ABLATIONS: tuple[PlannerSpec, ...] = (
    PlannerSpec("naive", policy="naive", max_views=1),
    PlannerSpec("no_penalty", use_penalty=False),
    PlannerSpec("single_view", max_views=1),
    PlannerSpec("oracle", oracle=True),
    PlannerSpec("gbdt", classifier="gbdt"),
    PlannerSpec("svm", classifier="svm"),
    PlannerSpec("cross_other", train_on="other"),
    PlannerSpec("cross_pooled", train_on="pooled"),
)
#: the views curve: exactly 2 and 3 merged views before the pick (1 view is single_view)
FORCED_VIEWS = (PlannerSpec("views_2", max_views=2, forced_views=True),
                PlannerSpec("views_3", max_views=3, forced_views=True))


@functools.lru_cache(maxsize=8)
def _part(spec: str) -> Part:
    return get_part(spec)


def pose_errors(part: Part, hypotheses: Any, truth: np.ndarray) -> dict[str, Any]:
    """Evaluation only: matched hypotheses' translation errors (mm) and detections against ``truth``."""
    from binpick.perception.evaluate import detection_counts, match_poses

    m = match_poses(part, list(hypotheses), list(truth))
    t = [x.t_err * 1e3 for x in m if x.hypothesis >= 0]
    det = detection_counts(m, len(hypotheses))["detected"]
    return {"t_err_mm": float(np.median(t)) if t else None, "detected": int(det)}


def run_pick_trial(cfg: Config, part_spec: str, seed: int, spec: PlannerSpec,
                   model: Any = None) -> TrialRecord:
    """One pick by the planner ``spec`` (with discriminator ``model``) in the fresh bin ``seed``."""
    from binpick.experiments.collect import _database
    from binpick.picking import Picker
    from binpick.sim.world import SimWorld

    part = _part(part_spec)
    t0 = time.perf_counter()
    db = _database(part_spec, cfg.model_copy(update={"seed": 0}).model_dump_json())
    with SimWorld.build(cfg, part, seed=int(seed)) as world, \
            Picker.from_config(cfg, part, model=model if spec.policy == "learned" else None,
                               use_penalty=spec.use_penalty, max_views=spec.max_views,
                               on_failure="execute", db=db) as picker:
        if spec.oracle:
            from binpick.experiments.oracle import use_true_poses

            use_true_poses(picker, world.truth, part)
        if spec.first_view is not None:
            force_first_view(picker, spec.first_view)
        # evaluation only, read before the pick and never given to the planner: the true poses
        # while the planner looks (sensing moves no part)
        truth = world.truth.poses()
        if spec.forced_views:
            pick = _forced_pick(cfg, picker, world.sensor, world.robot, spec.max_views)
        else:
            rec = picker.pick_once(world.sensor, world.robot)
            pick = _Pick(tuple(rec.rounds), rec.executed, rec.outcome, bool(rec.predicted_success),
                         bool(rec.initially_predicted_failure), rec.stop,
                         {k: float(v) for k, v in rec.timings.items()})
        sim = world.truth.last_outcome
        per_round = [pose_errors(part, r.perception.hypotheses, truth) for r in pick.rounds]
    err = per_round[-1] if per_round else {"t_err_mm": None, "detected": 0}
    extras: dict[str, Any] = {
        "spec": spec.name,
        "predicted_success": pick.predicted_success,
        "initially_predicted_failure": pick.initially_failed,
        "views": len(pick.rounds),
        "stop": pick.stop,
        "finger_contact": None if pick.outcome is None else pick.outcome.finger_contact,
        "t_err_mm": err["t_err_mm"],
        "detected": err["detected"],
        "n_b_views": [None if r.best is None else int(r.best.n_b) for r in pick.rounds],
        "predicted_success_views": [bool(r.predicted_success) for r in pick.rounds],
        "t_err_mm_views": [e["t_err_mm"] for e in per_round],
        "detected_views": [e["detected"] for e in per_round],
    }
    timings = dict(pick.timings)
    timings["total"] = time.perf_counter() - t0
    chash = config_hash(cfg)
    if pick.executed is None or pick.outcome is None:
        return record_from(seed, part.name, None, None, timings, chash, extras)
    if sim is not None:
        extras.update({"target": sim.target, "lifted": list(sim.lifted)})
    return record_from(seed, part.name, pick.executed, sim if sim is not None else pick.outcome, timings,
                       chash, extras)


def force_first_view(picker: Any, index: int) -> None:
    """Make view candidate ``index`` the first capture of ``picker``'s bin (the first-view study);
    every later capture follows the Picker's own rule."""
    from binpick.views import ViewChoice

    cands = picker.views.candidates
    if not 0 <= index < len(cands.T_reached):
        raise DataError(f"first view {index} is not a view candidate (0..{len(cands.T_reached) - 1})")
    own = picker.choose_view

    def choose(last: Any = None) -> Any:
        if picker.captures == 0:
            return ViewChoice(int(index), cands.T_reached[index].copy(), 0, "first")
        return own(last)

    picker.choose_view = choose


@dataclass(frozen=True)
class _Pick:
    """What a trial keeps of one pick (from the Picker's record or a forced-views pick)."""

    rounds: tuple[Any, ...]
    executed: Any
    outcome: Any
    predicted_success: bool
    initially_failed: bool
    stop: str
    timings: dict[str, float]


def _forced_pick(cfg: Config, picker: Any, sensor: Any, robot: Any, views: int) -> _Pick:
    """Exactly ``views`` captures merged (the Picker's own view choice), then the best grasp is
    executed whatever its prediction: the views curve's pick."""
    t0 = time.perf_counter()
    robot.park()
    rounds: list[Any] = []
    rnd = None
    for _ in range(views):
        looked = picker.look(sensor, robot, rnd)
        if looked is None:
            break
        rnd = picker.plan(looked[1])
        rounds.append(rnd)
    best = None if rnd is None else rnd.best
    first_failed = not rounds or not rounds[0].predicted_success
    tim = {"plan_s": time.perf_counter() - t0}
    if best is None:
        return _Pick(tuple(rounds), None, None, False, first_failed, "no feasible grasp", tim)
    outcome = robot.execute(best.command(cfg.hand.approach_distance))
    tim["total_s"] = time.perf_counter() - t0
    return _Pick(tuple(rounds), best, outcome, bool(best.predicted_success), first_failed, "", tim)


# -- the worker entry point (a module-level function: it crosses processes) ---------------------

@dataclass(frozen=True)
class TrialJob:
    """One trial for :func:`run_job`: a naive training trial or a pick by ``spec``."""

    kind: Literal["naive", "pick"]
    cfg_json: str
    part: str
    seed: int
    spec: PlannerSpec | None = None
    model: Any = None


@functools.lru_cache(maxsize=4)
def _config(cfg_json: str) -> Config:
    from binpick.config import config_from_dict

    return config_from_dict(json.loads(cfg_json))


def run_job(job: TrialJob) -> TrialRecord:
    """Run one :class:`TrialJob` (in any process or Ray worker)."""
    cfg = _config(job.cfg_json)
    if job.kind == "naive":
        from binpick.experiments.collect import run_trial

        return run_trial(cfg, job.part, job.seed)
    assert job.spec is not None
    return run_pick_trial(cfg, job.part, job.seed, job.spec, job.model)
