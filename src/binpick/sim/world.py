"""One simulated world: the single place that turns (config, part, seed, layout) into a settled cell.

A :class:`SimWorld` holds what a real installation has, and one thing it has not:

* ``sensor``: the wrist depth camera (:class:`~binpick.sim.sensor.SimDepthSensor`, a
  :class:`binpick.faces.Sensor`);
* ``robot``: the arm controller (:class:`SimRobot`, a :class:`binpick.faces.Robot` and
  :class:`binpick.faces.Pusher`): it places the camera with the right arm, executes grasps and
  pushes with the left hand (judged by MuJoCo physics) and parks the hand out of view;
* ``truth``: EVALUATION ONLY (:class:`Truth`): the true part poses, the parts left in the bin and
  the simulator's own outcome of every pick (true target, parts touched). The planner is never
  given it; experiments read it after planning, to score.

The seed split is owned here: ``numpy.random.SeedSequence(seed).spawn(2)`` gives the scene's
stream (layout) and the sensor's stream (noise), so a world is a pure function of
``(config, part, seed, layout, count)``.

``SimWorld.build(cfg, "rect", seed=3)`` lays the parts in ``layout`` (default
``cfg.scene.layout``) and settles them; :meth:`SimWorld.from_poses` makes a hand-made scene.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from binpick.config import Config
from binpick.errors import SceneError
from binpick.geometry import FloatArray
from binpick.mix import BinMix, bin_mix
from binpick.parts import Part, get_part
from binpick.sim.cell import SimCell, build_cell
from binpick.sim.execute import SimOutcome, SimPushOutcome, execute, push
from binpick.sim.sensor import SimDepthSensor
from binpick.types import GraspCommand, PushCommand


def world_streams(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """The (scene, sensor) random streams of world ``seed``: the only place the seed is split."""
    scene_seq, sensor_seq = np.random.SeedSequence(int(seed)).spawn(2)
    return np.random.default_rng(scene_seq), np.random.default_rng(sensor_seq)


class Truth:
    """EVALUATION ONLY - never give this to the planner. What the simulator knows of its world."""

    def __init__(self, cell: SimCell) -> None:
        self._cell = cell
        self.outcomes: list[SimOutcome] = []
        self.pushes: list[SimPushOutcome] = []  # the simulator's outcome of every push (parts moved)

    def present(self) -> list[int]:
        """Indices of the parts still in the bin."""
        return self._cell.present()

    def poses(self) -> FloatArray:
        """True poses ``(P, 4, 4)`` (world frame) of the parts still in the bin, in ``present()`` order."""
        idx = self._cell.present()
        return self._cell.truth_poses()[idx] if idx else np.zeros((0, 4, 4))

    def kinds(self) -> list[str]:
        """The part name of each part still in the bin, in ``present()`` order (a mixed bin's kinds)."""
        return [self._cell.parts[i].name for i in self._cell.present()]

    def kind_of(self, index: int) -> str | None:
        """The part name of part ``index`` (e.g. a pick's true target), None for -1."""
        return None if index < 0 else self._cell.parts[index].name

    @property
    def last_outcome(self) -> SimOutcome | None:
        """The simulator's outcome of the latest pick (true target, parts touched and lifted)."""
        return self.outcomes[-1] if self.outcomes else None


class SimRobot:
    """The simulated arm controller (:class:`binpick.faces.Robot`) of a :class:`SimCell`."""

    def __init__(self, cell: SimCell, truth: Truth) -> None:
        self._cell = cell
        self._truth = truth

    def move_sensor(self, T_world_cam: NDArray[np.floating]) -> NDArray[np.float64] | None:
        """The right arm places the wrist camera (IK + collisions); the pose reached, or None."""
        return self._cell.move_sensor(T_world_cam)

    def execute(self, grasp: GraspCommand) -> SimOutcome:
        """Approach, close, lift and hold in physics; a lifted part leaves the bin with the hand."""
        out = execute(self._cell, grasp)
        self._truth.outcomes.append(out)
        return out

    def push(self, cmd: PushCommand) -> SimPushOutcome:
        """Fingers closed: descend, push along the direction, rise, park; the parts settle
        (:func:`binpick.sim.execute.push`, physics decides what moves; a :class:`binpick.faces.Pusher`)."""
        out = push(self._cell, cmd)
        self._truth.pushes.append(out)
        return out

    def park(self) -> None:
        """Move the hand out of the sensor's view."""
        self._cell.park_hand()


class SimWorld:
    """A settled simulated cell with its ``sensor``, ``robot`` and evaluation-only ``truth``.

    Use as a context manager (the sensor holds a GL context). ``cell`` is the MuJoCo cell itself,
    for pictures and physics tests; planner code gets only ``sensor`` and ``robot``.
    """

    def __init__(self, cfg: Config, part: Part | BinMix, cell: SimCell, seed: int, layout: str,
                 sensor_rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.mix = BinMix.of(part, cell.count)
        self.part = self.mix.parts[0]  # a single-kind bin's part (a mix: its first kind)
        self.cell = cell
        self.seed = int(seed)
        self.layout = layout
        self.truth = Truth(cell)
        self.robot = SimRobot(cell, self.truth)
        self.sensor = SimDepthSensor(cell.model, cell.data, cfg, sensor_rng)

    @classmethod
    def build(cls, cfg: Config, part: str | Part | BinMix | None, seed: int | None = None,
              layout: str | None = None, count: int | None = None) -> SimWorld:
        """The seeded scene of ``seed`` (default ``cfg.seed``): ``count`` parts (default
        ``cfg.scene.count``) of ``part``, or the config's mix (``scene.parts``, ``part`` None; or a
        :class:`~binpick.mix.BinMix`), in ``layout`` (default ``cfg.scene.layout``), settled, hand
        parked."""
        from binpick.sim.piles import build_scene

        p = part if isinstance(part, BinMix) else bin_mix(cfg, part, count)
        seed = cfg.seed if seed is None else int(seed)
        if seed < 0:
            raise SceneError(f"seed must be >= 0 (got {seed})")
        layout = cfg.scene.layout if layout is None else layout
        scene_rng, sensor_rng = world_streams(seed)
        cell = build_scene(cfg, p, scene_rng, layout=layout, count=count)
        return cls(cfg, p, cell, seed, layout, sensor_rng)

    @classmethod
    def from_poses(cls, cfg: Config, part: str | Part, poses: NDArray[np.floating], seed: int = 0,
                   settle: float = 0.0) -> SimWorld:
        """A hand-made scene: the parts at ``poses (N, 4, 4)`` (world), then ``settle`` s of physics."""
        p = get_part(part) if isinstance(part, str) else part
        _, sensor_rng = world_streams(seed)
        return cls(cfg, p, build_cell(cfg, p, poses, settle), seed, "hand-made", sensor_rng)

    def close(self) -> None:
        self.sensor.close()

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
