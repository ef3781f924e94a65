"""The simulated cell as one MuJoCo model: floor, bin, N parts and a floating two-finger hand.

Frames and units
----------------
World origin = centre of the bin's inner floor, z up, metres, radians (the MJCF uses
``<compiler angle="radian"/>``). The robot stands on the -x side of the bin. The bin's floor
slab occupies ``-wall < z < 0`` and the ground plane lies at ``z = -wall``.

Parts
-----
Each part is a free body ``part{i}`` whose body frame *is* the part frame of
:class:`~binpick.parts.Part` (so ``data.xpos/xmat`` of the body give the part pose).

* ``rect`` (kind ``box``): one exact ``box`` geom.
* ``cyl`` (kind ``cylinder``): one exact ``cylinder`` geom, rotated so its axis is the part's x.
* user meshes (kind ``mesh``): convex pieces from ``coacd`` (cached on disk in
  ``binpick.cache.cache_dir("coacd")/<fingerprint>.npz``; a convex mesh is used as one piece),
  one mesh geom each. MuJoCo re-centres every mesh asset on its own centroid and re-orients it to its
  principal axes, and moves the *geom* frame (``geom_xpos/geom_xmat``) there; the vertices stay
  where they were in the body frame. Therefore the part pose is read from the **body** frame
  (``xpos/xmat``), never from a mesh geom's frame (which is the piece's inertial frame).
  ``tests/sim/test_cell.py`` checks this.

Contact and solver settings (measured in a probe; the numbers are below and in docs/physics.md)
--------------------------------------------------------------------------------------
* ``timestep 0.002``, ``integrator implicitfast`` (Euler blew up with these gains),
  ``cone elliptic``, ``impratio 10`` (pyramidal / impratio 1 let held parts slip),
  ``iterations 100``.
* every geom: ``condim 4`` (torsional friction keeps a held part from spinning),
  ``solref "0.005 1"`` and ``solimp "0.95 0.99 0.001 0.5 2"``: stiff contacts; MuJoCo's
  default soft contacts let fingers sink up to 12 mm into neighbours (false successes).
* friction: fingers 1.0 (``physics.finger_friction``), parts 0.4 (``part_friction``), the bin's
  floor and walls 0.7 (``bin_friction``: a rubber- or PU-lined tote), the ground outside the bin
  0.4. MuJoCo uses the larger of the two geoms' friction, so finger/part contacts get 1.0,
  part/bin 0.7 and part/part 0.4 (docs/regime.md gives the physical reasons and the sweep).

The hand
--------
A floating hand body ``hand`` whose frame is the TCP of :class:`~binpick.types.GraspCommand`
(origin midway between the fingertips, z = approach, y = closing). It carries six joints:
slides along world x, y, z, then hinges about z, y, x (intrinsic, in that order), all through
the TCP, driven by position actuators. With ``R0`` the top-down rest orientation (tool z =
world -z), the TCP orientation is ``Rz(a) Ry(b) Rx(c) R0``; it is singular only when the
fingers' motion-plane normal (tool x) is vertical, i.e. for horizontal approaches.
Force limits (measured in a probe): +-50 N sideways, 30 N downwards (50 N up), +-10 N m about each axis.
The downward limit decides what happens when a finger lands on a neighbour: the hand stalls
instead of crushing it. All hand bodies are gravity-compensated (``gravcomp 1``).
Two fingers on slide joints along tool y, coupled by a joint equality (symmetric about the
TCP), each driven by a position actuator limited to ``cfg.hand.grip_force`` (15 N). Each finger
is one geom: a box, or with a fingertip chamfer (``hand.tip_chamfer_width/height``) the convex
prism of :func:`binpick.hand.finger_profile` (a mesh geom ``finger_{l,r}_mesh``: flat
inner face, flat tip, steep outer bevel), the same profile the planner's hand model uses.

Rendering
---------
``<visual><global offwidth/offheight>`` fit ``cfg.sensor`` (at least 640 x 480). The model's
``statistic extent`` is fixed at 1 m (parked parts far away would otherwise inflate it), so the
clipping planes are ``znear`` 0.01 m and ``zfar`` 50 m.

Removal of parts without recompiling
------------------------------------
A removed part is *parked*: its collisions are disabled (``contype = conaffinity = 0``), it is
gravity-compensated, moved far outside the cell and pinned there at zero velocity.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from binpick.cache import cache_dir, replacing
from binpick.config import Config
from binpick.errors import SceneError, SimulationError
from binpick.geometry import FloatArray
from binpick.hand import finger_profile
from binpick.parts import Part
from binpick.robot import RobotModel
from binpick.robot.description import fixed_camera_index, fixed_cameras
from binpick.sim.arm import arm_mjcf, arm_poses, drawn, mj_quat

# Top-down rest orientation of the TCP: tool z = world -z, tool y = world -y, tool x = world x.
R_REST: FloatArray = np.diag([1.0, -1.0, -1.0])
# Hand gains (measured in a probe): palm kp 10000 N/m, kv 150 N s/m; fingers kp 2000, kv 10.
_PALM_KP, _PALM_KV = 10000.0, 150.0
_ROT_KP, _ROT_KV, _ROT_TORQUE = 60.0, 1.5, 10.0
_FINGER_KP, _FINGER_KV = 2000.0, 10.0
_PALM_MASS, _FINGER_MASS = 0.30, 0.05
PARK_BASE: FloatArray = np.array([20.0, 0.0, 1.0])  # parked parts live far outside the cell


def _f(v: float) -> str:
    return f"{float(v):.9g}"


def _vec(v: NDArray[np.number] | tuple[float, ...] | list[float]) -> str:
    return " ".join(_f(x) for x in v)


def _mjquat(R: NDArray[np.floating]) -> str:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return _vec([w, x, y, z])


@contextmanager
def captured_mujoco_warnings() -> Iterator[list[str]]:
    """Collect MuJoCo's warning messages in a list instead of printing them and writing
    ``MUJOCO_LOG.TXT`` to the working directory; the previous handler is restored afterwards."""
    import mujoco

    messages: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    try:
        yield messages
    finally:
        mujoco.set_mju_user_warning(previous)


def convex_pieces(part: Part, max_pieces: int = 16) -> list[tuple[FloatArray, NDArray[np.int64]]]:
    """Convex pieces ``[(vertices (V, 3) m, faces (F, 3))]`` of a part's mesh (part frame).

    A convex mesh is returned as its hull; otherwise ``coacd`` decomposes it, cached on disk
    under ``cache_dir("coacd")/<part.fingerprint>.npz`` so a mesh is decomposed once.
    """
    mesh = part.mesh
    if mesh.is_convex:
        hull = mesh.convex_hull
        return [(np.asarray(hull.vertices, dtype=np.float64), np.asarray(hull.faces, dtype=np.int64))]
    path = cache_dir("coacd") / f"{part.fingerprint}.npz"
    if path.is_file():
        data = np.load(path)
        n = int(data["n"])
        return [(data[f"v{k}"], data[f"f{k}"]) for k in range(n)]
    import coacd

    coacd.set_log_level("error")
    cm = coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64))
    raw = coacd.run_coacd(cm, threshold=0.05, max_convex_hull=max_pieces, seed=0)
    pieces: list[tuple[FloatArray, NDArray[np.int64]]] = []
    import trimesh

    for v, f in raw:
        hull = trimesh.Trimesh(np.asarray(v), np.asarray(f)).convex_hull
        if hull.volume > 1e-12:
            pieces.append((np.asarray(hull.vertices, dtype=np.float64),
                           np.asarray(hull.faces, dtype=np.int64)))
    if not pieces:
        raise SimulationError(f"convex decomposition of part {part.name!r} produced no pieces")
    arrays: dict[str, NDArray[np.generic]] = {"n": np.array(len(pieces))}
    for k, (v, f) in enumerate(pieces):
        arrays[f"v{k}"] = v
        arrays[f"f{k}"] = f
    with replacing(path) as tmp:
        np.savez(tmp, **arrays)  # type: ignore[arg-type]
    return pieces


#: the colour of each kind of part in a mixed bin, in the order the kinds first appear among the
#: instances (pictures only; the depth sensor sees no colour); a single kind keeps the first
KIND_RGBA = ("0.75 0.75 0.8 1", "0.85 0.65 0.35 1", "0.45 0.7 0.5 1", "0.6 0.5 0.8 1")


def instance_parts(part: Part | Sequence[Part], count: int) -> tuple[Part, ...]:
    """The part of each of ``count`` instances: ``part`` repeated, or a per-instance sequence of
    ``count`` parts (a mixed bin). SceneError when the lengths differ."""
    if isinstance(part, Part):
        return (part,) * int(count)
    parts = tuple(part)
    if len(parts) != int(count):
        raise SceneError(f"expected {count} parts, one per instance, got {len(parts)}")
    return parts


def _part_geoms(part: Part, i: int, cfg: Config, rgba: str = KIND_RGBA[0]) -> tuple[str, str]:
    """(asset xml, geom xml) for part ``i``."""
    ph = cfg.physics
    common = (f'class="part" density="{_f(ph.part_density)}" rgba="{rgba}"')
    if part.kind == "box":
        hx, hy, hz = (d / 2.0 for d in part.dims)
        return "", f'<geom name="part{i}_g0" type="box" size="{_vec([hx, hy, hz])}" {common}/>'
    if part.kind == "cylinder":
        r, length = part.dims
        q = _mjquat(Rotation.from_euler("y", np.pi / 2).as_matrix())
        return "", (f'<geom name="part{i}_g0" type="cylinder" size="{_f(r)} {_f(length / 2)}" '
                    f'quat="{q}" {common}/>')
    assets, geoms = [], []
    for k, (v, f) in enumerate(convex_pieces(part)):
        assets.append(f'<mesh name="part{i}_m{k}" vertex="{_vec(v.ravel())}" face="{_vec(f.ravel())}"/>')
        geoms.append(f'<geom name="part{i}_g{k}" type="mesh" mesh="part{i}_m{k}" {common}/>')
    return "\n".join(assets), "\n".join(geoms)


def build_mjcf(cfg: Config, part: Part | Sequence[Part], count: int) -> str:
    """The whole cell as an MJCF string (see the module docstring for frames and settings);
    ``part``: the one part of every instance, or one per instance (a mixed bin)."""
    if count < 1:
        raise SceneError(f"part count must be at least 1 (got {count})")
    parts = instance_parts(part, count)
    kinds = list(dict.fromkeys(p.name for p in parts))
    ph, hand, b = cfg.physics, cfg.hand, cfg.bin
    lx, ly, lz = b.inner_size
    w = b.wall_thickness
    sr, si = _vec(ph.solref), _vec(ph.solimp)
    part_fric = f"{_f(ph.part_friction)} 0.005 0.0001"
    finger_fric = f"{_f(ph.finger_friction)} 0.005 0.0001"
    bin_fric = f"{_f(ph.bin_friction)} 0.005 0.0001"
    # bin: floor slab + four walls (walls along x span the full outer length)
    bin_geoms = [
        ("floor_slab", (0, 0, -w / 2), (lx / 2 + w, ly / 2 + w, w / 2)),
        ("wall_xp", (lx / 2 + w / 2, 0, lz / 2), (w / 2, ly / 2 + w, lz / 2)),
        ("wall_xm", (-lx / 2 - w / 2, 0, lz / 2), (w / 2, ly / 2 + w, lz / 2)),
        ("wall_yp", (0, ly / 2 + w / 2, lz / 2), (lx / 2, w / 2, lz / 2)),
        ("wall_ym", (0, -ly / 2 - w / 2, lz / 2), (lx / 2, w / 2, lz / 2)),
    ]
    bin_xml = "\n".join(f'<geom name="bin_{n}" type="box" pos="{_vec(p)}" size="{_vec(s)}" class="bin"/>'
                        for n, p, s in bin_geoms)
    assets, bodies = [], []
    for i in range(count):
        a, g = _part_geoms(parts[i], i, cfg, KIND_RGBA[kinds.index(parts[i].name) % len(KIND_RGBA)])
        if a:
            assets.append(a)
        pos = PARK_BASE + np.array([0.0, 0.2 * i, 0.0])
        bodies.append(f'<body name="part{i}" pos="{_vec(pos)}"><freejoint name="part{i}_free"/>{g}</body>')
    # hand geometry in the TCP frame: fingertips at z = 0, fingers extend towards -z to the palm
    fw, ft, fl = hand.finger_width, hand.finger_thickness, hand.finger_length
    px, py, pz = hand.palm_size
    half_stroke = hand.stroke / 2
    grip = hand.grip_force
    finger = (
        '<body name="finger_{s}" pos="0 0 0">'
        '<inertial pos="0 {sy} {iz}" mass="{m}" diaginertia="1e-5 1e-5 1e-5"/>'
        '<joint name="finger_{s}" type="slide" axis="0 {ax} 0" range="0 {hs}" armature="0.01" damping="1" '
        'solreflimit="0.005 1"/>'
        '{geom}'
        '</body>')
    chamfered = hand.tip_chamfer_width > 0 and hand.tip_chamfer_height > 0
    profile = finger_profile(hand)  # (K, 2) finger cross-section (y outwards, z), m

    def finger_geom(s: str, sign: float) -> str:
        if not chamfered:
            return (f'<geom name="finger_{s}" type="box" pos="0 {_f(sign * ft / 2)} {_f(-fl / 2)}" '
                    f'size="{_f(fw / 2)} {_f(ft / 2)} {_f(fl / 2)}" class="finger"/>')
        return f'<geom name="finger_{s}" type="mesh" mesh="finger_{s}_mesh" class="finger"/>'

    for s, sign in (("l", 1.0), ("r", -1.0)):
        if chamfered:  # the prism: the profile at x = -w/2 and x = +w/2, y mirrored for the -y finger
            verts = [(x, sign * y, z) for x in (-fw / 2, fw / 2) for y, z in profile]
            assets.append(f'<mesh name="finger_{s}_mesh" vertex="{_vec(np.ravel(verts))}"/>')
    fingers = "\n".join(
        finger.format(s=s, sy=_f(sign * ft / 2), iz=_f(-fl / 2), m=_f(_FINGER_MASS), ax=_f(sign),
                      hs=_f(half_stroke), geom=finger_geom(s, sign))
        for s, sign in (("l", 1.0), ("r", -1.0)))
    arm_assets, arm_bodies = "", ""
    if drawn(cfg):  # the arm on its stand (binpick.sim.arm)
        arm_assets, arm_bodies = arm_mjcf(shared_robot(cfg))
        assets.append(arm_assets)
    palm_z = -fl - pz / 2
    cam_w, cam_h = cfg.sensor.width, cfg.sensor.height
    rot_fr = f"{-_ROT_TORQUE} {_ROT_TORQUE}"
    grip_fr = f"{-grip:.9g} {grip:.9g}"
    xml = f"""
