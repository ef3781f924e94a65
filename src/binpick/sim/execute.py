"""A grasp executed as a physics trial in the simulated cell, judged by physics.

Phases (durations in ``cfg.hand``; defaults measured in a probe, docs/physics.md):

1. **start**: the hand is placed at ``grasp.T_world_approach`` with the fingers opened to
   ``grasp.opening``. An opening wider than the stroke is *clamped* to the stroke (a real
   gripper opens as far as it can; the clamp is reported in ``extras["opening_clamped"]``); a
   non-positive or non-finite opening, or a pose that is not a rigid transform, is refused with
   :class:`~binpick.errors.SimulationError`.
2. **approach** (``descend_time`` 0.6 s): the TCP command ramps smoothly (minimum-jerk) along the
   approach axis to ``grasp.T_world_tcp``, then dwells ``dwell_time``. The palm's downward force
   is limited to 30 N, so a finger landing on a neighbour stalls on it instead of crushing it.
3. **close** (``close_time`` 0.4 s): the finger command ramps to fully closed; each finger pushes
   with at most ``grip_force``.
4. **lift** (``lift_time`` 1.0 s): the TCP rises ``lift_height`` (0.10 m) along world z.
5. **hold** (``hold_time`` 0.5 s): the hand shakes (``shake_amplitude`` along world x and y at
   ``shake_frequency``) while holding.

Afterwards the fingers open, the hand is parked out of view and the remaining parts settle for
``release_time``. Parts that came up in a successful pick leave the cell with the hand
(:meth:`SimCell.remove_part`); in a failed pick everything drops back.

Success criterion (all must hold):

* **depth reached**: after the approach the fingertips (TCP) are within ``depth_tolerance``
  (5 mm) of the planned grasp depth along the approach axis. A finger that stalled on a
  neighbour (or on the target's top, or the bin) fails here even if the closing fingers later
  pinch the target's top edge and lift it: that precarious edge pinch must not pass;
* **something between the fingers**: after closing the fingers are not fully closed;
* **lifted**: at the end of the hold the target's centre is at least ``0.5 * lift_height`` above
  where it started;
* **held**: both fingers touch the target in at least 80 % of the hold (shake) and at its end.

Another part coming up too does not change the verdict; it is reported (``lifted``,
``SimOutcome.other_lifted``).

Measured on the first wave's cell (square fingertips, a bare 0.4-friction bin, aluminium parts,
gaps 0-15 mm; docs/regime.md has the calibrated regime, judged by this same criterion), with
naive top-down grasps at the centre of a random part of a 9-part scene, closing across its
width, opening 40 mm, 2 mm lateral error (40 trials each):
rect flat 53 % success (fingers touched a neighbour in 50 %; 95 % success without contact,
10 % with), rect tight 20 %; cyl flat 73 % (contact 45 %; 39 % of contact trials traversed,
the neighbour rolled aside by a median 26 mm), cyl tight 65 %. The depth criterion rejected
5-10 of every 40 trials in which the target was nevertheless lifted (edge pinches). An isolated
part is lifted in 20/20 seeds (rect and cyl). No trial blew up.

Recorded: ``touched`` = other parts a finger touched during approach and closing (MuJoCo
contacts between a finger geom and a part geom); ``lifted`` = parts at least half the lift
height up at the end; ``neighbour_displacement`` = the largest displacement of any other
part that stayed in the bin; sim and wall time. ``extras``: ``depth_deficit`` (m),
``lateral_error`` (m), ``grip_width`` (m), ``hold_contact`` (fraction), ``palm_touched``
(count of other parts the palm touched), ``opening_clamped`` (0/1), ``hit_bin`` (0/1: the hand
touched the bin during approach or closing; a collision-free planner never sends such grasps).

The target (evaluation only, computed from ground truth inside the simulator) is the present
part nearest the TCP at the grasp pose (distance from the TCP to the part's bounding box in
its own frame).

A grasp whose approach pose already penetrates a part or the bin (the arm could not have got
there) fails at once, without physics.

A push (:func:`push`, the Picker's ``views.on_failure = "push"``) is the same kind of trial with
the fingers closed: the hand is placed at ``cmd.T_world_approach``, descends to the start pose in
``descend_time`` (force-limited like a grasp's approach: it stops on a part in the way, as a
compliant arm would), dwells, moves ``cmd.distance`` along ``cmd.direction`` at ``push.speed``
(minimum-jerk), rises by ``cmd.approach_distance``, then is parked while the parts settle, as
after a grasp. Physics decides what moves. The outcome (:class:`SimPushOutcome`) reports what a
controller knows (``depth_deficit``: how far above the start the descent stopped, m; ``stroke``:
how far the TCP went along the direction, m; ``hit_bin`` 0/1) and, for evaluation only, keys
``truth_*``: the target part (nearest the start of the stroke's far side, ``truth_target``), how
far it moved (``truth_target_moved``, m) and along the direction (``truth_target_along``, m), the
largest displacement of another part (``truth_others_moved``, m) and how many parts moved more
than 5 mm (``truth_parts_moved``).

A physics blow-up - non-finite state, a MuJoCo warning (bad qacc, instability, constraint
buffer full), a part moving faster than ``physics.blowup_speed`` or leaving the cell region -
returns ``SimOutcome(valid=False, success=False)`` and restores the cell to its state before
the trial, so a blown-up trial neither counts nor corrupts the bin.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from binpick.errors import SimulationError
from binpick.geometry import FloatArray, backed_off, invert
from binpick.hand import CLOSED_OPENING
from binpick.sim.cell import SimCell, captured_mujoco_warnings, hand_joint_targets
from binpick.types import GraspCommand, PickOutcome, PushCommand, PushOutcome

REGION_HALF = 1.0  # a present part outside |x|,|y| < 1 m or -0.2 < z < 1.5 m has left the cell
MAX_SPIN = 1000.0  # rad/s: no part of the cell spins this fast unless the physics blew up


@dataclass(frozen=True)
class SimOutcome(PickOutcome):
    """A :class:`~binpick.types.PickOutcome` with what only the simulator knows (EVALUATION ONLY).

    target: index of the part the grasp was aimed at (nearest present part to the TCP), or -1.
    touched: indices of *other* parts a finger touched during approach and closing.
    lifted: indices of all parts that came up with the hand.
    neighbour_displacement: largest displacement of any other part that stayed (m).
    """

    target: int = -1
    touched: tuple[int, ...] = ()
    lifted: tuple[int, ...] = ()
    neighbour_displacement: float = 0.0

    @property
    def other_lifted(self) -> bool:
        """True when a part other than the target came up too."""
        return any(i != self.target for i in self.lifted)


def _smooth(s: float) -> float:
    """Minimum-jerk ramp 0 -> 1 for ``s`` in [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def nearest_part(cell: SimCell, p_world: NDArray[np.floating]) -> int:
    """EVALUATION ONLY: index of the present part whose bounding box is nearest ``p_world (3,)``."""
    present = cell.present()
    if not present:
        return -1
    poses = cell.truth_poses()
    best, best_d = -1, np.inf
    for i in present:
        lo, hi = np.asarray(cell.parts[i].mesh.bounds, dtype=np.float64)
        p = (invert(poses[i]) @ np.append(p_world, 1.0))[:3]
        d = float(np.linalg.norm(p - np.clip(p, lo, hi))) + 1e-6 * float(np.linalg.norm(p))
        if d < best_d:
            best, best_d = i, d
    return best


def check_grasp(grasp: GraspCommand) -> None:
    T = np.asarray(grasp.T_world_tcp, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise SimulationError(f"grasp pose must be a finite (4, 4) transform, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise SimulationError("grasp pose rotation is not a proper rotation matrix")
    if not np.isfinite(grasp.opening) or grasp.opening <= 0:
        raise SimulationError(f"grasp opening must be positive (got {grasp.opening!r} m)")
    if not np.isfinite(grasp.approach_distance) or grasp.approach_distance < 0:
        raise SimulationError(f"grasp approach_distance must be >= 0 (got {grasp.approach_distance!r} m)")


def _start_collisions(cell: SimCell, depth: float = 0.001) -> list[str]:
    """Names of what the hand penetrates by more than ``depth`` (m) at its current pose."""
    d = cell.data
    hand = set(int(g) for g in cell.ids.hand_geoms)
    hits: set[str] = set()
    for k in range(d.ncon):
        g1, g2 = int(d.contact.geom1[k]), int(d.contact.geom2[k])
        if d.contact.dist[k] >= -depth or ((g1 in hand) == (g2 in hand)):
            continue
        other = g2 if g1 in hand else g1
        j = int(cell.geom_part[other])
        hits.add(f"part {j}" if j >= 0 else "the bin")
    return sorted(hits)


class _Blowup(Exception):
    pass


CLOSED_CMD = -0.005  # finger command beyond fully closed, so the force limit (not the gain) sets the grip


class _Trial:
    """One physics trial of the hand in ``cell``, a grasp (:func:`execute_grasp`) or a push
    (:func:`execute_push`): the state to return to when the physics blows up, the blow-up checks,
    the driven phases and the release. The caller checks that the bin holds a part first."""

    def __init__(self, cell: SimCell) -> None:
        import mujoco

        self.wall0 = time.perf_counter()
        self.cell, self.m, self.d = cell, cell.model, cell.data
        m, d, ids = self.m, self.d, cell.ids
        self.present = cell.present()
        self.state0 = np.empty(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_INTEGRATION))
        mujoco.mj_getState(m, d, self.state0, mujoco.mjtState.mjSTATE_INTEGRATION)
        self.warn0 = np.array(d.warning.number)
        self.t_sim0 = d.time
        self.dt = m.opt.timestep
        self.part_dofs = np.concatenate([np.arange(a, a + 6) for a in ids.part_dof[self.present]])
        self.part_xyz = ids.part_qpos[self.present][:, None] + np.arange(3)
        self.vmax2 = cell.cfg.physics.blowup_speed ** 2
        self.is_hand = np.zeros(m.ngeom, dtype=bool)
        self.is_hand[ids.hand_geoms] = True
        self.is_bin = np.zeros(m.ngeom, dtype=bool)
        self.is_bin[cell.bin_geoms] = True

    @property
    def sim_time(self) -> float:
        return float(self.d.time - self.t_sim0)

    @property
    def wall_time(self) -> float:
        return time.perf_counter() - self.wall0

    def check(self) -> None:
        """Raise :class:`_Blowup` when the physics blew up (module doc)."""
        import mujoco

        d, ph = self.d, self.cell.cfg.physics
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise _Blowup("non-finite state (NaN/inf in qpos or qvel)")
        warn = d.warning.number
        if np.any(warn > self.warn0):
            names = [mujoco.mjtWarning(k).name for k in np.flatnonzero(warn > self.warn0)]
            raise _Blowup(f"MuJoCo warning {', '.join(names)}")
        v = d.qvel[self.part_dofs].reshape(-1, 6)
        v2 = v * v
        if (v2[:, 0] + v2[:, 1] + v2[:, 2]).max() > self.vmax2:
            raise _Blowup(f"a part moves faster than {ph.blowup_speed} m/s")
        if (v2[:, 3] + v2[:, 4] + v2[:, 5]).max() > MAX_SPIN ** 2:
            raise _Blowup(f"a part spins faster than {MAX_SPIN} rad/s")
        p = d.qpos[self.part_xyz]
        if np.any(np.abs(p[:, :2]) > REGION_HALF) or np.any(p[:, 2] < -0.2) or np.any(p[:, 2] > 1.5):
            raise _Blowup("a part left the cell region")

    def run(self, duration: float, chunk: int, hand_cmd: Callable[[float], FloatArray],
            finger_cmd: Callable[[float], float], on_chunk: Callable[[], None] | None = None) -> None:
        """Step ``duration`` s in chunks of ``chunk`` steps, the hand's six joints commanded
        ``hand_cmd(s)`` and the fingers ``finger_cmd(s)`` (s: 0 -> 1 over the phase); the blow-up
        check and ``on_chunk()`` after every chunk."""
        import mujoco

        m, d = self.m, self.d
        n = max(1, round(duration / self.dt))
        k = 0
        while k < n:
            steps = min(chunk, n - k)
            s = (k + steps) / n
            d.ctrl[:6] = hand_cmd(s)
            d.ctrl[6:8] = finger_cmd(s)
            mujoco.mj_step(m, d, nstep=steps)
            k += steps
            self.check()
            if on_chunk is not None:
                on_chunk()

    def hand_on_bin(self) -> bool:
        """The hand touches the bin (or the ground) now."""
        d = self.d
        if not d.ncon:
            return False
        g1, g2 = d.contact.geom1[:d.ncon], d.contact.geom2[:d.ncon]
        is_bin, is_hand = self.is_bin, self.is_hand
        return bool(np.any((is_bin[g1] & is_hand[g2]) | (is_bin[g2] & is_hand[g1])))

    def restore(self) -> None:
        """Back to the state before the trial, the hand parked."""
        import mujoco

        mujoco.mj_setState(self.m, self.d, self.state0, mujoco.mjtState.mjSTATE_INTEGRATION)
        self.cell.park_hand()
        mujoco.mj_forward(self.m, self.d)

    def release(self) -> bool:
        """The fingers open, the hand is parked out of view and the parts settle for
        ``hand.release_time``; False when the physics blew up meanwhile."""
        import mujoco

        m, d, hc = self.m, self.d, self.cell.cfg.hand
        d.ctrl[6:8] = hc.stroke / 2
        mujoco.mj_step(m, d, nstep=max(1, round(0.05 / self.dt)))
        self.cell.park_hand()
        mujoco.mj_step(m, d, nstep=max(1, round(hc.release_time / self.dt)))
        self.cell.pin_parked()
        mujoco.mj_forward(m, d)
        return bool(np.all(np.isfinite(d.qpos))) and not np.any(d.warning.number > self.warn0)


_Out = TypeVar("_Out", "SimOutcome", "SimPushOutcome")


def _noting_warnings(trial: Callable[[], _Out]) -> _Out:
    """``trial()`` with MuJoCo's warnings captured; an invalid outcome's reason gains the first."""
    with captured_mujoco_warnings() as messages:
        out = trial()
    if messages and not out.valid:
        return replace(out, reason=f"{out.reason} ({messages[0].strip()})")
    return out


def _ramp(q0: FloatArray, q1: FloatArray) -> Callable[[float], FloatArray]:
    """Joint command ``q0 -> q1`` along the minimum-jerk ramp."""
    return lambda s: q0 + (q1 - q0) * _smooth(s)


def execute(cell: SimCell, grasp: GraspCommand, check_reach: bool = True) -> SimOutcome:
    """Execute ``grasp`` in ``cell`` as a physics trial (module doc).

    The hand is driven directly in the simulation, but whether the left arm can make the grasp
    comes from its IK and collision check (:meth:`RobotModel.grasp_feasible`, approach pose
    included). A grasp the arm cannot reach is not attempted: the outcome is ``valid=False``
    (neither a success nor a failure), as a real controller would refuse it.
    ``check_reach=False`` skips that check (hand-made physics tests only).
    """
    check_grasp(grasp)
    if check_reach:
        T = np.asarray(grasp.T_world_tcp, dtype=np.float64)[None]
        if not bool(cell.robot.grasp_feasible(T, approach_distance=grasp.approach_distance,
                                              opening=grasp.opening)[0]):
            return SimOutcome(success=False, valid=False, target=nearest_part(cell, T[0, :3, 3]),
                              reason="not reachable: no collision-free picking-arm IK for the grasp")
    return execute_grasp(cell, grasp)


def execute_grasp(cell: SimCell, grasp: GraspCommand) -> SimOutcome:
    """Run ``grasp`` in ``cell`` (see the module docstring). Mutates the cell's physics state."""
    return _noting_warnings(lambda: _execute(cell, grasp))


def _execute(cell: SimCell, grasp: GraspCommand) -> SimOutcome:
    check_grasp(grasp)
    wall0 = time.perf_counter()
    d = cell.data
    hc = cell.cfg.hand
    ids = cell.ids
    present = cell.present()
    if not present:
        return SimOutcome(success=False, reason="the bin is empty", wall_time=time.perf_counter() - wall0)
    trial = _Trial(cell)

    T_grasp = np.asarray(grasp.T_world_tcp, dtype=np.float64)
    target = nearest_part(cell, T_grasp[:3, 3])
    opening = float(grasp.opening)
    clamped = opening > hc.stroke
    opening = min(opening, hc.stroke)
    cell.set_hand(grasp.T_world_approach, opening)
    cell.carry(grasp.T_world_approach)
    extras: dict[str, float] = {"opening_clamped": float(clamped)}
    start_hits = _start_collisions(cell)
    if start_hits:
        cell.park_hand()
        return SimOutcome(success=False, valid=True, target=target, wall_time=trial.wall_time,
                           reason=f"the approach pose collides with {', '.join(start_hits)}", extras=extras)
    q_app = d.qpos[ids.hand_qpos].copy()
    q_grasp = hand_joint_targets(T_grasp, q_app)
    poses0 = cell.truth_poses()
    pos0 = poses0[:, :3, 3].copy()

    fingers = ids.finger_geoms
    finger_set = set(int(g) for g in fingers)
    palm = ids.palm_geom
    geom_part = cell.geom_part
    touched: set[int] = set()
    palm_touched: set[int] = set()
    hit_bin = [False]

    def contacts() -> tuple[set[int], set[int], bool, bool]:
        """(parts touched by fingers, by the palm, left finger on target, right finger on target)."""
        n = d.ncon
        fp: set[int] = set()
        pp: set[int] = set()
        left = right = False
        if n == 0:
            return fp, pp, left, right
        g1 = d.contact.geom1[:n]
        g2 = d.contact.geom2[:n]
        for a, b in zip(g1.tolist(), g2.tolist(), strict=True):
            for h, o in ((a, b), (b, a)):
                if h in finger_set:
                    j = int(geom_part[o])
                    if j >= 0:
                        fp.add(j)
                        if j == target:
                            if h == fingers[0]:
                                left = True
                            else:
                                right = True
                elif h == palm:
                    j = int(geom_part[o])
                    if j >= 0:
                        pp.add(j)
        return fp, pp, left, right

    def record() -> None:
        """After a chunk of the approach or closing: what the fingers and palm touch, the bin too."""
        fp, pp, _, _ = contacts()
        if not hit_bin[0]:
            hit_bin[0] = trial.hand_on_bin()
        touched.update(fp)
        palm_touched.update(pp)

    half_open = opening / 2.0
    closed_cmd = CLOSED_CMD
    hold_flags: list[bool] = []
    reason = ""
    try:
        # approach
        trial.run(hc.descend_time, 2, _ramp(q_app, q_grasp), lambda s: half_open, record)
        cell.carry(T_grasp)
        trial.run(hc.dwell_time, 2, lambda s: q_grasp, lambda s: half_open, record)
        T_now = cell.tcp_pose()
        err = T_grasp[:3, 3] - T_now[:3, 3]
        z_axis = T_grasp[:3, 2]
        deficit = float(np.dot(err, z_axis))
        lateral = float(np.linalg.norm(err - deficit * z_axis))
        extras["depth_deficit"] = deficit
        extras["lateral_error"] = lateral
        blockers = sorted(j for j in contacts()[0] if j != target)
        # close
        trial.run(hc.close_time, 2, lambda s: q_grasp,
                  lambda s: half_open + (closed_cmd - half_open) * _smooth(s), record)
        trial.run(0.05, 5, lambda s: q_grasp, lambda s: closed_cmd, record)
        grip = float(np.sum(d.qpos[ids.finger_qpos]))
        extras["grip_width"] = grip
        # lift
        q_lift = q_grasp.copy()
        q_lift[2] += hc.lift_height
        T_lift = T_grasp.copy()
        T_lift[2, 3] += hc.lift_height
        cell.carry(T_lift)
        trial.run(hc.lift_time, 5, _ramp(q_grasp, q_lift), lambda s: closed_cmd)
        # hold with a shake along world x and y
        w = 2 * np.pi * hc.shake_frequency
        amp = hc.shake_amplitude
        tt = hc.hold_time

        def shake(s: float) -> FloatArray:
            q = q_lift.copy()
            env = np.sin(np.pi * s)  # fade in and out
            q[0] += amp * env * np.sin(w * s * tt)
            q[1] += amp * env * np.sin(w * s * tt + np.pi / 2)
            return q

        def held() -> None:
            _, _, left, right = contacts()
            hold_flags.append(left and right)

        trial.run(hc.hold_time, 5, shake, lambda s: closed_cmd, held)
    except _Blowup as exc:
        trial.restore()
        return SimOutcome(success=False, valid=False, target=target, sim_time=trial.sim_time,
                           wall_time=trial.wall_time, reason=f"physics blow-up: {exc}",
                           extras=extras)

    poses1 = cell.truth_poses()
    dz = poses1[:, 2, 3] - pos0[:, 2]
    lifted = tuple(int(i) for i in present if dz[i] >= 0.5 * hc.lift_height)
    stayed = [i for i in present if i != target and i not in lifted]
    disp = float(max((np.linalg.norm(poses1[i, :3, 3] - pos0[i]) for i in stayed), default=0.0))
    _, _, left, right = contacts()
    hold_frac = float(np.mean(hold_flags)) if hold_flags else 0.0
    extras["hold_contact"] = hold_frac
    extras["palm_touched"] = float(len(palm_touched - {target}))
    extras["hit_bin"] = float(hit_bin[0])

    depth_ok = deficit <= hc.depth_tolerance
    success = False
    if not depth_ok:
        on = f"part(s) {', '.join(map(str, blockers))}" if blockers else (
            "the bin" if hit_bin[0] else "the target")
        reason = f"fingers stalled {deficit * 1000:.1f} mm short of the grasp depth (on {on})"
    elif grip <= 0.001:
        reason = "fingers closed on nothing"
    elif target not in lifted:
        reason = "target not lifted"
    elif not (left and right) or hold_frac < 0.8:
        reason = f"target not held by both fingers through the hold ({hold_frac:.0%} of it)"
    else:
        success = True
        reason = "lifted and held" + (f" (with part(s) {[i for i in lifted if i != target]})"
                                      if len(lifted) > 1 else "")

    # release: successful picks carry the lifted parts away; otherwise everything drops back
    if success:
        for i in lifted:
            cell.remove_part(i)
    if not trial.release():
        for i in lifted if success else ():
            cell.restore_part(i)
        trial.restore()
        return SimOutcome(success=False, valid=False, target=target, wall_time=trial.wall_time,
                           reason="physics blow-up after release", extras=extras)
    others = tuple(sorted(j for j in touched if j != target))
    return SimOutcome(
        success=success, valid=True, target=target, finger_contact=bool(others),
        touched=others, lifted=lifted,
        neighbour_displacement=disp, sim_time=trial.sim_time,
        wall_time=trial.wall_time, reason=reason, extras=extras)


MOVED = 0.005  # m: a part displaced more than this by a push counts as moved (evaluation only)


@dataclass(frozen=True)
class SimPushOutcome(PushOutcome):
    """A :class:`~binpick.types.PushOutcome` with what only the simulator knows (EVALUATION ONLY).

    target: index of the part the push was aimed at (the present part nearest the point a finger
    width ahead of the start pose), or -1. displacement: ``(N,)`` how far each part moved (m; 0 for
    parts not present)."""

    target: int = -1
    displacement: tuple[float, ...] = ()


def check_push(cmd: PushCommand) -> None:
    """SimulationError unless ``cmd`` is a rigid start pose, a unit horizontal direction and a
    non-negative finite distance."""
    check_grasp(GraspCommand(np.asarray(cmd.T_world_tcp, dtype=np.float64), 1.0, cmd.approach_distance))
    u = np.asarray(cmd.direction, dtype=np.float64)
    unit = u.shape == (3,) and bool(np.all(np.isfinite(u))) and abs(np.linalg.norm(u) - 1.0) <= 1e-6
    if not unit or abs(u[2]) > 1e-6:
        raise SimulationError(f"push direction must be a unit horizontal (3,) vector, got {u.tolist()}")
    if not np.isfinite(cmd.distance) or cmd.distance < 0:
        raise SimulationError(f"push distance must be >= 0 (got {cmd.distance!r} m)")


def push(cell: SimCell, cmd: PushCommand, check_reach: bool = True) -> SimPushOutcome:
    """Execute the push ``cmd`` in ``cell`` as a physics trial (module doc). As with a grasp, the
    left arm must reach the start and end poses (and the poses ``approach_distance`` above them)
    with the fingers closed (:meth:`RobotModel.grasp_feasible`), else nothing moves and the outcome
    is ``valid=False``. ``check_reach=False`` skips that check (hand-made physics tests only)."""
    check_push(cmd)
    if check_reach:
        T = np.stack([np.asarray(cmd.T_world_tcp, dtype=np.float64), cmd.T_world_end])
        ok = cell.robot.grasp_feasible(T, approach_distance=cmd.approach_distance,
                                       opening=np.full(2, CLOSED_OPENING))
        if not bool(np.all(ok)):
            return SimPushOutcome(valid=False, reason="not reachable: no collision-free picking-arm IK "
                                  "for the push's start or end")
    return execute_push(cell, cmd)


def execute_push(cell: SimCell, cmd: PushCommand) -> SimPushOutcome:
    """Run the push ``cmd`` in ``cell`` (module doc). Mutates the cell's physics state."""
    return _noting_warnings(lambda: _push(cell, cmd))


def _push(cell: SimCell, cmd: PushCommand) -> SimPushOutcome:
    check_push(cmd)
    wall0 = time.perf_counter()
    if not cell.present():
        return SimPushOutcome(valid=False, reason="the bin is empty", wall_time=time.perf_counter() - wall0)
    trial = _Trial(cell)
    d, hc, ids = cell.data, cell.cfg.hand, cell.ids
    T0 = np.asarray(cmd.T_world_tcp, dtype=np.float64)
    u = np.asarray(cmd.direction, dtype=np.float64)
    Te = cmd.T_world_end
    Tr = backed_off(Te, cmd.approach_distance)
    target = nearest_part(cell, T0[:3, 3] + hc.finger_width * u)
    cell.set_hand(cmd.T_world_approach, 0.0)
    cell.carry(cmd.T_world_approach)
    hits = _start_collisions(cell)
    if hits:
        cell.park_hand()
        return SimPushOutcome(valid=False, target=target, wall_time=trial.wall_time,
                              reason=f"the push's start pose collides with {', '.join(hits)}")
    q_a = d.qpos[ids.hand_qpos].copy()
    q_0 = hand_joint_targets(T0, q_a)
    q_e = hand_joint_targets(Te, q_0)
    q_r = hand_joint_targets(Tr, q_e)
    pos0 = cell.truth_poses()[:, :3, 3].copy()
    hit_bin = [False]

    def record() -> None:
        hit_bin[0] = hit_bin[0] or trial.hand_on_bin()

    extras: dict[str, float] = {}
    closed = lambda s: CLOSED_CMD  # noqa: E731
    try:
        trial.run(hc.descend_time, 2, _ramp(q_a, q_0), closed, record)
        cell.carry(T0)
        trial.run(hc.dwell_time, 2, lambda s: q_0, closed, record)
        p_start = cell.tcp_pose()[:3, 3]
        extras["depth_deficit"] = float(np.dot(T0[:3, 3] - p_start, T0[:3, 2]))
        trial.run(max(cmd.distance / cell.cfg.push.speed, hc.dwell_time), 2, _ramp(q_0, q_e), closed, record)
        cell.carry(Te)
        trial.run(hc.dwell_time, 2, lambda s: q_e, closed, record)
        extras["stroke"] = float(np.dot(cell.tcp_pose()[:3, 3] - p_start, u))
        trial.run(hc.descend_time, 5, _ramp(q_e, q_r), closed)
    except _Blowup as exc:
        trial.restore()
        return SimPushOutcome(valid=False, target=target, sim_time=trial.sim_time, wall_time=trial.wall_time,
                              reason=f"physics blow-up: {exc}", extras=extras)
    if not trial.release():
        trial.restore()
        return SimPushOutcome(valid=False, target=target, wall_time=trial.wall_time,
                              reason="physics blow-up after release", extras=extras)
    extras["hit_bin"] = float(hit_bin[0])
    present = trial.present
    delta = cell.truth_poses()[:, :3, 3] - pos0
    disp = np.zeros(cell.count)
    disp[present] = np.linalg.norm(delta[present], axis=1)
    others = [i for i in present if i != target]
    extras.update({
        "truth_target": float(target),
        "truth_target_moved": float(disp[target]) if target >= 0 else 0.0,
        "truth_target_along": float(np.dot(delta[target], u)) if target >= 0 else 0.0,
        "truth_others_moved": float(disp[others].max()) if others else 0.0,
        "truth_parts_moved": float(np.sum(disp > MOVED)),
    })
    stalled = extras["depth_deficit"] > hc.depth_tolerance
    reason = (f"pushed {1e3 * extras['stroke']:.0f} mm" + (f" from {1e3 * extras['depth_deficit']:.0f} mm "
              "above the start (the descent stopped on something)" if stalled else ""))
    return SimPushOutcome(valid=True, reason=reason, sim_time=trial.sim_time, wall_time=trial.wall_time,
                          extras=extras, target=target, displacement=tuple(float(x) for x in disp))
