"""Every parameter of binpick, validated, with the paper's defaults.

Values that come from Harada et al. say "(paper)"; values the paper leaves open say "(ours)".
Load a TOML file with :func:`load_config`; ``binpick config show`` prints the effective config.
Unknown keys and bad values raise :class:`~binpick.errors.ConfigError` naming the field.

Each stage owns one section (a frozen pydantic model); the root :class:`Config` nests them.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from binpick.errors import ConfigError
from binpick.geometry import rigid_pose

Vec3 = tuple[float, float, float]
Row4 = tuple[float, float, float, float]
Mat4 = tuple[Row4, Row4, Row4, Row4]
"""A rigid transform: given as a 4x4 matrix or 7 numbers ``x, y, z, qx, qy, qz, qw`` (m, quaternion
xyzw), kept as the 4x4 (:func:`binpick.geometry.rigid_pose` checks it is rigid)."""
IDENTITY: Mat4 = ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))


def _mat4(value: Any, what: str) -> Mat4:
    """``value`` (4x4 or xyz + quaternion xyzw) as a rigid :data:`Mat4`; ValueError naming ``what``."""
    A = rigid_pose(value, what)
    return tuple(tuple(float(x) for x in row) for row in A)  # type: ignore[return-value]


MAX_GRID_CELLS = 2**24  # (ours) the occupancy grid's cells at most (16 MiB of states; the default 0.01 m
# over the default bin is 4,320 cells, 1 mm is 4.3 million): a smaller grid_cell is refused, not allocated


class _Section(BaseModel):
    # every number finite: an inf or nan (TOML and JSON both spell them) would reach the planner
    # as a score of nan, or an unbounded loop
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


BIN_PRESETS: dict[str, Vec3] = {
    # a shallow tray for about one layer of parts: walls (6 cm) no higher than the fingers are long
    # (6 cm), so the palm clears them anywhere over the floor
    "tray": (0.30, 0.24, 0.06),
    # a tote for piles several layers deep: 15 cm walls, 2.5 finger lengths; the palm enters the
    # bin, so straight-down grasps need the palm's footprint clear of the walls
    "deep": (0.30, 0.24, 0.15),
}
# What a preset sets in the robot section unless the config gives it. With the tray's placement,
# the left forearm crosses the deep bin's robot-side wall: 1.9 % of the floor (1 cm cells, 8 yaws)
# had a feasible straight-down grasp at the fingertips' floor height. Standing the bin 6 cm lower
# (the robot's base 6 cm higher) and a 10 cm wrist extension keep the wrist above the rim: 55 %,
# where the hand itself fits between the walls (the palm and extension at the other cells hit a
# wall whatever the arm); ``binpick robot check`` measures it.
BIN_PRESET_ROBOT: dict[str, dict[str, Any]] = {
    "deep": {"base_xyz": (-0.35, 0.0, -0.86), "hand_mount_length": 0.10},
}
# The built-in robots and what each sets in the robot section unless the config gives it: the UR5e
# stands on a stand beside the bin, its base frame at the height of the bin's floor, 0.55 m from
# the bin's centre on the -x side (ours, chosen with binpick robot check: the whole floor reachable
# straight down and the wrist camera's view candidates at 0.45 and 0.55 m above the bin).
BUILTIN_ROBOTS = ("hironx", "ur5e")
MODEL_ROBOT: dict[str, dict[str, Any]] = {
    "ur5e": {"base_xyz": (-0.55, 0.0, 0.0), "view_clearance": 0.3},
}


class BinConfig(_Section):
    """The bin (tote) the parts lie in. World origin = centre of its inner floor, z up.

    ``preset`` names a bin and sets ``inner_size``; an ``inner_size`` given without a preset makes
    the preset ``"custom"`` (or the preset it equals). Both given must agree, else the config is
    refused: one of them would silently not take effect.
    """

    preset: Literal["tray", "deep", "custom"] = Field(
        "tray", description="tray: 0.30 x 0.24 x 0.06 m inner, one or two layers of parts, the palm "
        "clears the walls everywhere (ours); deep: 0.30 x 0.24 x 0.15 m inner, a tote for piles "
        "several layers deep in which the 60 mm fingers still reach the floor straight down away "
        "from the walls, measured by binpick robot check (ours); custom: inner_size as given")
    inner_size: Vec3 = Field(
        BIN_PRESETS["tray"], description="inner length x width x depth, m (ours; set by preset, "
        "give it only with preset = \"custom\" or without a preset)")
    wall_thickness: float = Field(0.01, gt=0, description="wall and floor thickness, m (ours)")
    localise: bool = Field(False, description="refine each frame's camera pose by ICP of its floor, wall "
                           "and rim pixels onto the bin model before the frame guard and planning, and "
                           "report the correction (binpick.perception.guard.localise_bin; ours: a stated "
                           "pose 6 mm and 1 deg off, which the guard lets through, is brought back to within "
                           "1.2 mm and 0.3 deg on simulated captures from 6 of 7 views; 35-55 ms a frame "
                           "on the loaded 2-core machine)")
    localise_max_shift: float = Field(0.01, gt=0, description="the largest move of the bin (its floor "
                                      "centre) localise may apply, m: beyond it the frame is refused (ours: "
                                      "a larger error is a wrong pose or a moved bin, not a calibration "
                                      "drift)")
    localise_max_turn_deg: float = Field(2.0, gt=0, description="the largest rotation localise may apply, "
                                         "deg: beyond it the frame is refused (ours, as localise_max_shift)")
    pose_in_base: Mat4 | None = Field(
        None, description="the bin's frame (centre of the inner floor, z up) in the robot's base frame: "
        "a 4x4 or [x, y, z, qx, qy, qz, qw], m; the cell's one placement of the robot (None: from "
        "robot.base_xyz / base_yaw; give only one of the two) (ours)")

    @field_validator("pose_in_base", mode="before")
    @classmethod
    def _rigid_pose_in_base(cls, v: Any) -> Any:
        return None if v is None else _mat4(v, "pose_in_base")

    @model_validator(mode="before")
    @classmethod
    def _preset_sets_size(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        data = dict(data)
        preset, size = data.get("preset"), data.get("inner_size")
        if size is None:
            if preset == "custom":
                raise ValueError("preset 'custom' needs an inner_size")
            if preset in BIN_PRESETS:
                data["inner_size"] = BIN_PRESETS[preset]
            return data
        try:
            given = tuple(float(v) for v in size)
        except (TypeError, ValueError):
            return data  # the field's own validation names the problem
        match = [k for k, v in BIN_PRESETS.items() if len(given) == 3 and np.allclose(given, v, atol=1e-9)]
        if preset is None:
            data["preset"] = match[0] if match else "custom"
        elif preset in BIN_PRESETS and preset not in match:
            raise ValueError(
                f"inner_size {given} contradicts preset {preset!r} (inner size {BIN_PRESETS[preset]}): "
                "give only one of them, or preset = 'custom' with the inner_size")
        return data

    @field_validator("inner_size")
    @classmethod
    def _size_positive(cls, v: Vec3) -> Vec3:
        if any(not np.isfinite(x) or x <= 0 for x in v):
            raise ValueError(f"inner_size must be positive and finite, m (got {v})")
        return v


class PartCount(_Section):
    """One kind of part in a mixed bin (``scene.parts``): a built-in name or a mesh path, and how many."""

    part: str = Field(..., min_length=1, description="built-in part (rect, cyl) or a mesh path (.stl, "
                      ".obj, .ply, metres) (ours)")
    count: int = Field(..., ge=1, le=500, description="parts of this kind in the bin (ours)")

    @field_validator("part")
    @classmethod
    def _known_part(cls, v: str) -> str:
        from binpick.parts import BUILTIN_PARTS, MESH_SUFFIXES

        if v not in BUILTIN_PARTS and Path(v).suffix.lower() not in MESH_SUFFIXES:
            raise ValueError(f"unknown part {v!r}: use a built-in ({', '.join(BUILTIN_PARTS)}) or a mesh "
                             f"path ({', '.join(MESH_SUFFIXES)})")
        return v


class SceneConfig(_Section):
    """Seeded scene generation.

    ``parts`` makes a mixed bin: several kinds of part, each with its count (``count`` is then their
    sum, given or not); empty (the default), the bin holds ``count`` of the one part a command is
    given (``--part``)."""

    layout: Literal["flat", "pile", "tight"] = Field(
        "flat", description="flat: parts laid close on the floor (paper); pile: dropped; "
        "tight: flat with 0-2 mm gaps (ours)")
    count: int = Field(9, ge=1, le=500, description="number of parts (paper: 9); a scene refuses more "
                       "than its bin holds, naming the capacity (pile: 25 % of the bin's volume, "
                       "rect 29 / cyl 19 in the tray, 74 / 49 in the deep bin; flat: a grid on the floor)")
    gap_range: tuple[float, float] = Field(
        (0.0, 0.005), description="min/max gap between neighbouring parts in 'flat', m (ours: "
        "parts laid close, as a bin settles them; the paper's bins hold them nearly touching, and "
        "wider gaps leave most grasps free of neighbours, docs/regime.md)")
    rest_pose: Literal["drawn", "most_probable"] = Field(
        "most_probable", description="flat and tight: every part lies in its most probable resting "
        "pose (trimesh's quasi-static estimate modulo the part's symmetry; a box on its largest face, "
        "a cylinder on its side, a stepped pin on its side; the built-ins' scenes of every seed as "
        "before), or each part's is drawn by its probability (drawn: a rect lies on its largest face "
        "58 %, its side 33 %, its end 9 %; a stepped pin on its side 92 %, on its collar 8 %) (ours)")
    settle_time: float = Field(0.6, gt=0, description="simulated settling time, s (ours)")
    settle_until_rest: bool = Field(
        False, description="after settle_time, step on until every part is at rest (5 mm/s, 0.5 rad/s; "
        "at most 3 s more). Off keeps the scenes of every seed as they were; on, cylinders no longer "
        "roll at capture: in 9-part tray piles they still rolled at up to 9 rad/s after settle_time and "
        "came to rest up to 45 mm away. A pile's lower layers always settle until at rest before the "
        "next is dropped (ours, measured)")

    parts: tuple[PartCount, ...] = Field(
        (), description="a mixed bin: [{part = \"rect\", count = 4}, {part = \"cyl\", count = 5}]; the "
        "planner is told which kinds may be in the bin, never which segment is which: it poses each "
        "segment with every kind's model and keeps the one that verifies best (perception."
        "identify_accept); each kind grasped with its own grasp database and discriminator. Empty: "
        "one kind, the command's --part (ours)")

    @model_validator(mode="before")
    @classmethod
    def _count_is_the_mix(cls, data: Any) -> Any:
        """With ``parts``, ``count`` is their sum: filled in when absent, refused when it differs."""
        if not isinstance(data, dict) or not data.get("parts"):
            return data
        try:
            total = sum(int(p["count"]) for p in data["parts"])
        except (TypeError, KeyError, ValueError):
            return data  # the field's own validation names the problem
        data = dict(data)
        if data.get("count") is None:
            data["count"] = total
        elif int(data["count"]) != total:
            raise ValueError(f"count ({data['count']}) contradicts parts (their counts sum to {total}): "
                             "give only parts, or a count equal to their sum")
        return data

    @field_validator("parts")
    @classmethod
    def _parts_distinct(cls, v: tuple[PartCount, ...]) -> tuple[PartCount, ...]:
        names = [p.part for p in v]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"parts name {', '.join(map(repr, twice))} more than once: give each kind once, "
                             "with its total count")
        return v

    @field_validator("gap_range")
    @classmethod
    def _gaps_ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not 0.0 <= v[0] <= v[1]:
            raise ValueError(f"gap_range must satisfy 0 <= min <= max, got {v}")
        return v


class HandConfig(_Section):
    """Two-finger parallel hand (dimensions ours; HiroNX's hand is not public)."""

    stroke: float = Field(0.080, gt=0, description="maximum opening between inner finger faces, m")
    finger_width: float = Field(0.020, gt=0, description="finger size along tool x, m")
    finger_thickness: float = Field(0.008, gt=0, description="finger size along tool y, m")
    finger_length: float = Field(0.060, gt=0, description="finger length along tool z, m")
    palm_size: Vec3 = Field((0.040, 0.110, 0.030), description="palm box x, y, z, m")
    approach_distance: float = Field(0.10, gt=0, description="approach pose offset along -z, m")
    lift_height: float = Field(0.10, gt=0, description="lift after closing, m (issue: 0.10)")
    grip_force: float = Field(15.0, gt=0, description="finger force limit, N")
    descend_time: float = Field(0.6, gt=0, description="approach ramp duration, s (ours, probe)")
    dwell_time: float = Field(0.1, ge=0, description="pause at the grasp pose before closing, s (ours)")
    close_time: float = Field(0.4, gt=0, description="finger closing ramp, s (ours)")
    lift_time: float = Field(1.0, gt=0, description="lift ramp duration, s (ours)")
    hold_time: float = Field(0.5, gt=0, description="hold (with shake) after lifting, s (ours)")
    shake_amplitude: float = Field(0.005, ge=0,
                                   description="hold shake amplitude along world x and y, m (ours)")
    shake_frequency: float = Field(4.0, gt=0, description="hold shake frequency, Hz (ours)")
    depth_tolerance: float = Field(
        0.005, gt=0, description="success needs the fingertips within this of the planned grasp depth "
        "before closing (rejects edge pinches after a finger stalled on a neighbour), m (ours)")
    release_time: float = Field(0.3, ge=0, description="settling after the hand lets go, s (ours)")
    tip_chamfer_width: float = Field(
        0.005, ge=0, description="outer fingertip chamfer, across the finger thickness (tool y), m; "
        "0 = square tip. Real fingertips are chamfered or rounded so that they slide off a "
        "neighbour's edge instead of stalling on it; with finger friction 1.0 only a steep wedge "
        "(here 5 mm across x 10 mm up, leaving a 3 mm flat tip; the inner face stays flat) lets a "
        "finger ride past an edge (ours, measured: docs/regime.md)")
    tip_chamfer_height: float = Field(
        0.010, ge=0, description="the same chamfer's extent up the finger (tool z), m; 0 only with "
        "tip_chamfer_width 0 (ours, measured: docs/regime.md)")

    @model_validator(mode="after")
    def _check_chamfer(self) -> HandConfig:
        w, h = self.tip_chamfer_width, self.tip_chamfer_height
        if (w > 0) != (h > 0):
            raise ValueError(f"tip_chamfer_width ({w}) and tip_chamfer_height ({h}) must both be 0 "
                             "(square tip) or both positive")
        if w >= self.finger_thickness:
            raise ValueError(f"tip_chamfer_width ({w}) must be below finger_thickness "
                             f"({self.finger_thickness}): a flat tip must remain")
        if h > self.finger_length:
            raise ValueError(f"tip_chamfer_height ({h}) must not exceed finger_length ({self.finger_length})")
        return self


class PhysicsConfig(_Section):
    """MuJoCo settings for stable, honest grasps (measured in a probe: docs/physics.md)."""

    timestep: float = Field(0.002, gt=0, le=0.01, description="s")
    integrator: Literal["implicitfast", "implicit", "RK4"] = "implicitfast"
    cone: Literal["elliptic", "pyramidal"] = "elliptic"
    impratio: float = Field(10.0, gt=0)
    condim: Literal[1, 3, 4, 6] = 4
    iterations: int = Field(100, ge=1)
    solref: tuple[float, float] = (0.005, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)
    finger_friction: float = Field(1.0, gt=0)
    part_friction: float = Field(0.4, gt=0, description="sliding friction of the parts (machined "
                                 "metal on metal, dry: about 0.4; ours, measured in a probe)")
    bin_friction: float = Field(
        0.7, gt=0, description="sliding friction of the bin's floor and walls (a rubber- or "
        "PU-lined tote: about 0.7 against metal). MuJoCo uses the larger of two geoms' friction, so "
        "part/floor contacts get this and part/part contacts part_friction. A grippy floor keeps "
        "round parts from rolling away from a finger (ours, measured: docs/regime.md)")
    part_density: float = Field(
        7800.0, gt=0, description="kg/m^3 (steel, ours: machined steel parts; a heavier neighbour "
        "is pushed less by a finger riding on it, docs/regime.md)")
    blowup_speed: float = Field(
        5.0, gt=0,
        description="a part faster than this (m/s) means the physics blew up: invalid trial (ours)")


class SensorConfig(_Section):
    """Wrist depth camera with Xtion PRO intrinsics (paper: Xtion PRO on the right wrist).

    The noise model (``binpick.sim.sensor``) follows Nguyen, Izadi & Lovell, "Modeling Kinect
    sensor noise for improved 3D reconstruction and tracking", 3DIMPVT 2012 (axial and lateral
    noise vs distance and angle), and Khoshelham & Elberink, "Accuracy and resolution of Kinect
    depth data for indoor mapping applications", Sensors 12(2) 2012 (depth from disparity:
    7.5 cm baseline, 1/8 px disparity steps, so depth resolution and noise grow with z^2).
    Both describe the PrimeSense structured-light design that the Xtion PRO shares with Kinect v1.
    """

    width: int = Field(640, ge=8, description="image width, px (Xtion PRO)")
    height: int = Field(480, ge=8, description="image height, px (Xtion PRO)")
    fov_x_deg: float = Field(58.0, gt=1, lt=179, description="horizontal FOV, deg (Xtion PRO spec)")
    fov_y_deg: float = Field(45.0, gt=1, lt=179, description="vertical FOV, deg (Xtion PRO spec)")
    min_range: float = Field(0.35, gt=0, description="m (ours: near mode)")
    max_range: float = Field(3.5, gt=0, description="m (Xtion PRO spec)")
    backend: Literal["egl", "raycast"] = Field(
        "egl", description="egl: MuJoCo OpenGL rendering on EGL (fast); raycast: GL-free mj_multiRay (ours)")
    noise: bool = Field(True, description="apply the noise model")
    axial_sigma0: float = Field(0.0012, ge=0, description="axial noise sigma at z0, m "
                                "(Nguyen 2012: sigma_z = 0.0012 + 0.0019 (z - 0.4)^2)")
    axial_sigma_quad: float = Field(0.0019, ge=0, description="axial noise growth, m per m^2 "
                                    "(Nguyen 2012)")
    axial_z0: float = Field(0.4, ge=0, description="distance of least axial noise, m (Nguyen 2012; "
                            "0 with axial_sigma0 = 0 gives the pure z^2 law of Khoshelham 2012)")
    axial_sigma_angle: float = Field(0.0001, ge=0, description="angle term, m: + c / sqrt(z) * "
                                     "theta^2 / (pi/2 - theta)^2 (Nguyen 2012)")
    lateral_sigma_px: float = Field(0.8, ge=0, description="lateral noise sigma, px: "
                                    "0.8 + 0.035 theta / (pi/2 - theta) (Nguyen 2012)")
    lateral_sigma_angle: float = Field(0.035, ge=0, description="lateral angle term, px (Nguyen 2012)")
    max_incidence_deg: float = Field(75.0, gt=0, le=90, description="pixels seen at a larger angle "
                                     "between ray and surface normal are invalid, deg (ours)")
    edge_jump_rel: float = Field(0.01, gt=0, description="a pixel whose depth differs from a "
                                 "4-neighbour by more than this fraction of its depth is invalid "
                                 "(depth-edge dropout, ours: 6 mm at 0.6 m)")
    edge_dilate_px: int = Field(0, ge=0, le=10, description="extra invalid band around depth "
                                "edges, px (ours)")
    shadows: bool = Field(True, description="invalidate pixels the IR projector cannot see "
                          "(structured-light shadow beside near objects, from the baseline; ours)")
    baseline: float = Field(0.075, gt=0, description="projector-camera baseline, m; the projector "
                            "sits on the camera's +x side (Khoshelham 2012: about 7.5 cm)")
    quantisation: Literal["disparity", "mm", "none"] = Field(
        "disparity", description="disparity: depth from 1/disparity_step px disparity steps "
        "(step z^2 * disparity_step / (fx * baseline), about 1 mm at 0.6 m; Khoshelham 2012); "
        "mm: round to 1 mm; none")
    disparity_step: float = Field(0.125, gt=0, description="disparity resolution, px "
                                  "(Khoshelham 2012: 1/8 px)")
    dropout: float = Field(0.005, ge=0, lt=1, description="fraction of pixels randomly invalid "
                           "(ours, as the perception probe)")
    default_eye: Vec3 = Field((-0.10, 0.0, 0.60), description="default camera position, world, m")
    default_target: Vec3 = Field((0.0, 0.0, 0.0), description="default look-at point, world, m")
    mount: Literal["wrist", "fixed"] = Field(
        "wrist", description="wrist: the camera rides on the robot's sensing arm at T_flange_cam "
        "(eye-in-hand; the paper's Xtion on the right wrist) and the view planner chooses where; "
        "fixed: cameras at T_base_cam (eye-to-hand), no view planning, each pick captures from "
        "them (ours)")
    T_flange_cam: Mat4 | None = Field(
        None, description="wrist mount: the camera's optical frame (OpenCV axes) in the sensing arm's "
        "flange frame, the hand-eye calibration's result, 4x4 or [x, y, z, qx, qy, qz, qw], m (None: "
        "robot.sensor_mount_xyz / rpy) (ours)")
    T_base_cam: tuple[Mat4, ...] = Field(
        (), description="fixed mount: each camera's optical frame (OpenCV axes) in the robot's base "
        "frame, one or more, 4x4 or [x, y, z, qx, qy, qz, qw], m (ours)")

    @field_validator("T_flange_cam", mode="before")
    @classmethod
    def _rigid_flange_cam(cls, v: Any) -> Any:
        return None if v is None else _mat4(v, "T_flange_cam")

    @field_validator("T_base_cam", mode="before")
    @classmethod
    def _rigid_base_cams(cls, v: Any) -> Any:
        if not isinstance(v, (list, tuple)):
            raise ValueError("T_base_cam must be a list of camera poses")
        first = v[0] if v else None
        if isinstance(first, (int, float)) or (isinstance(first, (list, tuple)) and len(first) == 4
                                                and isinstance(first[0], (int, float))):
            v = [v]  # one camera given bare: 7 numbers or one 4x4 (a row of 4 numbers)
        return tuple(_mat4(p, f"T_base_cam[{i}]") for i, p in enumerate(v))

    @model_validator(mode="after")
    def _check_mount(self) -> SensorConfig:
        if self.mount == "fixed" and not self.T_base_cam:
            raise ValueError("mount 'fixed' needs at least one camera pose in T_base_cam")
        if self.mount == "fixed" and self.T_flange_cam is not None:
            raise ValueError("T_flange_cam applies to mount 'wrist' only (mount is 'fixed')")
        if self.mount == "wrist" and self.T_base_cam:
            raise ValueError("T_base_cam applies to mount 'fixed' only (mount is 'wrist')")
        return self

    @model_validator(mode="after")
    def _check_ranges(self) -> SensorConfig:
        if self.min_range >= self.max_range:
            raise ValueError(f"min_range ({self.min_range}) must be below max_range ({self.max_range})")
        if np.allclose(self.default_eye, self.default_target):
            raise ValueError("default_eye and default_target coincide")
        return self


class RobotConfig(_Section):
    """The robot, from its description (:mod:`binpick.robot.description`).

    ``model = "hironx"`` (default): the HiroNX-like dual-arm robot (published NEXTAGE kinematics,
    ``binpick/assets/robot/hironx.xml``), hand on the left arm, camera on the right; its base
    frame is its floor point below the waist (the waist link is 0.97 m above it).
    ``"ur5e"``: a UR5e (the ur5e.urdf of the ``airo-models`` package) on a stand beside the bin,
    hand and wrist camera on its one arm. A path: your own URDF (or MJCF), with ``base_link``,
    ``flange_link`` and ``joints`` naming its chain.
    """

    model: str = Field("hironx", min_length=1, description="hironx | ur5e | a path to a URDF (.urdf) "
                       "or MJCF (.xml) file (ours)")
    base_link: str | None = Field(None, description="URDF/MJCF model: the robot's base frame (a link, "
                                  "body or frame fixed to the model's root); built-ins name their own")
    flange_link: str | None = Field(None, description="URDF/MJCF model: the arm's flange frame (z out "
                                    "of the wrist, e.g. ROS-Industrial's tool0), child of the last joint")
    joints: tuple[str, ...] | None = Field(None, description="URDF/MJCF model: the arm's 6 revolute "
                                           "joints, base to flange")
    home: tuple[float, ...] | None = Field(None, description="URDF/MJCF model: the arm's rest joints, "
                                           "rad (None: zeros)")
    T_flange_hand: Mat4 = Field(IDENTITY, description="the hand's base (the mount plate below the "
                                "palm; the hand's z = its approach) in the picking arm's flange frame, "
                                "4x4 or [x, y, z, qx, qy, qz, qw], m (ours: identity, the hand along "
                                "the flange z)")

    base_xyz: Vec3 = Field((-0.35, 0.0, -0.92), description="robot base (floor below the waist) in the "
                           "world, m (ours: chosen on a grid so that top-down grasps over the whole bin "
                           "floor and the default sensor poses are feasible, see binpick robot check; "
                           "bin.preset 'deep' makes it (-0.35, 0, -0.86): its forearm clears the 15 cm "
                           "wall)")
    base_yaw: float = Field(0.0, description="robot base yaw in the world, rad (0 = facing +x, ours)")
    waist_yaw: float = Field(0.0, ge=-2.84489, le=2.84489,
                             description="chest yaw held during arm IK, rad (ours)")
    hand_mount_length: float = Field(0.05, ge=0, description="adapter between the left flange and the "
                                     "palm (wrist plate, force sensor), m (ours; bin.preset 'deep' makes "
                                     "it 0.10, a wrist extension that keeps the wrist above the rim)")
    hand_mount_radius: float = Field(0.03, gt=0, description="half width of that adapter's collision "
                                     "box, m (ours)")
    sensor_mount_xyz: Vec3 = Field((0.0, 0.06, 0.02), description="camera optical centre in the right "
                                   "flange frame (z = wrist roll axis outwards), m (ours)")
    sensor_mount_rpy: Vec3 = Field((0.0, 0.0, 0.0), description="camera axes in the right flange frame, "
                                   "fixed-axis roll/pitch/yaw (scipy 'xyz'), rad; 0 = looking along the "
                                   "flange z (ours)")
    sensor_box: Vec3 = Field((0.18, 0.035, 0.05), description="camera body collision box along camera "
                             "x, y, z (behind the optical centre), m (Xtion PRO-like, ours)")
    ik_seeds: int = Field(8, ge=1, description="seeds (nearest precomputed solutions) tried per IK target")
    ik_tolerance: float = Field(1e-4, gt=0, description="position tolerance, m")
    ik_rot_tolerance: float = Field(1e-3, gt=0, description="orientation tolerance, rad (ours)")
    ik_max_iters: int = Field(15, ge=1, description="damped least squares iterations per seed (ours)")
    ik_give_up: tuple[int, float, float] = Field(
        (6, 0.01, 0.1), description="batch IK drops a seed still farther than (m, rad) from its target "
        "at this iteration; seeds that converge are far closer by then (ours, measured)")
    ik_damping: float = Field(1e-6, gt=0, description="damped least squares lambda^2 (ours)")
    ik_table_size: int = Field(20000, ge=100, description="precomputed configurations used as IK seeds "
                               "(ours)")
    collision_margin: float = Field(0.002, ge=0, description="security margin of the collision check, "
                                    "m (ours)")
    sensor_roll_steps: int = Field(12, ge=1, description="camera roll angles about the optical axis tried "
                                   "by solve_sensor_pose when the exact roll is unreachable (ours)")
    view_clearance: float = Field(
        0.0, ge=0, description="a wrist camera pose is refused when the robot's own sensing arm or hand "
        "lies in the camera's field of view within this distance, m (0: not checked). Ours: 0 for the "
        "HiroNX (its cell draws no arm); the ur5e sets 0.3: its links are drawn in the cell, and "
        "without the check a free roll about the optical axis put a link in 3 of 12 views of a "
        "hemisphere sample (up to a quarter of the image)")

    @field_validator("T_flange_hand", mode="before")
    @classmethod
    def _rigid_flange_hand(cls, v: Any) -> Any:
        return _mat4(v, "T_flange_hand")

    @model_validator(mode="after")
    def _check_chain(self) -> RobotConfig:
        chain = {k: getattr(self, k) for k in ("base_link", "flange_link", "joints", "home")}
        given = [k for k, v in chain.items() if v is not None]
        if self.model in BUILTIN_ROBOTS:
            if given:
                raise ValueError(f"{', '.join(given)} apply to a URDF/MJCF model only: the built-in "
                                 f"{self.model!r} names its own chain")
            return self
        missing = [k for k in ("base_link", "flange_link", "joints") if chain[k] is None]
        if missing:
            raise ValueError(f"model {self.model!r} is a file: give {', '.join(missing)} too")
        if self.joints is not None and len(self.joints) != 6:
            raise ValueError(f"joints must name 6 revolute joints (got {len(self.joints)})")
        if self.home is not None and len(self.home) != 6:
            raise ValueError(f"home must give 6 joint values, rad (got {len(self.home)})")
        return self


class PerceptionConfig(_Section):
    """Cloud, occupancy grid, merging (Algorithm 1), segmentation and pose estimation."""

    voxel_size: float = Field(0.002, gt=0, description="cloud downsampling, m (ours)")
    grid_cell: float = Field(0.01, gt=0, description="occupancy grid cell size, m (ours)")
    merge_min_distance: float = Field(0.003, gt=0, description="Algorithm 1 MinDistance, m (ours)")
    merge_threshold: float = Field(0.25, gt=0, description="Algorithm 1 far/near Threshold (ours)")
    bbox_tolerance: float = Field(0.35, gt=0, description="relative bbox size tolerance (ours)")
    max_objects: int = Field(8, ge=0, description="poses estimated per round before the first plan "
                             "(paper: 8), best candidates first (top layer, then larger); when the "
                             "posed parts hold no predicted success the rest are posed too, so no part "
                             "is left unposed for want of a slot (ours); 0 = all at once")
    reuse_distance: float = Field(0.002, gt=0, description="reuse a previous pose within, m (ours)")
    reuse_angle_deg: float = Field(3.0, gt=0, description="reuse also needs the quick initial guess "
                                   "within this angle of the previous pose, degrees (ours)")
    workers: int = Field(1, ge=1, description="pose-estimation workers")
    parallel_backend: Literal["process", "thread"] = Field(
        "process", description="pool kind when workers > 1; Open3D ICP holds the GIL, so threads "
        "barely scale (ours)")
    open3d_threads: int = Field(1, ge=0, description="threads Open3D may use (process-wide; 0: all "
                                "cores). Its parallel ICP sums in the order threads finish, so with "
                                "more than one the same frame gave different mesh poses from run to "
                                "run; one thread was as fast, 9 brackets 0.59-0.66 s against "
                                "0.61-0.63 s (ours)")
    grid_ray_stride: int = Field(6, ge=1, description="the grid is updated with rays to every n-th "
                                 "pixel (rows and columns) inside the bin (ours)")
    max_depth: float = Field(20.0, gt=0, description="a valid depth beyond this (m) means the image "
                             "is not in metres (e.g. millimetres) and is refused (ours)")
    floor_margin: float = Field(0.004, gt=0, description="points this close above the floor plane "
                                "are floor, m (ours)")
    wall_margin: float = Field(0.004, ge=0, description="points this close to an inner wall are "
                               "wall, m (ours)")
    floor_check_tolerance: float = Field(0.003, gt=0, description="a plane fitted to the floor points "
                                         "may differ from the known floor by this much before "
                                         "the fitted one is used, m (ours)")
    depth_jump: float = Field(0.006, gt=0, description="neighbour pixels whose depths differ by more "
                              "are cut apart in segmentation, m (ours, probe)")
    concave_angle_deg: float = Field(25.0, ge=0, description="concave patch boundaries sharper than "
                                     "this are cut (LCCP-like), degrees (ours)")
    seg_stride: int = Field(2, ge=1, description="segmentation runs on every n-th pixel; labels are "
                            "carried back to full resolution for pose estimation (ours)")
    normal_window: int = Field(7, ge=1, description="pixel window smoothing the point image before "
                               "normals (patch size), px (ours)")
    normal_step: int = Field(3, ge=1, description="pixel offset between compared patches (ours)")
    erode_iterations: int = Field(1, ge=0, description="erosion of the uncut pixels before labelling, "
                                  "breaking bridges through partly visible gaps, px (ours)")
    fragment_fraction: float = Field(0.3, ge=0, description="components smaller than this fraction of "
                                     "the part's largest face are absorbed by their neighbours (ours)")
    min_segment_points: int = Field(60, ge=1, description="smaller segments are dropped (ours)")
    split_area_ratio: float = Field(1.55, gt=1, description="a segment whose top-view area exceeds "
                                    "this times the part's largest face is split (ours)")
    icp_voxel: float = Field(0.003, gt=0, description="segment downsampling before ICP, m (ours)")
    model_voxel: float = Field(0.0025, gt=0, description="model point spacing for ICP, m (ours)")
    icp_max_distance: float = Field(0.005, gt=0, description="ICP correspondence distance, m (ours)")
    icp_iterations: int = Field(15, ge=1, description="ICP iterations at most (ours)")
    inlier_distance: float = Field(0.003, gt=0, description="fitness counts points this close to the "
                                   "posed model surface, m (ours)")
    max_rest_poses: int = Field(8, ge=1, description="general path: hypotheses start from at most this "
                                "many of the part's most probable stable resting poses (ours)")
    refine_hypotheses: int = Field(6, ge=1, description="general path: hypotheses refined by a full ICP "
                                   "after a short one on all, best fitness first (ours)")
    verify_slack_px: int = Field(3, ge=0, le=10, description="general path: when candidates are "
                                 "compared, the posed model's image may slide by up to this many "
                                 "pixels in the visible-surface test, so a 1-3 mm offset that the "
                                 "refinement still removes does not decide between rotations (ours, "
                                 "measured)")
    verify_finalists: int = Field(2, ge=1, description="general path: the best distinct candidates "
                                  "refined (polish, rest snap, top-face centre) before the final "
                                  "choice among them (ours, measured)")
    verify_unrefined: bool = Field(True, description="general path: when no ICP-refined candidate passes "
                                   "verification, each resting pose's best pre-scored hypothesis is "
                                   "verified as it is: "
                                   "ICP slid the end face of a stepped pin standing on its collar onto a "
                                   "lying pin's mantle (ours, measured: 0 of 9 standing pins found on the "
                                   "simulated sensor without it, 9 of 9 with it)")
    free_space_margin: float = Field(0.004, gt=0, description="general path: a model point more than this "
                                     "in front of the measured depth lies in seen free space, m (ours)")
    outline_polish: bool = Field(True, description="general path: the winner's visible model points are "
                                 "registered onto the segment too, against ICP's slide along flat faces "
                                 "(ours)")
    top_face_centre: bool = Field(True, description="general path: a part resting on the floor takes "
                                  "its horizontal position from the middle of its top face's measured "
                                  "extents (ours, measured)")
    outline_yaw: bool = Field(True, description="general path: a part whose top face is in view takes "
                              "its turn about that face's normal from the face's measured outline "
                              "(support functions of the seen model and the segment), which "
                              "point-to-plane ICP leaves free; only where the seen outline has no "
                              "principal axis, which holds it otherwise (ours, measured on the simulated "
                              "sensor: hexagonal prisms 2.7 -> 0.7 deg median flat, pentagonal 1.9 -> "
                              "0.7, gear blanks 1.35 -> 0.4)")
    rest_snap_deg: float = Field(12.0, ge=0, description="general path: a pose on the floor tilted less than "
                                 "this from a stable resting pose is tilted onto it, deg (ours; 0 = off; "
                                 "measured on 3-5 seeded flat and pile scenes of 11 user shapes: at 6 a "
                                 "hexagonal bar on its side was left rolled 8-19 deg, p90 5.1 flat and 6.7 "
                                 "deg in piles, at 12 0.7 and 3.1, no shape worse)")
    identify_accept: float = Field(0.9, ge=0, le=2, description="mixed bins: once a segment's pose of "
                                   "some kind verifies this well (fast paths first, then meshes), the kinds "
                                   "only the general path could still pose are not tried on it (ours: right "
                                   "poses scored 0.9-1.0; the built-ins' general path took 1.3-1.4 s on a "
                                   "T-bracket's segment)")
    min_fitness: float = Field(0.5, ge=0, le=1, description="poses with lower fitness are discarded "
                               "(FPFH+RANSAC is tried first) (ours)")
    box_refine: Literal["face", "icp"] = Field(
        "face", description="boxes: keep the pose from the dominant face's extent and moments when it "
        "fits (face), or always refine it by ICP (icp) (ours, measured)")
    translation_from_guess: bool = Field(True, description="boxes and cylinders: keep the initial "
                                         "guess' position (face extents, circle fit) and take only "
                                         "the rotation from ICP (ours, measured)")
    box_side_faces: bool = Field(True, description="boxes seen obliquely (the top face more than 20 deg "
                                 "from facing the camera): along each horizontal box axis whose side "
                                 "face is in view, take the position from ICP (the side face holds "
                                 "it) instead of the top face's extent, whose far edge the sensor "
                                 "loses at the depth jump (ours, measured: 42 deg views 1.9-2.1 -> "
                                 "0.4-0.5 mm median)")
    fast_first: bool = Field(True, description="a box's segment that fails the bounding-box gate (a block "
                             "partly hidden, tilted or on its end) first takes the box fast path, kept "
                             "when its pose verifies against the frame's depth (visible-surface "
                             "violation <= 0.03, no slack), else the general path (ours, measured on the "
                             "first frames of seeded 9-part tray and 30-part deep piles, seeds 900-905: "
                             "of 58 such segments 24 verified, none of them wrong, in 1-6 ms instead of "
                             "140-520 ms; cylinders keep the general path, which snaps a lying one level "
                             "and cleared 3 of 3 deep bins against 1 of 3; docs/piles.md)")
    pose_from_current: bool = Field(True, description="a segment that is re-estimated (not reused) is "
                                    "registered on its points from the current frame when it has "
                                    "enough: carried-over points of a part that moved are stale (ours)")
    merge_min_support: float = Field(0.05, ge=0, lt=1, description="Algorithm 1: a segment with fewer "
                                     "near points than this fraction of its own points is judged by "
                                     "the near(i)=0 rule (free space), not by far/near (ours)")
    free_drop_fraction: float = Field(0.5, gt=0, le=1, description="Algorithm 1, near(i)=0: drop the "
                                      "segment when this fraction of its cells is now seen free "
                                      "(ours)")


class GuardConfig(_Section):
    """The frame guard (``binpick.perception.guard``): a frame is planned on only when it shows the
    bin where its camera model (``K``, ``T_world_cam``) says. Tolerances measured on simulated
    captures from every view candidate (flat, tight and pile layouts, empty to full bins) and on
    the traps of a wrong camera model (tests/perception/test_guard.py)."""

    enabled: bool = Field(True, description="check every frame before planning (binpick plan, "
                          "perceive --recorded, the Picker); false: only measure (ours)")
    stride: int = Field(6, ge=1, le=16, description="every n-th pixel (rows and columns) is checked: "
                        "6 keeps the check at 3-8 ms on 640x480, under 2 % of a planning round (ours, "
                        "measured: benchmarks/guard.py)")
    behind_distance: float = Field(0.015, gt=0, description="a pixel measured this much beyond the bin's "
                                   "floor or walls sees through the bin: the camera model is wrong, m "
                                   "(ours: noise and depth-edge pixels stay under 1 cm at 0.6 m)")
    max_behind: float = Field(0.05, gt=0, lt=1, description="largest share of the bin's valid pixels "
                              "measured behind it (ours: right frames <= 1 %, a 5 cm or 20 deg error "
                              "puts 20-90 % behind)")
    wall_tolerance: float = Field(0.01, gt=0, description="a wall or rim pixel agrees with the bin "
                                  "model within this depth, m (ours)")
    min_wall_agreement: float = Field(0.15, ge=0, le=1, description="least share of the valid wall "
                                      "pixels that agree with the bin model (ours: right frames keep "
                                      ">= 80 % from above; a pile of 29 parts seen from the low side "
                                      "view hides all but 23-41 %)")
    min_rim_agreement: float = Field(0.7, ge=0, le=1, description="least share of the valid pixels on "
                                     "the rim's top face that agree with the bin model: with the floor "
                                     "hidden by parts, the rim tells the camera's height (ours: right "
                                     "frames >= 89 %, a pose 5 cm too high <= 56 %)")
    min_rim_pixels: int = Field(30, ge=1, description="the rim is judged only with this many valid rim "
                                "pixels (at stride): a grazing view loses the rim's top face (ours)")
    plane_distance: float = Field(0.004, gt=0, description="floor fit: inlier distance to the plane, m "
                                  "(ours, as perception.floor_margin)")
    min_floor_share: float = Field(0.3, gt=0, le=1, description="the floor's offset and tilt are "
                                   "checked only when the fitted floor holds this share of the floor's "
                                   "pixels; a bin full of parts hides it and the rim and walls decide "
                                   "(ours: visible floors hold 30-97 %; in piles of 25-29 parts a plane "
                                   "through part tops held 18-21 % and was 2-17 mm off, 1.5-7.8 deg)")
    min_floor_pixels: int = Field(80, ge=3, description="... and at least this many pixels (at stride): "
                                  "a side view sees the floor only in slivers between parts, where part "
                                  "tops and floor look like one tilted plane (ours, measured)")
    floor_tolerance: float = Field(0.01, gt=0, description="largest height of the fitted floor at the "
                                   "bin centre, m (ours: right frames within 3 mm)")
    tilt_tolerance_deg: float = Field(3.0, gt=0, description="largest tilt of the fitted floor from the "
                                      "world's x-y plane, deg (ours: right frames within 1 deg)")
    min_footprint: float = Field(0.5, ge=0, le=1, description="least share of the bin floor that "
                                 "projects into the image (ours: every view candidate sees all of it)")
    min_pixels: int = Field(100, ge=1, description="least valid pixels (at stride) where the bin model "
                            "predicts the bin (ours)")


class IOConfig(_Section):
    """Recorded inputs (``binpick.io``): bags and frame folders."""

    tf_max_age: float = Field(0.05, gt=0, description="a /tf transform more than this from a depth "
                              "image's stamp is refused (the arm may have moved since), s (ours: a wrist "
                              "camera moving at 0.2 m/s is 10 mm away after 50 ms; robot drivers publish "
                              "/tf at 50-500 Hz)")


def _angles_between(v: tuple[float, ...], upper: float, what: str) -> tuple[float, ...]:
    """``v`` when every angle in it lies strictly between 0 and ``upper`` deg, else ValueError."""
    if any(not np.isfinite(t) or not 0 < t < upper for t in v):
        raise ValueError(f"{what} must lie strictly between 0 and {upper:g} deg (got {v})")
    return v


class GraspingConfig(_Section):
    """Grasp database, candidate subsets, swept-volume feature and occlusion penalty."""

    database_size: int = Field(172, ge=1, description="target entries per part (paper: d=172)")
    subsets: int = Field(3, ge=1, description="f, subsets split by stability index (paper: 3)")
    walk_until: float | None = Field(
        None, ge=0, le=1, description="the walk over the subsets stops at the first subset whose best "
        "score reaches this; below it, it walks on and takes the best predicted success of all "
        "subsets walked (None: discriminator.success_threshold, the paper's Algorithm 1, which stops "
        "at the first predicted success however narrow)")
    swept_margin: float = Field(0.002, ge=0, description="swept-volume margin, m (paper)")
    target_distance: float = Field(0.003, gt=0, description="points closer to the estimated "
                                   "target surface are removed, m (ours)")
    b_y: int = Field(5, ge=1, description="bins in y (paper)")
    b_z: int = Field(5, ge=1, description="bins in z (paper)")
    w_y: float = Field(0.01, gt=0, description="bin width in y, m (paper)")
    w_z: float = Field(0.01, gt=0, description="bin width in z, m (paper)")
    alpha: float = Field(0.05, ge=0, description="occlusion penalty per blue cell (ours: the paper "
                         "gives no value. With the first view 70 deg from straight down, 0.45 m away, "
                         "picks had a median 25-32 blue cells and wrong poses; up to 3 views then "
                         "succeeded in 5 / 6 of 10 bins (rect / cyl) at 0.01, 7 / 8 at 0.03 and 10 / 10 "
                         "at 0.05, every other first view unchanged: benchmarks/first_view.py)")
    alpha_hidden: float = Field(0.05, ge=0, description="penalty per blue cell that no sensor pose left "
                                "in this pick could reveal (in a pile, beside and under the top parts); "
                                "alpha weighs the cells another view could reveal (ours: equal to alpha "
                                "by default, so the ranking is the paper's; the split decides whether "
                                "looking again can help)")
    # Grasp database sampling (all ours: the paper uses a planner it does not describe).
    database_seed: int = Field(0, ge=0, description="seed of the database sampling (ours)")
    contact_samples: int = Field(300, ge=1, description="surface points tried as first contact (ours)")
    approach_rotations: int = Field(12, ge=1, description="approach directions about each closing "
                                    "axis, evenly spaced (ours: 12 = every 30 deg)")
    grasp_depths: tuple[float, ...] = Field(
        (0.004, 0.010, 0.018), description="how far the fingertips pass the contact centre along "
        "the approach, m (ours)")
    antipodal_angle_deg: float = Field(15.0, gt=0, lt=90, description="max angle between a contact "
                                       "normal and the closing axis, deg (ours)")
    opening_clearance: float = Field(0.010, ge=0, description="preshape opening = contact width + "
                                     "this, capped at the stroke, m (ours)")
    contact_tolerance: float = Field(0.001, gt=0, description="finger-face points this close to "
                                     "the first contact belong to the contact patch, m (ours)")
    patch_resolution: float = Field(0.002, gt=0, description="grid step on the finger face for "
                                    "the contact patch, m (ours)")
    stability_offset: float = Field(0.005, ge=0, description="grasp position error assumed by the "
                                    "stability index (lever added to the COM offset), m (ours)")
    database_pool_quantile: float = Field(0.25, ge=0, lt=1, description="grasps below this "
                                          "quantile of the index are dropped before the diverse "
                                          "selection of database_size entries (ours)")
    tip_clearance: float = Field(0.001, ge=0, description="fingertips stop at least this short of "
                                 "the part's far side along the approach, where it rests on "
                                 "something (floor, neighbours), m (ours)")
    top_down_fraction: float = Field(0.5, ge=0, le=1, description="share of the database chosen "
                                     "among approaches within 45 deg of straight down as the part "
                                     "rests (a mesh: in each stable resting pose of 5 % or more; the "
                                     "rest covers all directions) (ours)")
    floor_clearance: float = Field(0.001, ge=0, description="hand must stay this far above the bin "
                                   "floor (candidate pruning), m (ours)")
    retry_distance: float = Field(0.005, ge=0, description="a grasp that failed is not tried again "
                                  "in the same bin while a candidate's TCP lies within this distance "
                                  "and retry_angle_deg of it (the part did not move: the same grasp "
                                  "would fail the same way); 0 = retry freely, m (ours)")
    retry_angle_deg: float = Field(10.0, ge=0, le=180, description="see retry_distance, deg (ours)")
    wall_tilt_max_deg: float = Field(30.0, ge=0, le=60, description="when no candidate of any part is "
                                     "feasible (a part against a wall: the hand would enter it), the "
                                     "candidates are tried again turned about their closing axis by "
                                     "up to this, so the approach leans away from the wall (after "
                                     "the grasps carried by the part's symmetries); 0 = off, deg "
                                     "(ours: cylinders <= 7 mm from a wall in 9-part piles, true "
                                     "poses: 15 had no feasible grasp, 13 got one, 10 were lifted)")
    wall_tilt_step_deg: float = Field(10.0, gt=0, le=60, description="step of those turns, deg (ours)")
    wall_roll_max_deg: float = Field(15.0, ge=0, le=20, description="then the candidates rolled about "
                                     "the fingers' width axis (TCP x) by up to this, alone and with "
                                     "those turns: the closing axis leans, the finger faces meet the "
                                     "part this far off its faces and squeeze it into line, and a palm "
                                     "that would touch a wall along the closing axis clears it; 0 = off, "
                                     "deg (ours: of 4 parts that stopped 30-part deep bins at a wall, "
                                     "3 got feasible grasps at 5-10 deg; of 5 parts 0-11 mm from a wall "
                                     "near a corner, true poses in MuJoCo, none had one at 10 deg, 3 at "
                                     "15 deg (1 lifted at the first attempt), 4 at 20 deg (no more lifted))")
    wall_roll_step_deg: float = Field(5.0, gt=0, le=20, description="step of those rolls, deg (ours)")
    naive_target: Literal["stability", "top"] = Field(
        "stability", description="the naive policy (training trials, the naive ablation): 'stability' "
        "picks the highest stability index among every part's feasible grasps (paper); 'top' the same "
        "on the top-most part (highest model point) that has a feasible grasp, as a cell clearing a "
        "pile from the top would (ours: in 29-part rect piles the paper's rule reached into the "
        "pile and 2 of 40 naive trials succeeded, a set that cannot teach; the top-most part: 8 of "
        "40)")


class DiscriminatorConfig(_Section):
    """Random forest (paper: N=200 trees, depth t_k=5, 70% subsets, Gini)."""

    classifier: Literal["rf", "gbdt", "svm"] = "rf"
    n_estimators: int = Field(200, ge=1)
    max_depth: int = Field(5, ge=1)
    max_samples: float = Field(0.7, gt=0, le=1)
    criterion: Literal["gini", "entropy", "log_loss"] = "gini"
    success_threshold: float = Field(0.5, ge=0, le=1, description="predicted success if S >= this")


class LearningConfig(_Section):
    """Online learning from every executed pick (:mod:`binpick.learning`; ``binpick shift``,
    ``binpick serve --learn``, ``binpick plan/outcome --learn``). The paper trains once, offline,
    on 150 naive trials; everything here is (ours)."""

    initial_trials: int = Field(10, ge=0, description="naive picks (highest stability index) before the "
                                "first forest is fitted; the naive policy goes on until a fit has both "
                                "outcomes (ours: the issue's cold start; the paper's 150 trials cost a shift "
                                "of deliberate failures)")
    refit_every: int = Field(
        10, ge=1, description="executed picks between two refits of the forest, in a background process; "
        "the new model is swapped in whole (ours: a 200-tree refit on 12-82 rows took 2.7-8 s on the loaded "
        "2-core machine, ten tray picks 15-30 s)")
    exploration: Literal["thompson", "greedy"] = Field(
        "thompson", description="until the forest is trusted: 'thompson' scores each planning round with "
        "the mean vote of thompson_trees trees drawn at random (a sample of the forest's posterior: it "
        "spreads where the trees disagree, so uncertain grasps get tried); 'greedy' always the whole "
        "forest's S (ours)")
    thompson_trees: int = Field(20, ge=1, description="trees per Thompson draw (all when the forest has "
                                "fewer); fewer trees explore more (ours: 10 % of the paper's 200)")
    refit_nice: int = Field(5, ge=0, le=19, description="niceness the refit worker process adds to the "
                            "planner's: it yields the CPU to planning rounds (ours: 19 starved it on a "
                            "loaded 2-core machine, the first refit arrived 21 picks after it was due)")
    pause_refit: bool = Field(
        True, description="stop the refit worker (SIGSTOP) while a policy walk runs and let it go on after "
        "(SIGCONT): the refit uses the time the robot moves (ours: at nice +5 alone a refit still slowed a "
        "walk by 15 % on the loaded 2-core machine, benchmarks/online.py)")
    trust_min_samples: int = Field(40, ge=1, description="rows the forest needs before it can be trusted "
                                   "(ours: the offline demo's 40 naive trials)")
    trust_oob_error: float = Field(
        0.1, ge=0, le=1, description="the forest is trusted (exploration off) when its out-of-bag error at "
        "success_threshold is at most this (ours, not tuned: the offline-40 forest's 5-fold error in the "
        "tray, 0.10; a sweep of 0.05/0.1/0.2 on rect, tray-9, three 8-bin shifts failed 26/30/30 times in "
        "about 243 attempts and 4/4/3 after attempt 40, so it cannot tell them apart; docs/online.md)")
    max_outcome_share: float = Field(
        1.0, ge=0.5, le=1, description="selection bias: an online forest sees mostly predicted successes; "
        "when one outcome holds more than this share of the rows, its rows are weighted down to this share "
        "(1: no weights; the naive rows are always kept) (ours)")


class ViewsConfig(_Section):
    """Sensor pose candidates (Section 4)."""

    polyhedron_faces: Literal[4, 6, 8, 12, 20] = Field(20, description="regular polyhedron (ours)")
    distances: tuple[float, ...] = Field(
        (0.45, 0.55), description="l_1..l_m, m (ours: the right arm reaches only the straight-down and "
        "two side directions of the icosahedron at both; at 0.65 only straight down is reachable)")
    ring_tilts_deg: tuple[float, ...] = Field(
        (), description="besides the polyhedron's face normals, candidate directions tilted this "
        "much from straight down, ring_azimuths of them per tilt, deg (ours)")
    ring_azimuths: int = Field(8, ge=1, le=72, description="directions per ring tilt, evenly "
                               "spaced in azimuth from -x (ours)")
    max_views: int = Field(3, ge=1, description="captures per pick at most (paper: 3)")
    on_failure: Literal["execute", "skip", "attention", "push"] = Field(
        "push", description="what the Picker does when the best grasp is still a predicted failure "
        "after the last useful view: execute it anyway and record it as a predicted failure (the "
        "paper's confusion tables need those picks), skip it and execute nothing, stop and "
        "report 'bin needs attention' with the best grasp's figures, or 'push': disturb the pile "
        "(push the target part, or the part resting on it, toward free space; section push), forget "
        "the merged memory and look again, at most max_pushes times a pick, then execute; 'push' "
        "also pushes a part off a wall when no grasp is feasible (needs a robot that can push, "
        "binpick.faces.Pusher) (ours, the default: in 30-part deep piles 48 of 67 forced predicted "
        "failures failed; on tuning seeds 810-819, 30-part deep piles, 3 views, 'push' picked rect 93.0 % "
        "of attempts against 86.8 % with 'execute', 7 of 10 bins cleared against 5, 6 predicted "
        "failures executed against 53; cyl 90.8 against 89.2 %, 7 of 9 bins against 4, 2 against 13; "
        "the paper's 'execute' for its confusion tables: binpick reproduce uses it)")
    max_pushes: int = Field(
        2, ge=0, description="pushes a pick may make with on_failure 'push' before it executes the best "
        "predicted failure (or, with no feasible grasp, stops); a later push of the pick does not "
        "repeat an earlier one (ours: with 1, 2 of 12 tuning bins stopped at a wall part that one push "
        "had moved 1 mm)")
    confident_margin: float = Field(
        0.0, ge=0, le=0.5, description="a pick with views left also looks again when its best grasp is "
        "a predicted success by less than this (score < success_threshold + margin) and some unused "
        "pose could reveal blue cells of a candidate that would then clear it (rule 'focus'); the "
        "last view decides at the plain threshold. 0: the paper's rule, look again only on a "
        "predicted failure (ours)")
    next_view_rule: Literal["focus", "occluded"] = Field(
        "focus", description="a later view of a pick: 'focus' looks at the blue cells of the best "
        "grasp that some unused sensor pose could reveal (none: looking again cannot change its score, "
        "so the Picker decides at once); 'occluded': the most UNKNOWN cells anywhere (paper) (ours)")
    pick_first_view: Literal["first", "occluded"] = Field(
        "first", description="the first capture of every pick: 'first' the first-trial rule (the pose "
        "leaving the fewest floor cells unseen: straight down, which sees the whole top layer); "
        "'occluded' the most UNKNOWN cells, never the last pick's final pose (the paper's rule from "
        "the second trial on; its 42-71 deg views lost parts) (ours)")
    max_search_views: int = Field(
        6, ge=1, description="captures a pick may make while it has no grasp at all ('no part seen', "
        "'no feasible grasp'), looking from the other reachable poses before it gives up; at least "
        "max_views; with max_views 1 a pick makes exactly one capture (the 1-view ablations) (ours)")
    rim_margin: float = Field(0.05, ge=0, description="a candidate camera must be at least this far "
                              "above the bin's rim, m (ours: lower views see the floor only past the "
                              "walls)")

    blocker_clearance: int = Field(
        1, ge=0, le=2, description="predicted visibility: OCCUPIED cells within this many cells "
        "(Chebyshev distance) of a cell do not hide it, since a camera sees a cell's near faces past "
        "a neighbour's corner; 0: any other OCCUPIED cell on the ray to its centre hides it, as "
        "predict_visible (ours, measured in benchmarks/views.py: rank correlation of predicted and "
        "revealed cells 0.87 with 1, 0.80 with 0)")

    @field_validator("ring_tilts_deg")
    @classmethod
    def _tilts_in_range(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        return _angles_between(v, 90.0, "ring tilts")

    @field_validator("distances")
    @classmethod
    def _distances_positive(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not v:
            raise ValueError("distances must hold at least one distance")
        if any(not np.isfinite(x) or x <= 0 for x in v):
            raise ValueError(f"distances must be positive and finite, m (got {v})")
        if len(set(v)) != len(v):
            raise ValueError(f"distances must be distinct (got {v})")
        return v


class PushConfig(_Section):
    """The push primitive (``views.on_failure = "push"``): where the planner pushes a part that cannot
    be grasped, and how the cell pushes (:mod:`binpick.grasping.push`, :func:`binpick.sim.execute.push`)."""

    distance: float = Field(
        0.04, gt=0, le=0.2, description="stroke length, m (ours: more than a 30 mm part's width, so a "
        "part against a wall or a neighbour comes free of it; a rect alone in the bin pushed 20 / 40 "
        "/ 60 mm slides 13 / 33 / 53 mm, the rest closes the start gap, tests/sim/test_execute.py)")
    height_fraction: float = Field(
        0.4, ge=0, le=1, description="the closed fingertips push at this fraction of the part's "
        "estimated height above its lowest point (ours, measured on a part alone in the bin: a lying "
        "40 mm-stroke cyl rolls 28 mm ahead at 0.5 and 42 mm at 0.35; fingertips 10 mm below its top "
        "(0.67) rolled it back under the fingers, 104 mm the wrong way on a 60 mm stroke; the rect "
        "slides 33 mm at any of them)")
    clearance: float = Field(
        0.006, ge=0, description="gap between the closed fingers' face and the part's side at the start, "
        "m (ours: covers a 2-5 mm pose error without landing on the part)")
    directions: int = Field(
        8, ge=1, le=72, description="push directions tried, evenly spaced in azimuth; the freest "
        "first (ours)")
    min_room: float = Field(
        0.01, ge=0, description="a direction is tried only if the part can move at least this far "
        "before its estimated model meets a wall, m (ours)")
    speed: float = Field(0.05, gt=0, description="stroke speed, m/s (ours: a careful industrial push; "
                         "a 40 mm stroke takes 0.8 s)")
    drag_press: float = Field(
        0.005, ge=0, description="a drag (for a part the fingers cannot get beside, e.g. 2 mm from a wall): "
        "the closed fingertips aim this far below the part's top at its centre, so the force-limited "
        "descent (30 N) stops pressing on it and friction carries it along; 0: pushes only, m (ours, "
        "measured on a part 2 mm from a wall dragged 40 mm away from it: a rect slides 37 mm with the "
        "fingers at 3, 6 or 10 mm, a cyl rolls 20-22 mm)")
    drag_tilts_deg: tuple[float, ...] = Field(
        (20.0, 30.0, 45.0), description="a drag may also lean the hand this far (about the horizontal "
        "axis across the direction, the palm away from the wall behind), tried after upright; (): "
        "upright only, deg (ours, measured with the deep bin's arm check on the four corner parts that "
        "stopped deep-30 bins, seeds 803 rect and 805 cyl: upright none fits, 20 deg frees 3, 30 deg 3, "
        "45 deg 2, an upright cyl only 45)")

    @field_validator("drag_tilts_deg")
    @classmethod
    def _tilts_in_range(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        return _angles_between(v, 60.0, "drag tilts")


class Config(_Section):
    """The root config."""

    seed: int = Field(0, ge=0, description="run seed; every random draw derives from it")
    bin: BinConfig = BinConfig()
    scene: SceneConfig = SceneConfig()
    hand: HandConfig = HandConfig()
    physics: PhysicsConfig = PhysicsConfig()
    sensor: SensorConfig = SensorConfig()
    robot: RobotConfig = RobotConfig()
    perception: PerceptionConfig = PerceptionConfig()
    grasping: GraspingConfig = GraspingConfig()
    discriminator: DiscriminatorConfig = DiscriminatorConfig()
    views: ViewsConfig = ViewsConfig()
    push: PushConfig = PushConfig()
    learning: LearningConfig = LearningConfig()
    guard: GuardConfig = GuardConfig()
    io: IOConfig = IOConfig()

    @model_validator(mode="after")
    def _check_grid_size(self) -> Config:
        size = np.asarray(self.bin.inner_size, dtype=np.float64)
        cells = float(np.prod(np.maximum(1.0, np.ceil(size / self.perception.grid_cell - 1e-9))))
        if cells > MAX_GRID_CELLS:
            raise ValueError(f"perception.grid_cell {self.perception.grid_cell} m gives a grid of "
                             f"{cells:.3g} cells over the bin, over the cap of {MAX_GRID_CELLS} (a cell "
                             f"of about {float(np.cbrt(np.prod(size) / MAX_GRID_CELLS)) * 1000:.2f} mm at "
                             "least)")
        return self

    @model_validator(mode="before")
    @classmethod
    def _bin_preset_places_robot(cls, data: Any) -> Any:
        """The robot model's and the bin preset's robot placement (``MODEL_ROBOT``,
        ``BIN_PRESET_ROBOT``) where the robot section is silent; none with ``bin.pose_in_base``."""
        if not isinstance(data, dict) or not isinstance(data.get("robot", {}), dict):
            return data
        robot: dict[str, Any] = data.get("robot", {})
        b: dict[str, Any] = data["bin"] if isinstance(data.get("bin"), dict) else {}
        fill = dict(MODEL_ROBOT.get(str(robot.get("model", "hironx")), {}))
        fill.update(BIN_PRESET_ROBOT.get(str(b.get("preset")), {}))
        if b.get("pose_in_base") is not None:
            fill.pop("base_xyz", None)
        if not fill:
            return data
        data = dict(data)
        data["robot"] = {**fill, **robot}
        return data

    @model_validator(mode="after")
    def _one_placement(self) -> Config:
        """``bin.pose_in_base`` replaces ``robot.base_xyz / base_yaw`` and ``sensor.T_flange_cam``
        replaces ``robot.sensor_mount_xyz / rpy``: those must then keep their defaults (a whole
        config dumped and read again carries the defaults; a value of its own would not take effect)."""
        fields = RobotConfig.model_fields
        for new, olds, what in (("bin.pose_in_base", ("base_xyz", "base_yaw"), "place the robot"),
                                ("sensor.T_flange_cam", ("sensor_mount_xyz", "sensor_mount_rpy"),
                                 "mount the camera")):
            section, name = new.split(".")
            if getattr(getattr(self, section), name) is None:
                continue
            both = [k for k in olds if getattr(self.robot, k) != fields[k].default]
            if both:
                raise ValueError(f"{new} and robot.{' / '.join(both)} both {what}: give only one")
        return self


def _format_validation(exc: ValidationError, source: str) -> str:
    lines = [f"invalid config ({source}):"]
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "<root>"
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        got = f" (got {err.get('input')!r})" if err["loc"] else ""  # the root's input is the whole config
        lines.append(f"  {loc}: {msg}{got}")
    return "\n".join(lines)


def config_from_dict(data: dict[str, Any], source: str = "dict") -> Config:
    """Validate a nested dict into a :class:`Config`."""
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_validation(exc, source)) from None


# an override of one of these keys drops the keys derived from it unless they are overridden too:
# the preset sets the inner size and the robot's placement (BIN_PRESET_ROBOT), an inner size
# alone names its own preset ("custom" or the one it equals), and a mix sets the part count
_DERIVED = {"bin.preset": ("bin.inner_size", "robot.base_xyz", "robot.hand_mount_length"),
            "robot.model": ("robot.base_xyz",),
            "bin.pose_in_base": ("robot.base_xyz", "robot.base_yaw"),
            "sensor.T_flange_cam": ("robot.sensor_mount_xyz", "robot.sensor_mount_rpy"),
            "bin.inner_size": ("bin.preset",),
            "scene.parts": ("scene.count",)}  # a mix's count is its counts' sum


def _check_keys(data: dict[str, Any], overrides: dict[str, Any]) -> None:
    """ConfigError naming the first dotted key of ``overrides`` that is not a field of the full
    config ``data`` (``nosuch.key``, ``scene.count.x``, ``.``)."""
    for key in overrides:
        node: Any = data
        parts = str(key).split(".")
        for k, part in enumerate(parts):
            if not isinstance(node, dict) or part not in node:
                where = ".".join(parts[:k]) or "the config"
                what = "has no key" if isinstance(node, dict) else "is a value, not a section: no key"
                raise ConfigError(f"invalid config (override): unknown key {key!r} ({where} {what} "
                                  f"{part!r})")
            node = node[part]


def _apply_overrides(data: dict[str, Any], overrides: dict[str, Any]) -> None:
    """Set dotted ``overrides`` in the nested ``data`` in place (see ``_DERIVED``)."""
    for key in overrides:
        for other in _DERIVED.get(key, ()):
            section, name = other.split(".")
            if other not in overrides and isinstance(data.get(section), dict):
                data[section].pop(name, None)
    for key, value in overrides.items():
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value


def load_config(path: str | Path | None = None, **overrides: Any) -> Config:
    """Load the config from a TOML file (or the defaults) and apply dotted overrides.

    ``load_config("my.toml", **{"scene.count": 4})``.
    """
    data: dict[str, Any] = {}
    source = "defaults"
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"config file not found: {p}")
        try:
            data = tomllib.loads(p.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"config file {p} is not valid TOML: {exc}") from None
        source = str(p)
    _apply_overrides(data, overrides)
    return config_from_dict(data, source)


def replace(cfg: Config, **overrides: Any) -> Config:
    """A copy of ``cfg`` with dotted overrides applied and validated again. A key that is not a
    field of the schema (``nosuch.key``, ``scene.count.x``, ``.``) is a ConfigError naming it."""
    data = cfg.model_dump()
    _check_keys(data, overrides)
    _apply_overrides(data, overrides)
    return config_from_dict(data, "override")


def config_hash(cfg: Config) -> str:
    """Hash of the config without its run seed (trials of one experiment share it; saved planner
    states and the demo's cache are keyed by it) and without its ``learning`` section (when and how
    the forest is refitted does not change what a trial is: an online store accepts the rows of
    another schedule): 16 hex digits of the SHA-256 of its JSON."""
    import hashlib
    import json

    data = cfg.model_dump(mode="json")
    data.pop("seed", None)
    data.pop("learning", None)
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def to_toml(cfg: Config) -> str:
    """The config as TOML text (what ``binpick config show`` prints and runs save)."""
    import tomli_w

    return tomli_w.dumps(cfg.model_dump(mode="json", exclude_none=True))  # TOML has no null: None = absent