<mujoco model="binpick_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_f(ph.timestep)}" integrator="{ph.integrator}" cone="{ph.cone}"
          impratio="{_f(ph.impratio)}" iterations="{ph.iterations}" gravity="0 0 -9.81"/>
  <size memory="16M"/>
  <statistic extent="1" center="0 0 0.05"/>
  <visual><global offwidth="{max(cam_w, 640)}" offheight="{max(cam_h, 480)}"/>
    <quality shadowsize="0"/><map znear="0.01" zfar="50"/></visual>
  <default>
    <geom condim="{ph.condim}" solref="{sr}" solimp="{si}" friction="{part_fric}"/>
    <default class="bin"><geom friction="{bin_fric}" rgba="0.35 0.45 0.6 1"/></default>
    <default class="part"><geom/></default>
    <default class="finger"><geom friction="{finger_fric}" rgba="0.2 0.2 0.2 1"/></default>
  </default>
  <asset>
    {"".join(assets)}
  </asset>
  <worldbody>
    <light name="top" pos="0 0 1.5" dir="0 0 -1" directional="true"/>
    <geom name="ground" type="plane" pos="0 0 {_f(-w)}" size="3 3 0.1" rgba="0.6 0.6 0.55 1"/>
    {bin_xml}
    {"".join(bodies)}
    {arm_bodies}
    <body name="hand" pos="0 0 0" gravcomp="1">
      <inertial pos="0 0 0" mass="0.02" diaginertia="1e-5 1e-5 1e-5"/>
      <joint name="hand_x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="hand_y" type="slide" axis="0 1 0"/>
      <joint name="hand_z" type="slide" axis="0 0 1"/>
      <joint name="hand_rz" type="hinge" axis="0 0 1" armature="0.002"/>
      <joint name="hand_ry" type="hinge" axis="0 1 0" armature="0.002"/>
      <joint name="hand_rx" type="hinge" axis="1 0 0" armature="0.002"/>
      <body name="palm" quat="{_mjquat(R_REST)}" gravcomp="1">
        <site name="tcp" pos="0 0 0" size="0.002"/>
        <inertial pos="0 0 {_f(palm_z)}" mass="{_f(_PALM_MASS)}" diaginertia="2e-4 1e-4 2e-4"/>
        <geom name="palm" type="box" pos="0 0 {_f(palm_z)}" size="{_vec([px / 2, py / 2, pz / 2])}"
              class="finger" rgba="0.3 0.3 0.35 1"/>
        {fingers.replace('<body name="finger', '<body gravcomp="1" name="finger')}
      </body>
    </body>
  </worldbody>
  <contact><exclude body1="finger_l" body2="finger_r"/></contact>
  <equality><joint joint1="finger_l" joint2="finger_r" polycoef="0 1 0 0 0" solref="0.005 1"/></equality>
  <actuator>
    <position name="a_x" joint="hand_x" kp="{_PALM_KP}" kv="{_PALM_KV}" forcerange="-50 50"/>
    <position name="a_y" joint="hand_y" kp="{_PALM_KP}" kv="{_PALM_KV}" forcerange="-50 50"/>
    <position name="a_z" joint="hand_z" kp="{_PALM_KP}" kv="{_PALM_KV}" forcerange="-30 50"/>
    <position name="a_rz" joint="hand_rz" kp="{_ROT_KP}" kv="{_ROT_KV}" forcerange="{rot_fr}"/>
    <position name="a_ry" joint="hand_ry" kp="{_ROT_KP}" kv="{_ROT_KV}" forcerange="{rot_fr}"/>
    <position name="a_rx" joint="hand_rx" kp="{_ROT_KP}" kv="{_ROT_KV}" forcerange="{rot_fr}"/>
    <position name="a_fl" joint="finger_l" kp="{_FINGER_KP}" kv="{_FINGER_KV}" forcerange="{grip_fr}"/>
    <position name="a_fr" joint="finger_r" kp="{_FINGER_KP}" kv="{_FINGER_KV}" forcerange="{grip_fr}"/>
  </actuator>
