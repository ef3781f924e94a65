"""``binpick plan``: the Picker's planning round on recorded frames; nothing is executed.

Frames come in order (several merge as iterative recognition does): frame folders, a ROS 2 bag
or one BOP image. With a state file the Picker first restores what it kept from earlier calls
and saves it again afterwards, so a real cell calls this once per pick. The result is one JSON
document (:func:`round_json`, with the Picker's ``action`` and ``push``, :func:`decide`: the
same decision as ``binpick serve``; after a push the state holds the push and has forgotten the
pile, so the next call is the same pick's fresh look) and, with an output folder, ``plan.json``
and the figures of the chosen grasp (``grasp_swept.png``: grasp, swept volume and the cloud's
points inside it in red; ``grasp_feature.png``; ``grasp_cloud.png``: a top view of the merged
cloud with the fingers).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from binpick.config import Config
from binpick.errors import DataError
from binpick.parts import Part
from binpick.types import DepthFrame, FloatArray, GraspCommand

if TYPE_CHECKING:
    from binpick.grasping.push import PushChoice
    from binpick.views import ViewChoice


def _mat(T: FloatArray | None) -> list[list[float]] | None:
    return None if T is None else [[float(x) for x in row] for row in np.asarray(T)]


def _num(x: float) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def base_frame_grasp(cfg: Config, cmd: GraspCommand) -> dict[str, Any]:
    """The grasp ``cmd`` in the robot's base frame with the picking arm's joints
    (:func:`binpick.robot.frames.grasp_in_base`, the robot of ``cfg``)."""
    from binpick.robot import shared_robot_model
    from binpick.robot.frames import grasp_in_base

    return grasp_in_base(shared_robot_model(cfg), cmd.T_world_tcp, cmd.opening, cmd.approach_distance)


def push_json(cfg: Config, choice: PushChoice, trigger: str) -> dict[str, Any]:
    """The JSON view of a chosen push (:class:`~binpick.grasping.push.PushChoice`): its command in
    the bin's frame (``T_world_tcp``: the stroke's start, the fingers closed; ``T_world_approach``,
    ``T_world_end``, ``direction``, ``distance``, ``approach_distance``), what is pushed and why
    (``hypothesis``, ``why``, ``mode``: "push" or "drag", ``room``, ``run``, ``blocked``, ``trigger``:
    "predicted failure" or "no feasible grasp") and ``base``: the same in the robot's base frame
    (:func:`binpick.robot.frames.push_in_base`)."""
    from binpick.robot import shared_robot_model
    from binpick.robot.frames import push_in_base

    c = choice.command
    return {**choice.as_dict(), "approach_distance": float(c.approach_distance),
            "T_world_approach": _mat(c.T_world_approach), "T_world_end": _mat(c.T_world_end),
            "trigger": trigger,
            "base": push_in_base(shared_robot_model(cfg), c.T_world_tcp, c.direction, c.distance,
                                 c.approach_distance)}


@dataclass(frozen=True)
class Decision:
    """What a pick does after its planning rounds (:func:`decide`): ``action`` (:data:`binpick.
    picking.picker.Action`), the round the verdict rests on, the push when ``action`` is "push",
    and where the next capture should be made (a "capture", or the pick's first view again after
    a push; None otherwise)."""

    action: str
    round: Any
    push: PushChoice | None = None
    next_view: ViewChoice | None = None

    def json(self, cfg: Config) -> dict[str, Any]:
        """``{"action", "push"}`` for a plan document (``push``: :func:`push_json`, or None)."""
        from binpick.picking import Picker

        push = None if self.push is None else push_json(cfg, self.push, Picker.push_trigger(self.round))
        return {"action": self.action, "push": push}


def decide(picker: Any, rounds: Sequence[Any], captures: int) -> Decision:
    """The Picker's decision after ``rounds`` (this pick's since it started or since its last push),
    ``captures`` of them made: :meth:`~binpick.picking.Picker.next_action` (a "capture" with no
    sensor pose left decides without looking), then :meth:`~binpick.picking.Picker.decide` (push,
    or what to do without one). A push is counted and the pile's memory forgotten
    (:meth:`~binpick.picking.Picker.after_push`): the next capture is the pick's first view again.
    ``binpick plan`` and ``binpick serve`` decide with it."""
    last = rounds[-1]
    nxt: ViewChoice | None = None
    action = picker.next_action(last, captures)
    if action == "capture" and (nxt := picker.choose_view(last)) is None:
        action = picker.next_action(last, captures, can_look=False)
    action, rnd, choice = picker.decide(rounds, action)
    if choice is not None:
        picker.after_push(choice.command)
        nxt = picker.choose_view(None)
    return Decision(action, rnd, choice, nxt)


def round_json(rnd: Any, cfg: Config) -> dict[str, Any]:
    """The JSON view of a :class:`~binpick.picking.PlanRound`: the best grasp (TCP and approach
    poses in the bin's frame, opening, S, n_b, score, predicted label, its ``b_y*b_z`` swept-volume
    feature: the row online learning stores with its outcome; ``base``: the grasp and pre-grasp
    poses in the robot's base frame, position + quaternion xyzw and 4x4, with the arm's joints), the
    target's estimated pose, the candidate funnel, the next sensor pose when the prediction is
    failure, the camera pose planned with and, with ``bin.localise``, its correction."""
    seen = rnd.perception
    best = rnd.best
    grasp: dict[str, Any] | None = None
    if best is not None:
        c = best.candidate
        cmd = best.command(cfg.hand.approach_distance)
        target = seen.hypotheses[c.hypothesis]
        grasp = {"T_world_tcp": _mat(cmd.T_world_tcp), "T_world_approach": _mat(cmd.T_world_approach),
                 "opening": float(cmd.opening), "approach_distance": float(cmd.approach_distance),
                 "S": _num(best.S), "n_b": int(best.n_b), "score": _num(best.score),
                 "stability": float(best.stability), "predicted_success": bool(best.predicted_success),
                 "feature": [float(x) for x in np.asarray(best.feature).ravel()],
                 "target": {"hypothesis": int(c.hypothesis), "T_world_obj": _mat(target.T_world_obj),
                            "fitness": float(target.fitness), "segment": int(target.segment)},
                 "base": base_frame_grasp(cfg, cmd)}
    nv = rnd.next_view
    return {
        "grasp": grasp,
        "predicted_success": bool(rnd.predicted_success),
        "detected": len(seen.hypotheses),
        "reused": int(sum(h.reused for h in seen.hypotheses)),
        "funnel": {k: int(v) for k, v in rnd.funnel.items()},
        "counts": {k: int(v) for k, v in rnd.plan.counts.items()},
        "next_sensor_pose": None if nv is None else _mat(nv.T_world_cam),
        "T_world_cam": _mat(rnd.frame.T_world_cam),
        "bin_correction": None if rnd.bin_correction is None else rnd.bin_correction.json(),
    }


def plot_cloud_grasp(rnd: Any, cfg: Config, path: Path) -> Path:
    """Top view of the merged cloud (colour = height) with the chosen grasp's fingers and swept
    box outline and the approach direction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    P = np.asarray(rnd.perception.points)
    fig, ax = plt.subplots(figsize=(7, 5.6), dpi=90)
    if len(P):
        sc = ax.scatter(P[:, 0], P[:, 1], c=P[:, 2], s=0.5, cmap="viridis")
        fig.colorbar(sc, ax=ax, label="world z (m)")
    lx, ly = cfg.bin.inner_size[0] / 2, cfg.bin.inner_size[1] / 2
    ax.plot([-lx, lx, lx, -lx, -lx], [-ly, -ly, ly, ly, -ly], "k-", lw=1)
    best = rnd.best
    if best is not None:
        T = best.candidate.T_world_tcp
        o, y, z = T[:3, 3], T[:3, 1], T[:3, 2]
        half = best.candidate.opening / 2
        t = cfg.hand.finger_thickness
        for s in (-1, 1):  # the fingers' inner faces and their swept span (opening + thickness)
            a, b = o + s * half * y, o + s * (half + t) * y
            ax.plot([a[0], b[0]], [a[1], b[1]], "r-", lw=3)
        a, b = o - half * y, o + half * y
        ax.plot([a[0], b[0]], [a[1], b[1]], "r:", lw=1)
        ax.arrow(o[0] - 0.05 * z[0], o[1] - 0.05 * z[1], 0.045 * z[0], 0.045 * z[1], color="r", width=0.0008)
        label = "predicted success" if best.predicted_success else "predicted FAILURE"
        ax.set_title(f"merged cloud and chosen grasp ({label}, score {best.score:.2f}, n_b {best.n_b})",
                     fontsize=9)
    else:
        ax.set_title("merged cloud: no feasible grasp", fontsize=9)
    ax.set_aspect("equal")
    ax.set_xlabel("world x (m)")
    ax.set_ylabel("world y (m)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plan_rounds(picker: Any, frames: Sequence[DepthFrame]) -> list[Any]:
    """One planning round of ``picker`` (a :class:`~binpick.picking.Picker`) per frame, in order
    (each merged into what it kept), counting each as a capture; the rounds."""
    rounds = []
    for frame in frames:
        rounds.append(picker.plan(frame))
        picker.captures += 1
    return rounds


def plan_document(rounds: Sequence[Any], cfg: Config, part: Part, policy: str, pick: int,
                  state: str | None = None, decision: Decision | None = None) -> dict[str, Any]:
    """The JSON document ``binpick plan`` prints (and ``binpick serve`` returns) for ``rounds``: the
    :func:`round_json` of the round the decision rests on (the last without one), the part, the
    policy ("learned" or "naive"), the frame count, the pick number, the state file, one summary per
    round, ``timings`` (s) summed over the rounds (each round's own are in ``rounds``) and, with
    ``decision`` (:func:`decide`), ``action`` and ``push``."""
    rnd = rounds[-1] if decision is None else decision.round
    doc = round_json(rnd, cfg)
    if decision is not None:
        doc.update(decision.json(cfg))
    doc.update({"part": part.name, "policy": policy, "frames": len(rounds), "pick": int(pick),
                "state": state,
                "rounds": [{"predicted_success": bool(r.predicted_success),
                            "detected": len(r.perception.hypotheses),
                            "score": None if r.best is None else _num(r.best.score),
                            "timings": {k: round(float(v), 4) for k, v in r.timings.items()}}
                           for r in rounds],
                "timings": {k: round(float(sum(r.timings.get(k, 0.0) for r in rounds)), 4)
                            for k in dict.fromkeys(k for r in rounds for k in r.timings)}})
    return doc


def run_plan(cfg: Config, part: Part, frames: Sequence[DepthFrame], model: Path | None = None,
             state: Path | None = None, out: Path | None = None,
             t_start: float | None = None, learn: Path | None = None) -> dict[str, Any]:
    """Plan on ``frames`` in order (module doc); returns the JSON document of the last round with
    ``timings`` (``setup_s``: picker, grasp database, model and state; ``plan_s``: the rounds).

    learn: an online-learning store (:class:`~binpick.learning.OnlineLearner`): the plan uses its
    latest forest (naive while it has none, Thompson exploration until it is trusted); the state
    keeps the chosen grasp's feature, version and mode for ``binpick outcome --learn``, and the
    document says them under ``learning``."""
    from binpick.grasping.discriminator import Discriminator
    from binpick.grasping.swept import FeatureParams
    from binpick.io.frames import check_part
    from binpick.io.state import check_state, load_state, save_state
    from binpick.picking import Picker

    if not frames:
        raise DataError("no frame to plan on")
    t0 = time.perf_counter()
    check_part(part, cfg.bin)
    if state is not None and state.exists():
        check_state(state, cfg, part)  # before the (possibly long) set-up
    if learn is not None and model is not None:
        raise DataError("--learn plans with its store's own forest: give --model or --learn, not both")
    forest = None
    if model is not None:
        if not model.is_file():
            raise DataError(f"model file not found: {model}")
        forest = Discriminator.load(model, FeatureParams.from_config(cfg.grasping, cfg.hand), part.name)
    picks = 0
    learning: dict[str, Any] | None = None
    with Picker.from_config(cfg, part, forest) as picker:
        if learn is not None:
            from binpick.learning import OnlineLearner

            learner = OnlineLearner.attach(picker, learn, background=False)
        if state is not None and state.exists():
            picks = int(load_state(state, picker, cfg, part).get("picks", 0))
        t1 = time.perf_counter()
        rounds = plan_rounds(picker, frames)
        decision = decide(picker, rounds, len(rounds))  # a push: counted, the memory forgotten
        t2 = time.perf_counter()
        best = decision.round.best if decision.action != "push" else None  # the grasp to report on
        if decision.action not in ("capture", "push"):
            picker.pushes_made = []  # the pick ends: its pushes are done with
        info: dict[str, Any] = {}
        if best is not None:
            info = {"feature": [float(x) for x in np.asarray(best.feature).ravel()], "S": _num(best.S)}
        if learn is not None:
            ch = learner.chosen
            v = learner.current if ch is None else ch.version
            learning = {"store": str(learn), "model_version": v.version,
                        "mode": learner.mode(v) if ch is None else ch.mode, "trusted": v.trusted,
                        "samples": v.samples}
            info.update({k: learning[k] for k in ("model_version", "mode")})
        if state is not None:
            save_state(state, picker, cfg, part, picks + 1,
                       None if best is None else best.candidate.T_world_tcp, info)
    policy = "online" if learn is not None else "learned" if forest is not None else "naive"
    doc = plan_document(rounds, cfg, part, policy, picks + 1, None if state is None else str(state),
                        decision)
    if learning is not None:
        doc["learning"] = learning
    timings = {"setup_s": round(t1 - t0, 4), "plan_s": round(t2 - t1, 4)}
    if t_start is not None:
        timings["startup_s"] = round(t0 - t_start, 4)
    timings.update(doc["timings"])
    doc["timings"] = timings
    rnd = rounds[-1]
    if out is not None:
        from binpick.io.paths import out_dir
        from binpick.picking.figures import plot_chosen_grasp

        d = out_dir(out)
        figs = [str(plot_cloud_grasp(rnd, cfg, d / "grasp_cloud.png"))]
        made = plot_chosen_grasp(cfg, part, rnd, d, "grasp")
        if made is not None:
            figs += [str(p) for p in made]
        doc["figures"] = figs
        (d / "plan.json").write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
        doc["out"] = str(d)
    return doc
