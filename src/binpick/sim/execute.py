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

A physics blow-up - non-finite state, a MuJoCo warning (bad qacc, instability, constraint
buffer full), a part moving faster than ``physics.blowup_speed`` or leaving the cell region -
returns ``SimOutcome(valid=False, success=False)`` and restores the cell to its state before
the trial, so a blown-up trial neither counts nor corrupts the bin.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from binpick.errors import SimulationError
from binpick.geometry import FloatArray, invert
from binpick.sim.cell import SimCell, captured_mujoco_warnings, hand_joint_targets
from binpick.types import GraspCommand, PickOutcome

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
    with captured_mujoco_warnings() as messages:
        out = _execute(cell, grasp)
    if messages and not out.valid:
        return SimOutcome(success=False, valid=False, target=out.target, sim_time=out.sim_time,
                           wall_time=out.wall_time, reason=f"{out.reason} ({messages[0].strip()})",
                           extras=out.extras)
    return out


def _execute(cell: SimCell, grasp: GraspCommand) -> SimOutcome:
    import mujoco

    check_grasp(grasp)
    wall0 = time.perf_counter()
    m, d = cell.model, cell.data
    hc, ph = cell.cfg.hand, cell.cfg.physics
    ids = cell.ids
    present = cell.present()
    if not present:
        return SimOutcome(success=False, reason="the bin is empty", wall_time=time.perf_counter() - wall0)

    state0 = np.empty(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_INTEGRATION))
    mujoco.mj_getState(m, d, state0, mujoco.mjtState.mjSTATE_INTEGRATION)
    warn0 = np.array(d.warning.number)
    t_sim0 = d.time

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
        return SimOutcome(success=False, valid=True, target=target, wall_time=time.perf_counter() - wall0,
                           reason=f"the approach pose collides with {', '.join(start_hits)}", extras=extras)
    q_app = d.qpos[ids.hand_qpos].copy()
    q_grasp = hand_joint_targets(T_grasp, q_app)
    poses0 = cell.truth_poses()
    pos0 = poses0[:, :3, 3].copy()

    dt = m.opt.timestep
    fingers = ids.finger_geoms
    finger_set = set(int(g) for g in fingers)
    palm = ids.palm_geom
    geom_part = cell.geom_part
    part_dofs = np.concatenate([np.arange(a, a + 6) for a in ids.part_dof[present]])
    part_qpos = ids.part_qpos[present]
    touched: set[int] = set()
    palm_touched: set[int] = set()
    is_hand = np.zeros(m.ngeom, dtype=bool)
    is_hand[ids.hand_geoms] = True
    is_bin = np.zeros(m.ngeom, dtype=bool)
    is_bin[cell.bin_geoms] = True
    hit_bin = [False]
    vmax2 = ph.blowup_speed ** 2
    part_xyz = part_qpos[:, None] + np.arange(3)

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

    def check() -> None:
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise _Blowup("non-finite state (NaN/inf in qpos or qvel)")
        warn = d.warning.number
        if np.any(warn > warn0):
            names = [mujoco.mjtWarning(k).name for k in np.flatnonzero(warn > warn0)]
            raise _Blowup(f"MuJoCo warning {', '.join(names)}")
        v = d.qvel[part_dofs].reshape(-1, 6)
        v2 = v * v
        if (v2[:, 0] + v2[:, 1] + v2[:, 2]).max() > vmax2:
            raise _Blowup(f"a part moves faster than {ph.blowup_speed} m/s")
        if (v2[:, 3] + v2[:, 4] + v2[:, 5]).max() > MAX_SPIN ** 2:
            raise _Blowup(f"a part spins faster than {MAX_SPIN} rad/s")
        p = d.qpos[part_xyz]
        if np.any(np.abs(p[:, :2]) > REGION_HALF) or np.any(p[:, 2] < -0.2) or np.any(p[:, 2] > 1.5):
            raise _Blowup("a part left the cell region")

    def run(duration: float, chunk: int, hand_cmd, finger_cmd, record: bool,
            on_chunk=None) -> None:
        n = max(1, round(duration / dt))
        k = 0
        while k < n:
            steps = min(chunk, n - k)
            s = (k + steps) / n
            d.ctrl[:6] = hand_cmd(s)
            d.ctrl[6:8] = finger_cmd(s)
            mujoco.mj_step(m, d, nstep=steps)
            k += steps
            check()
            if record or on_chunk is not None:
                fp, pp, left, right = contacts()
                if record and not hit_bin[0] and d.ncon:
                    g1, g2 = d.contact.geom1[:d.ncon], d.contact.geom2[:d.ncon]
                    hit_bin[0] = bool(np.any((is_bin[g1] & is_hand[g2]) | (is_bin[g2] & is_hand[g1])))
                if record:
                    touched.update(fp)
                    palm_touched.update(pp)
                if on_chunk is not None:
                    on_chunk(left, right)

    half_open = opening / 2.0
    closed_cmd = -0.005  # beyond fully closed, so the force limit (not the gain) sets the grip
    hold_flags: list[bool] = []
    reason = ""
    try:
        # approach
        run(hc.descend_time, 2, lambda s: q_app + (q_grasp - q_app) * _smooth(s),
            lambda s: half_open, True)
        cell.carry(T_grasp)
        run(hc.dwell_time, 2, lambda s: q_grasp, lambda s: half_open, True)
        T_now = cell.tcp_pose()
        err = T_grasp[:3, 3] - T_now[:3, 3]
        z_axis = T_grasp[:3, 2]
        deficit = float(np.dot(err, z_axis))
        lateral = float(np.linalg.norm(err - deficit * z_axis))
        extras["depth_deficit"] = deficit
        extras["lateral_error"] = lateral
        blockers = sorted(j for j in contacts()[0] if j != target)
        # close
        run(hc.close_time, 2, lambda s: q_grasp,
            lambda s: half_open + (closed_cmd - half_open) * _smooth(s), True)
        run(0.05, 5, lambda s: q_grasp, lambda s: closed_cmd, True)
        grip = float(np.sum(d.qpos[ids.finger_qpos]))
        extras["grip_width"] = grip
        # lift
        q_lift = q_grasp.copy()
        q_lift[2] += hc.lift_height
        T_lift = T_grasp.copy()
        T_lift[2, 3] += hc.lift_height
        cell.carry(T_lift)
        run(hc.lift_time, 5, lambda s: q_grasp + (q_lift - q_grasp) * _smooth(s), lambda s: closed_cmd, False)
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

        run(hc.hold_time, 5, shake, lambda s: closed_cmd, False,
            on_chunk=lambda left, right: hold_flags.append(left and right))
    except _Blowup as exc:
        mujoco.mj_setState(m, d, state0, mujoco.mjtState.mjSTATE_INTEGRATION)
        cell.park_hand()
        mujoco.mj_forward(m, d)
        return SimOutcome(success=False, valid=False, target=target, sim_time=float(d.time - t_sim0),
                           wall_time=time.perf_counter() - wall0, reason=f"physics blow-up: {exc}",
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
    d.ctrl[6:8] = hc.stroke / 2
    mujoco.mj_step(m, d, nstep=max(1, round(0.05 / dt)))
    cell.park_hand()
    mujoco.mj_step(m, d, nstep=max(1, round(hc.release_time / dt)))
    cell.pin_parked()
    mujoco.mj_forward(m, d)
    valid = bool(np.all(np.isfinite(d.qpos))) and not np.any(d.warning.number > warn0)
    if not valid:
        for i in lifted if success else ():
            cell.restore_part(i)
        mujoco.mj_setState(m, d, state0, mujoco.mjtState.mjSTATE_INTEGRATION)
        cell.park_hand()
        mujoco.mj_forward(m, d)
        return SimOutcome(success=False, valid=False, target=target, wall_time=time.perf_counter() - wall0,
                           reason="physics blow-up after release", extras=extras)
    others = tuple(sorted(j for j in touched if j != target))
    return SimOutcome(
        success=success, valid=True, target=target, finger_contact=bool(others),
        touched=others, lifted=lifted,
        neighbour_displacement=disp, sim_time=float(d.time - t_sim0),
        wall_time=time.perf_counter() - wall0, reason=reason, extras=extras)