</mujoco>
"""
    return xml


def hand_joint_targets(T_world_tcp: NDArray[np.floating],
                       near: NDArray[np.floating] | None = None) -> FloatArray:
    """The six hand joint values ``(x, y, z, a, b, c)`` that put the TCP at ``T_world_tcp (4, 4)``.

    ``near`` (6,): current joint values; the hinge angles are unwrapped to the nearest
    equivalent so the hand never spins a full turn.
    """
    T = np.asarray(T_world_tcp, dtype=np.float64)
    M = T[:3, :3] @ R_REST.T
    a, b, c = Rotation.from_matrix(M).as_euler("ZYX")
    q = np.array([T[0, 3], T[1, 3], T[2, 3], a, b, c])
    if near is not None:
        for k in (3, 5):
            q[k] = near[k] + (q[k] - near[k] + np.pi) % (2 * np.pi) - np.pi
    return q


@dataclass(frozen=True)
class CellIds:
    hand_qpos: NDArray[np.int64]   # (6,) qpos addresses of the hand joints
    hand_dof: NDArray[np.int64]    # (6,)
    finger_qpos: NDArray[np.int64]  # (2,)
    finger_dof: NDArray[np.int64]
    part_body: NDArray[np.int64]   # (N,)
    part_qpos: NDArray[np.int64]   # (N,) start of each free joint's 7 qpos
    part_dof: NDArray[np.int64]    # (N,) start of each free joint's 6 dofs
    part_geoms: tuple[NDArray[np.int64], ...]
    finger_geoms: NDArray[np.int64]  # (2,) left, right
    palm_geom: int
    hand_geoms: NDArray[np.int64]
    tcp_site: int


class SimCell:
    """The simulated cell: a compiled MuJoCo model with N parts and the hand.

    The physics trial of a grasp lives above it (:func:`binpick.sim.execute.execute`, which reads
    ``ids``, ``geom_part`` and ``bin_geoms``); :class:`binpick.sim.world.SimRobot` is the
    :class:`binpick.faces.Robot` made of both. Build one with :func:`binpick.sim.piles.build_scene`
    (seeded layouts) or :func:`build_cell` (explicit poses).

    model, data: the MuJoCo model and state. cfg: the config. parts: EVALUATION ONLY, the part of
    each instance (a mixed bin holds several kinds); part: the first instance's (a single-kind
    bin's one part).
    """

    def __init__(self, cfg: Config, part: Part | Sequence[Part], count: int) -> None:
        import mujoco

        self.cfg = cfg
        self.count = int(count)
        self.parts = instance_parts(part, self.count)
        self.part = self.parts[0]
        xml = build_mjcf(cfg, self.parts, self.count)
        try:
            self.model = mujoco.MjModel.from_xml_string(xml)
        except ValueError as exc:
            raise SimulationError(f"cannot compile the cell model: {exc}") from None
        self.data = mujoco.MjData(self.model)
        m = self.model

        def jid(name: str) -> int:
            return int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name))

        def gid(name: str) -> int:
            return int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name))

        hand_j = [jid(n) for n in ("hand_x", "hand_y", "hand_z", "hand_rz", "hand_ry", "hand_rx")]
        fing_j = [jid("finger_l"), jid("finger_r")]
        part_b = [int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"part{i}")) for i in range(self.count)]
        part_j = [jid(f"part{i}_free") for i in range(self.count)]
        part_geoms = tuple(np.flatnonzero(m.geom_bodyid == b) for b in part_b)
        hand_body = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand"))
        hand_geoms = np.flatnonzero(np.isin(m.geom_bodyid, np.flatnonzero(
            m.body_rootid == hand_body)))
        self.ids = CellIds(
            hand_qpos=m.jnt_qposadr[hand_j].astype(np.int64),
            hand_dof=m.jnt_dofadr[hand_j].astype(np.int64),
            finger_qpos=m.jnt_qposadr[fing_j].astype(np.int64),
            finger_dof=m.jnt_dofadr[fing_j].astype(np.int64),
            part_body=np.array(part_b, dtype=np.int64),
            part_qpos=m.jnt_qposadr[part_j].astype(np.int64), part_dof=m.jnt_dofadr[part_j].astype(np.int64),
            part_geoms=part_geoms, finger_geoms=np.array([gid("finger_l"), gid("finger_r")], dtype=np.int64),
            palm_geom=gid("palm"), hand_geoms=hand_geoms.astype(np.int64),
            tcp_site=int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tcp")),
        )
        # geom id -> part index (-1 for non-part geoms)
        self.geom_part = np.full(m.ngeom, -1, dtype=np.int64)
        for i, g in enumerate(part_geoms):
            self.geom_part[g] = i
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(m.ngeom)]
        self.bin_geoms = np.array([g for g, n in enumerate(names) if n.startswith("bin_") or n == "ground"],
                                   dtype=np.int64)
        self._present = np.ones(self.count, dtype=bool)
        self.q_right: FloatArray | None = None  # right-arm joints after move_sensor
        self.settle_time_used = 0.0  # simulated seconds the scene took to come to rest (build_scene)
        self._contype0 = m.geom_contype.copy()
        self._conaff0 = m.geom_conaffinity.copy()
        self._arm_bodies: dict[str, int] = {}
        self._q_carry: FloatArray | None = None  # the picking arm's last carried posture (carry)
        if drawn(cfg):  # the drawn arm's links (binpick.sim.arm), by body name
            body_names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or "" for b in range(m.nbody)]
            self._arm_bodies = {n: b for b, n in enumerate(body_names)
                                if n.startswith("arm_") and n != "arm_stand"}
        self.park_hand()
        mujoco.mj_forward(m, self.data)

    # ----------------------------------------------------------------------------- state helpers
    def set_part_poses(self, poses: NDArray[np.floating]) -> None:
        """Place the present parts at ``poses (N, 4, 4)`` (world frame), at rest."""
        import mujoco

        P = np.asarray(poses, dtype=np.float64)
        if P.shape != (self.count, 4, 4):
            raise SceneError(f"expected part poses of shape ({self.count}, 4, 4), got {P.shape}")
        if not np.all(np.isfinite(P)):
            raise SceneError("part poses contain non-finite values")
        for i in range(self.count):
            a = self.ids.part_qpos[i]
            self.data.qpos[a:a + 3] = P[i, :3, 3]
            x, y, z, w = Rotation.from_matrix(P[i, :3, :3]).as_quat()
            self.data.qpos[a + 3:a + 7] = [w, x, y, z]
            d = self.ids.part_dof[i]
            self.data.qvel[d:d + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def set_hand(self, T_world_tcp: NDArray[np.floating], opening: float) -> None:
        """Teleport the hand to ``T_world_tcp (4, 4)`` with the fingers ``opening`` m apart, at rest."""
        import mujoco

        ids = self.ids
        q = hand_joint_targets(T_world_tcp, self.data.qpos[ids.hand_qpos])
        half = float(np.clip(opening / 2.0, 0.0, self.cfg.hand.stroke / 2.0))
        self.data.qpos[ids.hand_qpos] = q
        self.data.qvel[ids.hand_dof] = 0.0
        self.data.qpos[ids.finger_qpos] = half
        self.data.qvel[ids.finger_dof] = 0.0
        self.data.ctrl[:6] = q
        self.data.ctrl[6:8] = half
        mujoco.mj_forward(self.model, self.data)

    def pose_arm(self, q_full: NDArray[np.floating] | None = None) -> None:
        """Draw the arm (robots other than the HiroNX, :mod:`binpick.sim.arm`) at ``q_full`` (default:
        the robot's rest posture)."""
        if not self._arm_bodies:
            return
        robot = self.robot
        names, T = arm_poses(robot, robot.q_home if q_full is None else q_full)
        for n, Tn in zip(names, T, strict=True):
            b = self._arm_bodies.get(n)
            if b is not None:
                self.model.body_pos[b] = Tn[:3, 3]
                self.model.body_quat[b] = mj_quat(Tn[:3, :3])

    def carry(self, T_world_tcp: NDArray[np.floating]) -> None:
        """Draw the arm (robots other than the HiroNX) where it holds the hand's TCP at
        ``T_world_tcp (4, 4)``: the picking arm's IK, seeded by the last carried posture (the floating
        hand stays what physics moves; this only draws the arm carrying it). Left as it is when the
        IK has no solution."""
        if not self._arm_bodies:
            return
        q = self.robot.ik("left", np.asarray(T_world_tcp, dtype=np.float64), q_seed=self._q_carry)
        if q is not None:
            self._q_carry = q
            self.pose_arm(self.robot.full_q(left=q))

    def park_hand(self) -> None:
        """Move the hand out of the sensor's view: above and behind the bin (robot side), open; a drawn
        arm goes to its rest posture."""
        self.pose_arm()
        lx = self.cfg.bin.inner_size[0]
        T = np.eye(4)
        T[:3, :3] = R_REST
        T[:3, 3] = (-lx / 2 - 0.8, 0.0, 1.5)
        self.set_hand(T, self.cfg.hand.stroke)

    def tcp_pose(self) -> FloatArray:
        """Current TCP pose ``(4, 4)`` (from the simulated hand; what encoders would report)."""
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[self.ids.tcp_site].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[self.ids.tcp_site]
        return T

    def present(self) -> list[int]:
        """Indices of the parts still in the cell (not removed)."""
        return [int(i) for i in np.flatnonzero(self._present)]

    def remove_part(self, i: int) -> None:
        """Take part ``i`` out of the cell: park it far away with collisions off (no recompile)."""
        import mujoco

        if not 0 <= i < self.count:
            raise SceneError(f"part index {i} out of range 0..{self.count - 1}")
        if not self._present[i]:
            return
        self._present[i] = False
        g = self.ids.part_geoms[i]
        self.model.geom_contype[g] = 0
        self.model.geom_conaffinity[g] = 0
        self.model.body_gravcomp[self.ids.part_body[i]] = 1.0
        self.pin_parked()
        mujoco.mj_forward(self.model, self.data)

    def restore_part(self, i: int) -> None:
        """Undo :meth:`remove_part` for part ``i`` (its pose must be set by the caller)."""
        self._present[i] = True
        g = self.ids.part_geoms[i]
        self.model.geom_contype[g] = self._contype0[g]
        self.model.geom_conaffinity[g] = self._conaff0[g]
        self.model.body_gravcomp[self.ids.part_body[i]] = 0.0

    def pin_parked(self) -> None:
        """Hold every removed part at its parking spot, at rest (after steps that may move it)."""
        for i in np.flatnonzero(~self._present):
            a, d = self.ids.part_qpos[i], self.ids.part_dof[i]
            self.data.qpos[a:a + 3] = PARK_BASE + np.array([0.0, 0.2 * i, 0.0])
            self.data.qpos[a + 3:a + 7] = [1.0, 0.0, 0.0, 0.0]
            self.data.qvel[d:d + 6] = 0.0

    def settle(self, duration: float) -> None:
        """Step physics for ``duration`` seconds with the hand holding its pose."""
        import mujoco

        n = round(duration / self.model.opt.timestep)
        warn0 = np.array(self.data.warning.number)
        with captured_mujoco_warnings() as messages:
            if n > 0:
                mujoco.mj_step(self.model, self.data, nstep=n)
        self.pin_parked()
        mujoco.mj_forward(self.model, self.data)
        if messages or np.any(self.data.warning.number > warn0) or not np.all(np.isfinite(self.data.qpos)):
            detail = "; ".join(messages) or "non-finite state"
            raise SimulationError(f"physics blew up while settling: {detail}")

    # ---------------------------------------------------------------------- evaluation only (truth)
    def truth_poses(self) -> FloatArray:
        """EVALUATION ONLY - never use in the planner. True part poses ``(N, 4, 4)``, world frame.

        Rows of removed parts are their parked poses; use :meth:`present` to select. Read from
        the part *body* frames (= part frames), not from mesh geoms (re-centred by MuJoCo).
        """
        ids = self.ids
        out = np.tile(np.eye(4), (self.count, 1, 1))
        out[:, :3, :3] = self.data.xmat[ids.part_body].reshape(-1, 3, 3)
        out[:, :3, 3] = self.data.xpos[ids.part_body]
        return out

    def truth_bin(self) -> dict[str, object]:
        """EVALUATION ONLY - never use in the planner. The bin: ``T_world_bin (4, 4)`` (frame at the
        centre of its inner floor, = world), ``inner_size (3,)`` m, ``wall_thickness`` m."""
        return {"T_world_bin": np.eye(4), "inner_size": np.array(self.cfg.bin.inner_size, dtype=np.float64),
                "wall_thickness": float(self.cfg.bin.wall_thickness)}

    # ---------------------------------------------------------------------------- Robot face
    @property
    def robot(self) -> RobotModel:
        """The robot's kinematics (:mod:`binpick.robot`, from its description) that place the sensor and
        judge reach."""
        return shared_robot(self.cfg)

    def move_sensor(self, T_world_cam: NDArray[np.floating]) -> NDArray[np.float64] | None:
        """Move the sensing arm so the wrist camera is at ``T_world_cam (4, 4)``.

        With ``sensor.mount = "fixed"`` nothing moves: the pose reached is the fixed camera at
        ``T_world_cam`` (None for any other pose). On a single-arm robot the hand rides on the same
        arm, so it is put where the arm's forward kinematics say (it may show in the image).

        Solves the right arm's IK without collision (the camera may be turned about its optical
        axis when the exact pose is out of reach: same view, image rotated). Returns the camera
        pose the arm reached, computed by forward kinematics from the joints, or None when no
        collision-free solution exists. ``self.q_right`` keeps the joints.
        """
        T = np.asarray(T_world_cam, dtype=np.float64)
        if self.cfg.sensor.mount == "fixed":  # nothing moves: the pose must be one of the cameras
            i = fixed_camera_index(self.cfg, T)
            return None if i is None else fixed_cameras(self.cfg)[i]
        q = self.robot.solve_sensor_pose(T)
        if q is None:
            return None
        self.q_right = q
        self.pose_arm(self.robot.full_q(right=q))
        if self.robot.description.single_arm:  # the hand rides on the camera's arm (UR5e): it is there
            self.set_hand(self.robot.fk("left", q), self.cfg.hand.stroke)
        return self.robot.sensor_pose(q)


def shared_robot(cfg: Config) -> RobotModel:
    """The process's :class:`RobotModel` for ``cfg`` (:func:`binpick.robot.shared_robot_model`)."""
    from binpick.robot import shared_robot_model

    return shared_robot_model(cfg)


def build_cell(cfg: Config, part: Part | Sequence[Part], poses: NDArray[np.floating],
               settle: float = 0.0) -> SimCell:
    """A hand-made scene: the parts (``part``, or one per pose) at ``poses (N, 4, 4)`` (world frame,
    part frames), then ``settle`` seconds of physics (0 = none)."""
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] != (4, 4) or P.shape[0] < 1:
        raise SceneError(f"poses must have shape (N, 4, 4) with N >= 1, got {P.shape}")
    cell = SimCell(cfg, part, P.shape[0])
    cell.set_part_poses(P)
    if settle > 0:
        cell.settle(settle)
    return cell
