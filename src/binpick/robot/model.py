"""The robot of the cell from its description: one model file read by Pinocchio, FK, IK, collision
checks, sensor pose. The description (:mod:`binpick.robot.description`) says which file and which
chains; the HiroNX (default) and the UR5e are built in, a URDF/MJCF of your own works the same way.

Frames (all poses ``(4, 4)`` float64, metres):

* world: centre of the bin's inner floor, z up (see :mod:`binpick.geometry`).
* base: the description's base link (HiroNX: the floor point below the waist; UR5e: ``base_link``),
  at ``T_world_base`` (``bin.pose_in_base`` inverted, or ``robot.base_xyz`` / ``base_yaw``).
* left tool (TCP): midway between the fingertips of the hand on the picking arm ("left"), z =
  approach, y = closing (as :class:`~binpick.types.GraspCommand`); the hand's base is at
  ``robot.T_flange_hand`` in that arm's flange frame.
* right tool (camera): the depth camera's optical frame on the sensing arm ("right"; OpenCV axes:
  z forward, x right, y down), at ``sensor.T_flange_cam`` (or ``robot.sensor_mount_xyz/rpy``) in
  its flange frame. On a single-arm robot both tools ride on the same arm; with
  ``sensor.mount = "fixed"`` there is no sensing arm.

Arm joint vectors ``q_arm`` are ``(6,)`` (or ``(N, 6)``) radians, base to flange; full
configurations ``q_full`` are ``(nq,)`` in the model file's order (HiroNX: 15, chest, head pan,
head tilt, left J0..J5, right J0..J5; UR5e: 6). Joints of no arm are held at the rest posture
(HiroNX's chest at ``cfg.robot.waist_yaw``).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Literal

import coal
import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from binpick.config import Config
from binpick.errors import KinematicsError
from binpick.geometry import invert, make_pose, rotation_from_euler
from binpick.hand import LEFT, LEFT_TIP, RIGHT, RIGHT_TIP, box_corners, hand_boxes
from binpick.robot.chain import Chain
from binpick.robot.description import RobotDescription, describe, hironx_path, world_base

FloatArray = NDArray[np.float64]
Arm = Literal["left", "right"]
ARMS: tuple[Arm, Arm] = ("left", "right")
_AXIS = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}
_TOOL_FRAME = {"left": "left_tcp", "right": "right_camera"}
# approximate nearest seeds (within 1 + eps of the true distance): 3x faster lookups, the same
# convergence (measured: first-seed success 0.866 vs 0.869)
_KD_EPS = 1.0
_ENV = ("bin_floor", "bin_wall_xn", "bin_wall_xp", "bin_wall_yn", "bin_wall_yp", "table")
# the left hand's finger collision boxes and their index in binpick.hand.hand_boxes
_FINGER_BOX_NAMES = {"hand_finger_a": LEFT, "hand_finger_b": RIGHT,
                     "hand_finger_a_tip": LEFT_TIP, "hand_finger_b_tip": RIGHT_TIP}


def model_path() -> Path:
    """Path of the HiroNX description (MJCF) shipped with the package."""
    return hironx_path()


def _as_poses(T: NDArray[np.floating], what: str) -> tuple[FloatArray, bool]:
    """``(N, 4, 4)`` float64 copy of ``T`` and whether the input was a single ``(4, 4)`` pose."""
    A = np.asarray(T, dtype=np.float64)
    single = A.shape == (4, 4)
    if single:
        A = A[None]
    if A.ndim != 3 or A.shape[1:] != (4, 4):
        raise KinematicsError(f"{what} must be (4, 4) or (N, 4, 4), got shape {A.shape}")
    if not np.all(np.isfinite(A)):
        raise KinematicsError(f"{what} contains NaN or inf")
    R = A[:, :3, :3]
    err = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(axis=(1, 2)) if len(A) else np.zeros(0)
    if np.any(err > 1e-5):
        raise KinematicsError(f"{what}: rotation part is not orthonormal (max error {err.max():.2e})")
    return A, single


class RobotModel:
    """Kinematics and collision model of the dual-arm robot in the cell.

    Build it with :meth:`from_config` (about 0.15 s). Everything is deterministic (the IK seed
    table is drawn from a fixed-seed generator). Not thread-safe: the Pinocchio data buffers are
    shared, so give each thread its own model.
    """

    def __init__(self, cfg: Config, path: str | Path | None = None) -> None:
        self.cfg = cfg
        rc = cfg.robot
        desc = describe(cfg)
        if path is not None:
            desc = RobotDescription(desc.name, Path(path), desc.format, desc.base_link, desc.arms, desc.hold,
                                    desc.home, desc.body_from, desc.tool_upto)
        self.description = desc
        self.path = desc.path
        self.arms: tuple[Arm, ...] = tuple(a for a in ARMS if a in desc.arms)
        self._load()
        self.T_world_base = world_base(cfg)
        self.T_base_world = invert(self.T_world_base)
        base_fid = self.model.getFrameId(desc.base_link)
        if base_fid >= len(self.model.frames):
            raise KinematicsError(f"robot model {self.path} has no link or frame {desc.base_link!r} "
                                  "(robot.base_link)")
        if self.model.frames[base_fid].parentJoint != 0:
            raise KinematicsError(f"robot model {self.path}: base link {desc.base_link!r} moves with a "
                                  "joint; the base must be fixed to the model's root")
        # the model file's own root in the world (HiroNX: its base body is the root)
        T_root_base = self.model.frames[base_fid].placement.homogeneous
        self._T_world_root = self.T_world_base @ invert(T_root_base)
        self._T_root_world = invert(self._T_world_root)
        refs = {e.key(): np.array(e.data()) for e in self.model.referenceConfigurations}
        self.q_home: FloatArray = refs.get("home", np.array(pin.neutral(self.model))).copy()
        for name, value in {**desc.home, **desc.hold}.items():
            self.q_home[self.model.joints[self._joint_id(name)].idx_q] = value
        self.q_home.setflags(write=False)
        self.lower = np.array(self.model.lowerPositionLimit)
        self.upper = np.array(self.model.upperPositionLimit)
        self._joint_ids = {a: [self._joint_id(j) for j in desc.arms[a].joints] for a in self.arms}
        self.arm_index = {a: np.array([self.model.joints[j].idx_q for j in self._joint_ids[a]])
                          for a in self.arms}
        self._add_tool_frames()
        self.data = self.model.createData()
        self._add_tool_geometry()
        self._add_environment()
        self._add_collision_pairs()
        self._prepare_hand_prefilter()
        self.geom_data = pin.GeometryData(self.geom_model)
        for req in self.geom_data.collisionRequests:
            req.security_margin = rc.collision_margin
        for i in self._view_pairs:
            self.geom_data.deactivateCollisionPair(i)
        self._chains = {a: self._make_chain(a) for a in self.arms}
        self._reduced = {a: self._make_reduced(a) for a in self.arms}
        self._tables = {a: self._make_table(a, np.random.default_rng(0)) for a in self.arms}
        self._reach = {a: self._make_reach(a) for a in self.arms}

    @classmethod
    def from_config(cls, cfg: Config) -> RobotModel:
        """The robot of ``cfg`` (placement, hand, sensor mount, IK settings)."""
        return cls(cfg)

    # --- construction -----------------------------------------------------------------------------

    def _load(self) -> None:
        """Pinocchio's kinematic and collision models of the description's file (meshes as convex hulls)."""
        p = str(self.path)
        if not self.path.is_file():
            raise KinematicsError(f"robot model file not found: {self.path}")
        try:
            if self.description.format == "urdf":
                self.model = pin.buildModelFromUrdf(p)
                self.geom_model = pin.buildGeomFromUrdf(self.model, p, pin.COLLISION,
                                                        package_dirs=[str(self.path.parent)])
            else:
                self.model = pin.buildModelFromMJCF(p)
                self.geom_model = pin.buildGeomFromMJCF(self.model, p, pin.COLLISION)
        except (RuntimeError, ValueError, OSError) as exc:
            raise KinematicsError(f"cannot read robot model {self.path}: {exc}") from None
        for obj in self.geom_model.geometryObjects:
            geom = obj.geometry
            if isinstance(geom, coal.BVHModelBase):  # a mesh: its convex hull (GJK, fast and conservative)
                geom.buildConvexRepresentation(False)
                obj.geometry = geom.convex

    def _joint_id(self, name: str) -> int:
        jid = int(self.model.getJointId(name))
        if jid >= self.model.njoints:
            raise KinematicsError(f"robot model {self.path} has no joint {name!r} (robot.joints)")
        return jid

    def _check_arm(self, arm: str) -> Arm:
        if arm not in ARMS:
            raise KinematicsError(f"unknown arm {arm!r}: expected 'left' or 'right'")
        if arm not in self.arms:
            raise KinematicsError("no sensing arm: sensor.mount is 'fixed' (the cameras are at "
                                  "sensor.T_base_cam)")
        return arm  # type: ignore[return-value]

    def _flange(self, arm: Arm) -> pin.Frame:
        name = self.description.arms[arm].flange
        fid = self.model.getFrameId(name)
        if fid >= len(self.model.frames):
            raise KinematicsError(f"robot model {self.path} has no link or frame {name!r} (the flange)")
        return self.model.frames[fid]

    def tool_in_flange(self, arm: Arm) -> FloatArray:
        """``(4, 4)`` tool frame (left: TCP, right: camera) in the arm's flange frame."""
        if arm == "left":
            h = self.cfg.hand
            z = self.cfg.robot.hand_mount_length + h.palm_size[2] + h.finger_length
            return self._T_flange_hand @ make_pose(t=np.array([0.0, 0.0, z]))
        if self.cfg.sensor.T_flange_cam is not None:
            return np.array(self.cfg.sensor.T_flange_cam, dtype=np.float64)
        rc = self.cfg.robot
        return make_pose(rotation_from_euler("xyz", list(rc.sensor_mount_rpy)), np.array(rc.sensor_mount_xyz))

    @property
    def T_world_model(self) -> FloatArray:
        """``(4, 4)`` world pose of the model file's own root frame (Pinocchio's universe): the base
        link's pose ``T_world_base`` times the root's pose in the base link."""
        return self._T_world_root.copy()

    @property
    def _T_flange_hand(self) -> FloatArray:
        return np.array(self.cfg.robot.T_flange_hand, dtype=np.float64)

    def _add_tool_frames(self) -> None:
        for arm in self.arms:
            fl = self._flange(arm)
            placement = fl.placement * pin.SE3(self.tool_in_flange(arm))
            frame = pin.Frame(_TOOL_FRAME[arm], fl.parentJoint, placement, pin.FrameType.OP_FRAME)
            self.model.addFrame(frame)
        self._tool_fid = {a: self.model.getFrameId(_TOOL_FRAME[a]) for a in self.arms}

    def _add_box(self, name: str, joint: int, placement: FloatArray,
                 size: tuple[float, ...] | NDArray[np.floating]) -> None:
        if not hasattr(self, "_boxes"):
            self._boxes: dict[str, tuple[FloatArray, FloatArray]] = {}
        self._boxes[name] = (np.array(placement, dtype=np.float64), np.asarray(size, dtype=np.float64))
        obj = pin.GeometryObject(name, joint, pin.SE3(placement), coal.Box(*np.asarray(size, dtype=float)))
        self.geom_model.addGeometryObject(obj)

    def _add_tool_geometry(self) -> None:
        h = self.cfg.hand
        fl = self._flange("left")
        F = fl.placement.homogeneous @ self._T_flange_hand
        L = self.cfg.robot.hand_mount_length
        if L > 0:
            r = self.cfg.robot.hand_mount_radius
            T_mount = F @ make_pose(t=np.array([0, 0, L / 2]))
            self._add_box("hand_mount", fl.parentJoint, T_mount, (2 * r, 2 * r, L))
        F = F @ make_pose(t=np.array([0.0, 0.0, L]))  # the palm's base
        pz = h.palm_size[2]
        self._add_box("hand_palm", fl.parentJoint, F @ make_pose(t=np.array([0, 0, pz / 2])), h.palm_size)
        # fingers at the fully open stroke: the envelope of any preshape, used where the opening is
        # not known (reach maps); a grasp's check moves them to its preshape opening
        # (_set_opening: the same boxes at that opening). The boxes are those of the planner's hand
        # model (binpick.hand: body + chamfered tip per finger), given in the TCP frame,
        # which is the palm base moved pz + L along z.
        c, half = hand_boxes(h, h.stroke)
        T_tcp = F @ make_pose(t=np.array([0.0, 0.0, pz + h.finger_length]))
        for name, b in _FINGER_BOX_NAMES.items():
            size = 2 * half[0, b]
            if min(size) <= 0:  # a square finger's flat tip slice lies inside its body box
                continue
            self._add_box(name, fl.parentJoint, T_tcp @ make_pose(t=c[0, b]), size)
        self._T_joint_tcp = T_tcp  # the TCP in the flange joint's frame, where the fingers hang
        if "right" not in self.arms:
            return
        fr = self._flange("right")
        bx, by, bz = self.cfg.robot.sensor_box
        T_cam = fr.placement.homogeneous @ self.tool_in_flange("right")
        self._add_box("camera", fr.parentJoint, T_cam @ make_pose(t=np.array([0, 0, -bz / 2])), (bx, by, bz))
        d = self.cfg.robot.view_clearance
        if d > 0:  # the camera's field of view up to d: a pyramid from the optical centre
            sc = self.cfg.sensor
            hx, hy = d * np.tan(np.radians(sc.fov_x_deg / 2)), d * np.tan(np.radians(sc.fov_y_deg / 2))
            pts = coal.StdVec_Vec3s()
            for p in ([0.0, 0.0, 0.005], [hx, hy, d], [-hx, hy, d], [hx, -hy, d], [-hx, -hy, d]):
                pts.append(np.array(p))
            view = pin.GeometryObject("camera_view", fr.parentJoint, pin.SE3(T_cam),
                                      coal.Convex.convexHull(pts, False, None))
            self.geom_model.addGeometryObject(view)

    def _add_environment(self) -> None:
        b = self.cfg.bin
        lx, ly, d = b.inner_size
        w = b.wall_thickness
        h = d + w
        zc = (d - w) / 2
        boxes = {
            "bin_floor": ((0, 0, -w / 2), (lx + 2 * w, ly + 2 * w, w)),
            "bin_wall_xn": ((-(lx + w) / 2, 0, zc), (w, ly + 2 * w, h)),
            "bin_wall_xp": (((lx + w) / 2, 0, zc), (w, ly + 2 * w, h)),
            "bin_wall_yn": ((0, -(ly + w) / 2, zc), (lx, w, h)),
            "bin_wall_yp": ((0, (ly + w) / 2, zc), (lx, w, h)),
        }
        for name, (c, size) in boxes.items():
            self._add_box(name, 0, self._T_root_world @ make_pose(t=np.array(c, dtype=float)), size)
        # the table the bin stands on: everything below the bin's outer bottom (z <= -w in the world)
        T_table = self._T_root_world @ make_pose(t=np.array([0, 0, -w]))
        table = pin.GeometryObject("table", 0, pin.SE3(T_table),
                                   coal.Halfspace(np.array([0.0, 0.0, 1.0]), 0.0))
        self.geom_model.addGeometryObject(table)

    def _add_collision_pairs(self) -> None:
        """The pairs the collision check tests, from the description's chains.

        Each model geom belongs to the arm joint it hangs on (index k along that arm) or, on no arm
        joint, to the robot's body. For each arm: its links with ``k >= 1`` and its tools (hand;
        camera) against the bin and the table; its links with ``k >= body_from`` and its tools
        against the body; its tools against its own links with ``k <= tool_upto``; and everything
        of one arm against everything of another (HiroNX: body_from = tool_upto = 1, the shoulder
        and upper arm).
        """
        gm = self.geom_model
        names = [o.name for o in gm.geometryObjects]
        gid = {n: i for i, n in enumerate(names)}
        fingers = [n for n in _FINGER_BOX_NAMES if n in gid]
        hand = ["hand_palm", *fingers]
        if "hand_mount" in gid:
            hand.insert(0, "hand_mount")
        tool_names = {*hand, "camera", "camera_view", *_ENV}
        on_joint = {j: (a, k) for a in self.arms for k, j in enumerate(self._joint_ids[a])}
        arms = {self.description.arms[a].joints: a for a in self.arms}  # distinct arms: one role each
        links: dict[Arm, list[tuple[str, int]]] = {a: [] for a in arms.values()}
        body: list[str] = []
        for o in gm.geometryObjects:
            if o.name in tool_names:
                continue
            a, k = on_joint.get(int(o.parentJoint), (None, -1))
            if a is not None:
                links[arms[self.description.arms[a].joints]].append((o.name, k))
            else:
                body.append(o.name)
        tools: dict[Arm, list[str]] = {a: [] for a in links}
        for role, names_ in (("left", hand), ("right", ["camera"])):
            if role in self.arms:
                tools[arms[self.description.arms[role].joints]] += names_
        d = self.description
        pairs: set[tuple[str, str]] = set()
        for a in links:
            moving = [n for n, k in links[a] if k >= 1] + tools[a]
            pairs |= {(m, e) for m in moving for e in _ENV}  # arm vs bin and table
            near_body = [n for n, k in links[a] if k >= d.body_from] + tools[a]
            pairs |= {(m, b) for m in near_body for b in body}  # arm vs the robot's body and base
            pairs |= {(t, n) for t in tools[a] for n, k in links[a] if k <= d.tool_upto}  # tool vs own arm
        groups = [[n for n, _ in links[a]] + tools[a] for a in links]
        for i, gi in enumerate(groups):
            for gj in groups[i + 1:]:
                pairs |= {(x, y) for x in gi for y in gj}  # arm vs arm
        if "camera_view" in gid:  # the sensing arm's own links and tools in the camera's view
            sensing = arms[self.description.arms["right"].joints]
            pairs |= {("camera_view", n) for n in [n for n, _ in links[sensing]] + tools[sensing]
                      if n != "camera"}
        for x, y in sorted(pairs):
            gm.addCollisionPair(pin.CollisionPair(gid[x], gid[y]))
        self._pair_names = [(names[p.first], names[p.second]) for p in gm.collisionPairs]
        # checked only for sensor poses (arm_in_collision of the sensing arm)
        self._view_pairs = [i for i, pn in enumerate(self._pair_names) if "camera_view" in pn]

    def _prepare_hand_prefilter(self) -> None:
        """Corners of the hand's boxes in the TCP frame, and the bin's boxes in the world."""
        fl = self._flange("left").placement.homogeneous
        T_j5_tcp = fl @ self.tool_in_flange("left")
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
        corners = []
        for name in ("hand_mount", "hand_palm"):
            if name in self._boxes:
                P, size = self._boxes[name]
                local = signs * size / 2
                corners.append((invert(T_j5_tcp) @ P @ np.c_[local, np.ones(8)].T).T[:, :3])
        self._fixed_corners = np.concatenate(corners)  # (m, 3) TCP frame: mount and palm
        # the finger boxes the model has (a square finger has no tip box), by hand_boxes index
        self._finger_gids = {o.name: i for i, o in enumerate(self.geom_model.geometryObjects)
                             if o.name in _FINGER_BOX_NAMES}
        self._finger_boxes = [_FINGER_BOX_NAMES[n] for n in self._finger_gids]
        self._opening = float(self.cfg.hand.stroke)
        self._finger_placements: dict[float, list[tuple[int, pin.SE3]]] = {}
        lo, hi = [], []
        for name in _ENV[:-1]:
            P, size = self._boxes[name]
            c = (self._T_world_root @ P)[:3, 3]
            lo.append(c - size / 2)
            hi.append(c + size / 2)
        m = self.cfg.robot.collision_margin
        self._env_lo, self._env_hi = np.array(lo) - m, np.array(hi) + m
        self._table_z = -self.cfg.bin.wall_thickness + m

    def hand_hits_bin(self, T_world_tcp: NDArray[np.floating],
                      opening: ArrayLike | None = None) -> NDArray[np.bool_]:
        """``(N,)`` True where the left hand at TCP poses ``(N, 4, 4)`` surely hits the bin or table.

        Needs no IK: a corner of a hand box inside a (margin-grown) bin box or below the table
        is a collision. False does not mean free (edges can cross a wall between corners);
        :meth:`in_collision` decides those. Used to skip IK for hopeless grasps. opening: the
        fingers' opening, m (scalar or ``(N,)``; None: the full stroke).
        """
        T, _ = _as_poses(T_world_tcp, "T_world_tcp")
        th = np.full(len(T), self.cfg.hand.stroke) if opening is None else self._openings(opening, len(T))
        c, half = hand_boxes(self.cfg.hand, th)
        fingers = box_corners(c[:, self._finger_boxes], half[:, self._finger_boxes]).reshape(len(T), -1, 3)
        C = np.concatenate([np.broadcast_to(self._fixed_corners, (len(T), *self._fixed_corners.shape)),
                            fingers], axis=1)
        P = np.einsum("nij,nmj->nmi", T[:, :3, :3], C) + T[:, None, :3, 3]
        hit = (P[:, :, 2] < self._table_z).any(axis=1)
        inside = np.all((P[:, :, None, :] > self._env_lo) & (P[:, :, None, :] < self._env_hi), axis=-1)
        return hit | inside.any(axis=(1, 2))

    def _make_chain(self, arm: Arm) -> Chain:
        jids = self._joint_ids[arm]
        q = self.q_home.copy()
        pin.forwardKinematics(self.model, self.data, q)
        parent = self.model.parents[jids[0]]
        T_root = self._T_world_root @ self.data.oMi[parent].homogeneous
        M = np.stack([self.model.jointPlacements[j].homogeneous for j in jids])
        try:
            axes = tuple(_AXIS[self.model.joints[j].shortname()] for j in jids)
        except KeyError as exc:
            raise KinematicsError(f"arm joints of {self.path} must be revolute about x, y or z: {exc}") \
                from None
        frame = self.model.frames[self._tool_fid[arm]]
        if frame.parentJoint != jids[-1]:
            raise KinematicsError(f"{arm} flange site must be on the last arm joint's body")
        idx = self.arm_index[arm]
        return Chain(T_root, M, axes, frame.placement.homogeneous, self.lower[idx], self.upper[idx])

    def _make_reduced(self, arm: Arm) -> tuple[pin.Model, pin.Data, int]:
        keep = set(self._joint_ids[arm])
        lock = [j for j in range(1, self.model.njoints) if j not in keep]
        red = pin.buildReducedModel(self.model, lock, self.q_home)
        return red, red.createData(), red.getFrameId(_TOOL_FRAME[arm])

    def _make_table(self, arm: Arm, rng: np.random.Generator) -> tuple[FloatArray, cKDTree]:
        # a joint turning more than a full turn (the UR5e's +-2 pi) repeats its poses every 2 pi:
        # seeds from one turn cover them all (a seed only starts the solve; the limits still hold)
        ch = self._chains[arm]
        n = self.cfg.robot.ik_table_size
        wide = ch.upper - ch.lower > 2 * np.pi
        lo = np.where(wide, np.maximum(ch.lower, -np.pi), ch.lower)
        hi = np.where(wide, np.minimum(ch.upper, np.pi), ch.upper)
        q = rng.uniform(lo, hi, size=(n, ch.dof))
        return q, cKDTree(_pose_features(ch.fk(q)))

    # --- configurations ---------------------------------------------------------------------------

    @property
    def nq(self) -> int:
        """Length of a full configuration (15)."""
        return int(self.model.nq)

    def full_q(self, left: NDArray[np.floating] | None = None,
               right: NDArray[np.floating] | None = None) -> FloatArray:
        """Full configuration ``(nq,)``: the home posture with the given arm joints ``(6,)`` replaced
        (on a single-arm robot both name the same joints: give one)."""
        q = self.q_home.copy()
        for arm, qa in zip(ARMS, (left, right), strict=True):
            if qa is not None:
                self._check_arm(arm)
                q[self.arm_index[arm]] = self._check_q_arm(qa)[0]
        return q

    def arm_limits(self, arm: str) -> tuple[FloatArray, FloatArray]:
        """Lower and upper joint limits ``(6,)`` of an arm, rad."""
        a = self._check_arm(arm)
        return self._chains[a].lower.copy(), self._chains[a].upper.copy()

    def within_limits(self, arm: str, q: NDArray[np.floating]) -> NDArray[np.bool_]:
        """``(N,)`` True where the arm configurations ``q (N, 6)`` respect the joint limits."""
        lo, hi = self.arm_limits(arm)
        qq = self._check_q_arm(q)
        return np.all((qq >= lo - 1e-12) & (qq <= hi + 1e-12), axis=1)

    def _check_q_arm(self, q: NDArray[np.floating]) -> FloatArray:
        qq = np.atleast_2d(np.asarray(q, dtype=np.float64))
        if qq.ndim != 2 or qq.shape[1] != 6:
            raise KinematicsError(f"arm configuration must be (6,) or (N, 6), got shape {np.shape(q)}")
        if not np.all(np.isfinite(qq)):
            raise KinematicsError("arm configuration contains NaN or inf")
        return qq

    # --- forward kinematics -----------------------------------------------------------------------

    def chain(self, arm: str) -> Chain:
        """The vectorised chain of an arm (world frame, tool frame included, chest at ``waist_yaw``)."""
        return self._chains[self._check_arm(arm)]

    def fk(self, arm: str, q: NDArray[np.floating]) -> FloatArray:
        """Tool pose in the world: ``(4, 4)`` for ``q (6,)``, ``(N, 4, 4)`` for ``q (N, 6)``.

        Left arm: the TCP; right arm: the camera's optical frame.
        """
        a = self._check_arm(arm)
        qq = self._check_q_arm(q)
        T = self._chains[a].fk(qq)
        return T[0] if np.ndim(q) == 1 else T

    def fk_pinocchio(self, arm: str, q_full: NDArray[np.floating]) -> FloatArray:
        """Tool pose ``(4, 4)`` in the world from a full configuration ``(15,)``, computed by Pinocchio."""
        a = self._check_arm(arm)
        q = self._check_q_full(q_full)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self._T_world_root @ self.data.oMf[self._tool_fid[a]].homogeneous

    def frame_pose(self, name: str, q_full: NDArray[np.floating]) -> FloatArray:
        """World pose ``(4, 4)`` of any frame of the model (joint, body or site name)."""
        fid = self.model.getFrameId(name)
        if fid >= len(self.model.frames):
            raise KinematicsError(f"robot model has no frame {name!r}")
        pin.framesForwardKinematics(self.model, self.data, self._check_q_full(q_full))
        return self._T_world_root @ self.data.oMf[fid].homogeneous

    def _check_q_full(self, q_full: NDArray[np.floating]) -> FloatArray:
        q = np.asarray(q_full, dtype=np.float64)
        if q.shape != (self.nq,):
            raise KinematicsError(f"full configuration must have shape ({self.nq},), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise KinematicsError("full configuration contains NaN or inf")
        return q

    # --- inverse kinematics -----------------------------------------------------------------------

    def reach_bounds(self, arm: str) -> tuple[FloatArray, float, float]:
        """Shoulder centre ``(3,)`` in the world and the min/max distance (m) from it to the wrist (J5)."""
        c, rmin, rmax = self._reach[self._check_arm(arm)]
        return c.copy(), rmin, rmax

    def _make_reach(self, arm: Arm) -> tuple[FloatArray, float, float]:
        # J0 and J1 turn about axes through the shoulder centre, so the shoulder-wrist distance
        # depends on J2..J4 only: bound it on a grid of those (1 cm slack for the grid spacing)
        # (at least 1 cm, or the largest change between grid neighbours); a chain whose J1 axis
        # misses J0's origin gets no prefilter
        ch = self._chains[arm]
        shoulder = (ch.T_root @ ch.M[0])[:3, 3]
        T1 = ch.T_root @ ch.M[0] @ ch.M[1]
        axis1 = T1[:3, ch.axes[1]]
        off = shoulder - T1[:3, 3]
        if np.linalg.norm(off - axis1 * (off @ axis1)) > 1e-6:
            return shoulder, 0.0, np.inf
        g = [np.linspace(ch.lower[i], ch.upper[i], 31) for i in (2, 3, 4)]
        grid = np.stack(np.meshgrid(*g, indexing="ij"), axis=-1).reshape(-1, 3)
        q = np.zeros((len(grid), 6))
        q[:, 2:5] = grid
        d = np.linalg.norm(self._wrist_points(arm, ch.fk(q)) - shoulder, axis=1)
        dd = d.reshape(31, 31, 31)
        slack = max(0.01, *(float(np.abs(np.diff(dd, axis=k)).max()) for k in range(3)))
        return shoulder, float(d.min()) - slack, float(d.max()) + slack

    def _wrist_points(self, arm: Arm, T: FloatArray) -> FloatArray:
        """``(N, 3)`` world position of the last joint (J5) for tool poses ``T (N, 4, 4)``."""
        Tt = self._chains[arm].T_tool
        return T[:, :3, :3] @ (-Tt[:3, :3].T @ Tt[:3, 3]) + T[:, :3, 3]

    def reachable_prefilter(self, arm: str, T_targets: NDArray[np.floating]) -> NDArray[np.bool_]:
        """``(N,)`` False for tool targets ``(N, 4, 4)`` whose wrist lies outside the reach shell."""
        a = self._check_arm(arm)
        T, _ = _as_poses(T_targets, "T_targets")
        c, rmin, rmax = self._reach[a]
        d = np.linalg.norm(self._wrist_points(a, T) - c, axis=1)
        return (d >= rmin) & (d <= rmax)

    def ik_batch(self, arm: str, T_targets: NDArray[np.floating],
                 q_seed: NDArray[np.floating] | None = None) -> tuple[FloatArray, NDArray[np.bool_]]:
        """IK of many tool targets at once (vectorised damped least squares).

        T_targets: ``(N, 4, 4)`` tool poses in the world. q_seed: optional ``(6,)`` or ``(N, 6)``
        first seed, tried before the ``cfg.robot.ik_seeds`` nearest precomputed solutions.
        Returns ``q (N, 6)`` rad (within the joint limits; rows where ``ok`` is False are
        meaningless) and ``ok (N,)``: converged to the position/orientation tolerances.
        Collisions are not checked here (see :meth:`in_collision`, :meth:`grasp_feasible`).
        """
        a = self._check_arm(arm)
        T, _ = _as_poses(T_targets, "T_targets")
        n = len(T)
        q_out = np.zeros((n, 6))
        ok = np.zeros(n, dtype=bool)
        cand = np.flatnonzero(self.reachable_prefilter(a, T))
        if cand.size == 0:
            return q_out, ok
        rc = self.cfg.robot
        ch = self._chains[a]
        table_q, tree = self._tables[a]
        k = rc.ik_seeds
        feats = _pose_features(T[cand])
        _, nn1 = tree.query(feats, k=1, eps=_KD_EPS)
        first = [table_q[nn1]]
        if q_seed is not None:
            qs = self._check_q_arm(q_seed)
            if len(qs) not in (1, n):
                raise KinematicsError(f"q_seed must be (6,) or ({n}, 6), got shape {np.shape(q_seed)}")
            first.insert(0, np.broadcast_to(qs, (n, 6))[cand])
        # round 1: the nearest precomputed solution (and q_seed) for every target; round 2: the
        # next k-1 nearest for the failures, stacked into one solve
        todo = np.arange(len(cand))
        for rnd in range(2):
            if todo.size == 0 or (rnd == 1 and k < 2):
                break
            if rnd == 0:
                group = [g[todo] for g in first]
            else:
                _, nn = tree.query(feats[todo], k=k, eps=_KD_EPS)
                group = [table_q[nn[:, i]] for i in range(1, k)]
            m = len(group)
            tgt = np.tile(T[cand[todo]], (m, 1, 1))
            q, conv = ch.solve(tgt, np.concatenate(group), tol_pos=rc.ik_tolerance,
                               tol_rot=rc.ik_rot_tolerance, max_iters=rc.ik_max_iters,
                               damping=rc.ik_damping, give_up=rc.ik_give_up)
            conv = conv.reshape(m, len(todo))
            q = q.reshape(m, len(todo), 6)
            any_conv = conv.any(axis=0)
            best = np.argmax(conv, axis=0)
            hit = np.flatnonzero(any_conv)
            q_out[cand[todo[hit]]] = q[best[hit], hit]
            ok[cand[todo[hit]]] = True
            todo = todo[~any_conv]
        return q_out, ok

    def ik(self, arm: str, T_target: NDArray[np.floating],
           q_seed: NDArray[np.floating] | None = None) -> FloatArray | None:
        """IK of one tool target ``(4, 4)`` (world) with Pinocchio, one seed after another.

        Tries ``q_seed`` (if given) then the ``cfg.robot.ik_seeds`` nearest precomputed solutions.
        Returns ``q (6,)`` rad within the joint limits, or None (unreachable, or not converged).
        """
        a = self._check_arm(arm)
        T, single = _as_poses(T_target, "T_target")
        if not single:
            raise KinematicsError("ik takes one (4, 4) target; use ik_batch for (N, 4, 4)")
        if not self.reachable_prefilter(a, T)[0]:
            return None
        table_q, tree = self._tables[a]
        _, nn = tree.query(_pose_features(T), k=self.cfg.robot.ik_seeds, eps=_KD_EPS)
        seeds = list(table_q[np.atleast_1d(nn[0])])
        if q_seed is not None:
            seeds.insert(0, self._check_q_arm(q_seed)[0])
        for s in seeds:
            q = self._pin_dls(a, T[0], s)
            if q is not None:
                return q
        return None

    def _pin_dls(self, arm: Arm, T_world_tool: FloatArray, q0: FloatArray) -> FloatArray | None:
        rc = self.cfg.robot
        red, data, fid = self._reduced[arm]
        T = self._T_root_world @ T_world_tool
        Rt, pt = T[:3, :3], T[:3, 3]
        lo, hi = red.lowerPositionLimit, red.upperPositionLimit
        q = np.clip(np.array(q0, dtype=np.float64), lo, hi)
        tp2, tr2 = rc.ik_tolerance ** 2, rc.ik_rot_tolerance ** 2
        eye = np.eye(6) * rc.ik_damping
        give_up = rc.ik_give_up
        for it in range(rc.ik_max_iters + 1):
            J = pin.computeFrameJacobian(red, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
            M = data.oMf[fid]
            e = np.concatenate([pt - M.translation, pin.log3(Rt @ M.rotation.T)])
            ep2, ew2 = e[:3] @ e[:3], e[3:] @ e[3:]
            if ep2 < tp2 and ew2 < tr2:
                return q
            if it >= give_up[0] and (ep2 >= give_up[1] ** 2 or ew2 >= give_up[2] ** 2):
                return None  # the same give-up rule as the batch solver
            dq = J.T @ np.linalg.solve(J @ J.T + eye, e)
            big = np.abs(dq).max()
            q = np.clip(q + dq * min(1.0, 0.5 / max(big, 1e-12)), lo, hi)
        return None

    # --- collision --------------------------------------------------------------------------------

    @property
    def collision_pairs(self) -> list[tuple[str, str]]:
        """Names of the geometry pairs the collision check tests."""
        return list(self._pair_names)

    def in_collision(self, q_full: NDArray[np.floating]) -> bool:
        """True when the full configuration ``(15,)`` collides with itself, the bin or the table.

        Shapes are the model file's boxes and capsules plus the hand (fingers fully open) and the
        camera body, grown by ``cfg.robot.collision_margin``.
        """
        q = self._check_q_full(q_full)
        return bool(pin.computeCollisions(self.model, self.data, self.geom_model, self.geom_data, q, True))

    def collisions(self, q_full: NDArray[np.floating]) -> list[tuple[str, str]]:
        """Every colliding geometry pair (names) of the full configuration ``(15,)``."""
        q = self._check_q_full(q_full)
        pin.computeCollisions(self.model, self.data, self.geom_model, self.geom_data, q, False)
        return [self._pair_names[i] for i, r in enumerate(self.geom_data.collisionResults) if r.isCollision()]

    def arm_in_collision(self, arm: str, q: NDArray[np.floating],
                         q_other: NDArray[np.floating] | None = None,
                         opening: ArrayLike | None = None) -> NDArray[np.bool_]:
        """``(N,)`` collision flags of arm configurations ``q (N, 6)``, the rest of the robot at home
        (or the other arm at ``q_other (6,)``)."""
        a = self._check_arm(arm)
        qq = self._check_q_arm(q)
        base = self.q_home.copy()
        other: Arm = "right" if a == "left" else "left"
        if q_other is not None and other in self.arms and not self.description.single_arm:
            base[self.arm_index[other]] = self._check_q_arm(q_other)[0]
        idx = self.arm_index[a]
        out = np.zeros(len(qq), dtype=bool)
        th = None if opening is None or a != "left" else self._openings(opening, len(qq))
        view = self._view_pairs if a == "right" else []  # a sensor pose: its view must be clear too
        for k in view:
            self.geom_data.activateCollisionPair(k)
        try:
            for i, row in enumerate(qq):
                base[idx] = row
                if th is not None:
                    self._set_opening(float(th[i]))
                out[i] = pin.computeCollisions(self.model, self.data, self.geom_model, self.geom_data, base,
                                               True)
        finally:
            self._set_opening(self.cfg.hand.stroke)
            for k in view:
                self.geom_data.deactivateCollisionPair(k)
        return out

    def _openings(self, opening: ArrayLike, n: int) -> FloatArray:
        """``(n,)`` finger openings (m) from a scalar or ``(n,)``, each in ``(0, stroke]``."""
        th = np.broadcast_to(np.asarray(opening, dtype=np.float64), (n,)) if np.ndim(opening) == 0 \
            else np.asarray(opening, dtype=np.float64).reshape(-1)
        if th.shape != (n,) or not np.all(np.isfinite(th)) or np.any(th <= 0):
            raise KinematicsError(f"opening must be {n} positive finite values in metres (got {th!r})")
        return np.minimum(th, self.cfg.hand.stroke)

    def _set_opening(self, opening: float) -> None:
        """Move the finger collision boxes to ``opening`` (m) between the inner finger faces."""
        if opening == self._opening:
            return
        placements = self._finger_placements.get(opening)
        if placements is None:  # the boxes' placements of each opening met, computed once
            c, _half = hand_boxes(self.cfg.hand, opening)
            placements = [(gid, pin.SE3(self._T_joint_tcp @ make_pose(t=c[0, _FINGER_BOX_NAMES[name]])))
                          for name, gid in self._finger_gids.items()]
            self._finger_placements[opening] = placements
        for gid, placement in placements:
            self.geom_model.geometryObjects[gid].placement = placement
        self._opening = opening

    # --- tasks ------------------------------------------------------------------------------------

    def ik_batch_all(self, arm: str, T_targets: NDArray[np.floating]) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Every seed's IK solution: ``q (k, N, 6)`` and ``converged (k, N)``, ``k = cfg.robot.ik_seeds``.

        Different seeds may land on different IK branches (elbow, wrist); collision-aware callers
        pick the first branch that is free (see :meth:`grasp_feasible`).
        """
        a = self._check_arm(arm)
        T, _ = _as_poses(T_targets, "T_targets")
        n, k = len(T), self.cfg.robot.ik_seeds
        q_out = np.zeros((k, n, 6))
        conv_out = np.zeros((k, n), dtype=bool)
        cand = np.flatnonzero(self.reachable_prefilter(a, T))
        if cand.size == 0:
            return q_out, conv_out
        rc = self.cfg.robot
        table_q, tree = self._tables[a]
        _, nn = tree.query(_pose_features(T[cand]), k=k, eps=_KD_EPS)
        nn = nn.reshape(len(cand), k).T
        q, conv = self._chains[a].solve(np.tile(T[cand], (k, 1, 1)), table_q[nn.ravel()],
                                        tol_pos=rc.ik_tolerance, tol_rot=rc.ik_rot_tolerance,
                                        max_iters=rc.ik_max_iters, damping=rc.ik_damping,
                                        give_up=rc.ik_give_up)
        q_out[:, cand] = q.reshape(k, len(cand), 6)
        conv_out[:, cand] = conv.reshape(k, len(cand))
        return q_out, conv_out

    def feasible_ik(self, arm: str, T_targets: NDArray[np.floating],
                    q_other: NDArray[np.floating] | None = None,
                    opening: ArrayLike | None = None,
                    q_seed: NDArray[np.floating] | None = None) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Collision-free IK of many targets: ``q (N, 6)`` and ``ok (N,)``.

        The fast batch solution is checked first; when it collides, the other seeds' branches
        are tried in turn. The rest of the robot is at home (the other arm at ``q_other``).
        opening: the left hand's finger opening at each target, m (scalar or ``(N,)``; None: the
        full stroke). q_seed: ``(6,)`` or ``(N, 6)`` first seed (:meth:`ik_batch`).
        """
        a = self._check_arm(arm)
        T, _ = _as_poses(T_targets, "T_targets")
        q, ok = self.ik_batch(a, T, q_seed)
        free = np.zeros(len(T), dtype=bool)
        idx = np.flatnonzero(ok)
        th = None if opening is None else self._openings(opening, len(T))
        if idx.size:
            free[idx] = ~self.arm_in_collision(a, q[idx], q_other, None if th is None else th[idx])
        retry = np.flatnonzero(ok & ~free)
        if retry.size:
            qa, ca = self.ik_batch_all(a, T[retry])
            for s in range(len(qa)):
                rows = np.flatnonzero(ca[s] & ~free[retry])
                if rows.size == 0:
                    continue
                good = ~self.arm_in_collision(a, qa[s, rows], q_other,
                                              None if th is None else th[retry[rows]])
                q[retry[rows[good]]] = qa[s, rows[good]]
                free[retry[rows[good]]] = True
        q[~free] = 0.0
        return q, free

    def grasp_feasible(self, T_world_tcp: NDArray[np.floating], *, symmetric: bool = True,
                       approach_distance: float | None = None,
                       opening: ArrayLike | None = None) -> NDArray[np.bool_]:
        """``(N,)`` True where the left hand's TCP pose ``(N, 4, 4)`` is IK-solvable and collision-free.

        symmetric: a parallel two-finger hand turned 180 deg about its approach axis makes the same
        grasp, so a pose that fails is retried turned. approach_distance: if given (m), the approach
        pose (TCP moved back by this along its -z, see :class:`~binpick.types.GraspCommand`) must
        be feasible too. opening: the preshape opening the hand approaches with, m (scalar or
        ``(N,)``, capped at the stroke); None checks the fingers fully open, the envelope of any
        preshape. The right arm is at home. See :meth:`grasp_solutions` for the joints.
        """
        return self.grasp_solutions(T_world_tcp, symmetric=symmetric, approach_distance=approach_distance,
                                    opening=opening)[0]

    def grasp_solutions(self, T_world_tcp: NDArray[np.floating], *, symmetric: bool = True,
                        approach_distance: float | None = None,
                        opening: ArrayLike | None = None) -> tuple[NDArray[np.bool_], FloatArray]:
        """:meth:`grasp_feasible` and the left-arm joints ``(N, 6)`` at the grasp pose (zeros where
        infeasible; where the 180-deg turned pose was used, ``q`` reaches the turned pose)."""
        T, _ = _as_poses(T_world_tcp, "T_world_tcp")
        th = None if opening is None else self._openings(opening, len(T))
        q, ok = self._grasp_ok(T, approach_distance, th)
        if symmetric and not ok.all():
            rest = np.flatnonzero(~ok)
            flip = T[rest] @ make_pose(rotation_from_euler("z", [np.pi]))
            q2, ok2 = self._grasp_ok(flip, approach_distance, None if th is None else th[rest])
            q[rest[ok2]] = q2[ok2]
            ok[rest[ok2]] = True
        return ok, q

    def _grasp_ok(self, T: FloatArray, approach_distance: float | None,
                  opening: FloatArray | None) -> tuple[FloatArray, NDArray[np.bool_]]:
        q = np.zeros((len(T), 6))
        ok = np.zeros(len(T), dtype=bool)
        go = np.flatnonzero(~self.hand_hits_bin(T, opening))
        if go.size:
            q[go], ok[go] = self.feasible_ik("left", T[go], opening=None if opening is None else opening[go])
        if approach_distance is not None and ok.any():
            idx = np.flatnonzero(ok)
            Ta = T[idx].copy()
            Ta[:, :3, 3] -= approach_distance * Ta[:, :3, 2]
            _, ok_a = self.feasible_ik("left", Ta, opening=None if opening is None else opening[idx])
            ok[idx[~ok_a]] = False
            q[idx[~ok_a]] = 0.0
        return q, ok

    def sensor_pose(self, q_right: NDArray[np.floating]) -> FloatArray:
        """Camera pose ``T_world_cam (4, 4)`` (OpenCV axes) for right-arm joints ``q_right (6,)``."""
        return self.fk("right", np.asarray(q_right, dtype=np.float64).reshape(6))

    def solve_sensor_pose(self, T_world_cam: NDArray[np.floating], *, free_roll: bool = True,
                          q_left: NDArray[np.floating] | None = None) -> FloatArray | None:
        """Right-arm joints ``(6,)`` placing the camera at ``T_world_cam (4, 4)`` without collision.

        free_roll: if the exact pose is infeasible, try the camera turned about its optical axis
        (``cfg.robot.sensor_roll_steps`` angles, smallest turn first) — the view is the same, the
        image rotated; use :meth:`sensor_pose` for the pose reached. The left arm is at home
        (or ``q_left``). Returns None when no roll works.
        """
        T, single = _as_poses(T_world_cam, "T_world_cam")
        if not single:
            raise KinematicsError("solve_sensor_pose takes one (4, 4) camera pose")
        steps = self.cfg.robot.sensor_roll_steps if free_roll else 1
        angles = np.arange(steps) * (2 * np.pi / steps)
        angles = np.where(angles > np.pi, angles - 2 * np.pi, angles)
        angles = angles[np.argsort(np.abs(angles), kind="stable")]
        targets = np.stack([T[0] @ make_pose(rotation_from_euler("z", [a])) for a in angles])
        q, ok = self.feasible_ik("right", targets, q_other=q_left)
        hit = np.flatnonzero(ok)
        return q[hit[0]] if hit.size else None


def _pose_features(T: FloatArray, weight: float = 0.15) -> FloatArray:
    """``(N, 9)`` features for nearest-pose lookup: position (m) and weighted z and y axes."""
    return np.concatenate([T[:, :3, 3], weight * T[:, :3, 2], weight * T[:, :3, 1]], axis=1)


@functools.lru_cache(maxsize=4)
def _shared(cfg_json: str) -> RobotModel:
    from binpick.config import config_from_dict

    return RobotModel.from_config(config_from_dict(json.loads(cfg_json)))


def shared_robot_model(cfg: Config) -> RobotModel:
    """One :class:`RobotModel` per process and config (building one takes ~0.15 s; the run seed
    does not matter). Not thread-safe: use processes, not threads, for parallel work."""
    return _shared(cfg.model_copy(update={"seed": 0}).model_dump_json())
