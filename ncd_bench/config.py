"""Typed task configs loaded from YAML with strict keys.

A task file (``tasks/*.yaml``) maps onto :class:`TaskConfig`. Every section is a frozen dataclass;
unknown keys, wrong types and bad values raise :class:`~ncd_bench.exceptions.ConfigError` with the
dotted path of the offending key and the valid choices, e.g.::

    ConfigError: tasks/pile.yaml: placement.mdoe: unknown key; valid keys: mode, region, ...
"""

from __future__ import annotations

import dataclasses
import fnmatch
import math
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import yaml

from ncd_bench.exceptions import ConfigError
from ncd_bench.gripper import (
    CLOSING_SPEED_RANGE,
    GRIP_FORCE_RANGE,
    PAD_FRICTION,
    PREGRASP_DISTANCE,
)
from ncd_bench.paths import project_data_dir

#: Where the shipped task configs live.
TASKS_DIR = project_data_dir("tasks")


@dataclass(frozen=True)
class ObjectsConfig:
    """Which objects populate a scene.

    Attributes:
        set: Object set name. ``auto`` means ``ycb`` when at least ``count`` YCB objects have
            been imported, else the built-in ``procedural`` set (reports say which was used).
        names: Objects to draw from; ``None`` means every object of the set.
        count: Objects per scene (the paper's protocol uses 5).
        novel: Objects of the ``novel`` split (never seen in training); every other object is
            ``seen``. AP_mu and success are reported per split.

    ``names`` and ``novel`` entries may be shell-style patterns (``fnmatch``: ``*``, ``?``,
    ``[...]``), matched against the set's object names: ``"*-1???"`` names the held-out seeds of
    the ``families`` set, ``"0[0-4]?_*"`` the YCB ids below 050.
    """

    set: str = "auto"
    names: tuple[str, ...] | None = None
    count: int = 5
    novel: tuple[str, ...] = ()

    def split_of(self, name: str) -> str:
        """``novel`` or ``seen``."""
        return "novel" if any(fnmatch.fnmatchcase(name, p) for p in self.novel) else "seen"

    def __post_init__(self) -> None:
        _check(self.count >= 1, "objects.count", "must be >= 1")
        for key in ("names", "novel"):
            for entry in getattr(self, key) or ():
                _check(bool(entry), f"objects.{key}", "names must be non-empty strings")


def is_pattern(name: str) -> bool:
    """Whether an object-list entry is an fnmatch pattern rather than a plain name."""
    return any(c in name for c in "*?[")


def match_names(entries: Sequence[str], available: Sequence[str], where: str) -> list[str]:
    """Plain names kept as given, patterns expanded against ``available`` (in its order).

    Raises:
        ConfigError: a pattern that matches no object (a typo would silently drop objects).
    """
    out: list[str] = []
    for entry in entries:
        if not is_pattern(entry):
            matched = [entry]
        else:
            matched = [n for n in available if fnmatch.fnmatchcase(n, entry)]
            if not matched:
                raise ConfigError(f"{where}: pattern {entry!r} matches no object of the set")
        out += [n for n in matched if n not in out]
    return out


@dataclass(frozen=True)
class PlacementConfig:
    """How objects are placed on the table.

    Attributes:
        mode: ``pile`` drops objects with random orientations into the region (VGN's pile);
            ``packed`` stands them upright at non-overlapping positions.
        region: ``[[xmin, ymin], [xmax, ymax]]`` on the table top [m], world frame.
        drop_height: Height of the lowest point of a dropped object above the pile [m].
        settle_speed: Objects count as settled when every linear speed is below this [m/s]
            (angular speeds below ``10 x`` this in rad/s).
        max_settle_time: Simulated seconds to wait for settling before resampling (failed
            settle checks included).
        max_attempts: Placements drawn before giving up (each rejected one counts: a start
            inside something, no free ``packed`` spot, no settling, an object off the table).
        redraw_start_contacts: Redraw a placement whose objects start inside the robot or
            inside each other (a penetrating contact before the first step). ``pile`` stacks
            its drops in an uncapped column that can reach the gripper at its home pose.
        settle_check_time: Once the speeds say settled, a copy of the scene is simulated this
            long [s]; if an object moves more than ``settle_drift`` in it (a slow roll),
            settling goes on from the copy. 0 turns the check off; any other value is run
            for at least one physics step.
        settle_drift: Largest object displacement [m] allowed during ``settle_check_time``.
    """

    mode: Literal["pile", "packed"] = "pile"
    region: tuple[tuple[float, float], tuple[float, float]] = ((-0.12, -0.12), (0.12, 0.12))
    drop_height: float = 0.03
    settle_speed: float = 0.005
    max_settle_time: float = 4.0
    max_attempts: int = 10
    redraw_start_contacts: bool = True
    settle_check_time: float = 1.0
    settle_drift: float = 0.002

    def __post_init__(self) -> None:
        (x0, y0), (x1, y1) = self.region
        _check(x0 < x1 and y0 < y1, "placement.region", "needs [[xmin, ymin], [xmax, ymax]]")
        _check(self.settle_speed > 0, "placement.settle_speed", "must be > 0")
        _check(self.max_settle_time > 0, "placement.max_settle_time", "must be > 0")
        _check(self.drop_height >= 0, "placement.drop_height", "must be >= 0")
        _check(self.max_attempts >= 1, "placement.max_attempts", "must be >= 1")
        _check(self.settle_check_time >= 0, "placement.settle_check_time", "must be >= 0")
        _check(self.settle_drift > 0, "placement.settle_drift", "must be > 0")


@dataclass(frozen=True)
class RobotConfig:
    """The UR10 + 2F-85 and where it stands.

    Attributes:
        base_pos: Robot base position in the world [m] (the table top is z = 0).
        base_yaw: Rotation of the base about world z [rad].
        grip_force: 2F-85 grip force [N], within the published 20-235 N (our gripper only:
            Menagerie's model squeezes with its own fixed actuator limit).
        closing_speed: Closing speed of the gap between the pads [m/s], within 20-150 mm/s.
        gripper: ``ncd`` (this project's 2F-85) or ``menagerie`` (MuJoCo Menagerie's robotiq_2f85,
            loaded from ``$MENAGERIE_ROOT``) for cross-checks.
        pad_friction: Sliding friction of our 2F-85's pads (Menagerie's keep their own).
        pad_torsional_friction: Our pads' contacts resist spinning about their normal
            (``condim`` 4; off: 3, point contacts with sliding friction only).
        noslip_iterations: MuJoCo's no-slip solver iterations (0: off), which stop a squeezed
            object from creeping out of soft contacts.

    The last three are the contact model; ``bench/contact_sensitivity.py`` measures how much the
    table depends on them.
    """

    base_pos: tuple[float, float, float] = (-0.75, 0.0, 0.0)
    base_yaw: float = 0.0
    grip_force: float = 60.0
    closing_speed: float = 0.1
    gripper: Literal["ncd", "menagerie"] = "ncd"
    pad_friction: float = PAD_FRICTION
    pad_torsional_friction: bool = True
    noslip_iterations: int = 3

    def __post_init__(self) -> None:
        lo, hi = GRIP_FORCE_RANGE
        _check(lo <= self.grip_force <= hi, "robot.grip_force", f"must be within {lo}-{hi} N")
        lo, hi = CLOSING_SPEED_RANGE
        _check(
            lo <= self.closing_speed <= hi, "robot.closing_speed", f"must be within {lo}-{hi} m/s"
        )
        _check(0 < self.pad_friction <= 3.0, "robot.pad_friction", "must be within (0, 3]")
        _check(self.noslip_iterations >= 0, "robot.noslip_iterations", "must be >= 0 (0: off)")


#: The phases of a grasp attempt, in order (:func:`ncd_bench.executor.execute_grasp`).
ExecutorPhase = Literal["transit", "approach", "close", "lift", "hold"]


@dataclass(frozen=True)
class ExecutorConfig:
    """How one grasp attempt is executed and judged: the protocol's motions, success rule and
    collision rule (the task's ``executor`` section).

    Attributes:
        pregrasp_distance: Stand-off along the approach before the straight approach [m]. The
            GSR's approach volume keeps :data:`~ncd_bench.gripper.PREGRASP_DISTANCE` (the labels
            and the shipped weights use it): with another stand-off, the approach sweeps a path
            that C(P, G) does not check.
        width_margin: The fingers open to the grasp width (already the opening, with clearance)
            plus this [m] (capped at 85 mm).
        approach_speed: Mean speed of the straight approach [m/s].
        lift_height: Height of the straight lift [m].
        lift_speed: Mean speed of the lift [m/s].
        hold_time: Time the object is held after the lift [s].
        shake: Shake the wrist during the hold (+-0.2 rad about the last joint, 2 Hz).
        success_height: The object must end at least this much above its start [m], at most
            ``lift_height`` (no object could rise that far otherwise).
        speed_fraction: Fraction of the joint velocity limits used for the transit.
        abort_on_collision: Stop the approach at the first collision (outcome ``collision``);
            by default collisions are counted and the attempt goes on, as on the real robot.
        contact_force_threshold: Contacts with a normal force below this [N] are not events
            (numerical grazing contacts).
        collision_phases: The phases in which a contact of the arm or gripper with the table or
            a non-target object is a collision event. The default, transit and approach, is
            the motion the grasp's planning answers for; the close, lift and hold touch what
            the grasp holds and what it drags along.
        max_sim_time: Simulated-time budget of one attempt [s] (``timeout`` beyond it).
        tcp_follows_opening: Move the tool point back along the approach by
            :meth:`Robot.fingertip_offset` at the commanded opening, so that at the grasp depth
            the pad tips are where the grasp (and its GSR) puts them. On by default: the 2F-85's
            four-bar linkage (which the default gripper now follows, as Menagerie's does) makes
            the tips reach up to 14 mm beyond the fully open tips, where the ``tcp`` site is;
            without the compensation they go that much deeper than planned and into the table
            (docs/gripper.md). A real UR + 2F-85 set-up does the same (an opening-dependent tcp).
            Off reproduces the runs from before issue 20 part 2 (fixed tcp at the open tips).
    """

    pregrasp_distance: float = PREGRASP_DISTANCE
    width_margin: float = 0.005
    approach_speed: float = 0.10
    lift_height: float = 0.20
    lift_speed: float = 0.20
    hold_time: float = 1.0
    shake: bool = False
    success_height: float = 0.10
    speed_fraction: float = 0.8
    abort_on_collision: bool = False
    contact_force_threshold: float = 0.5
    collision_phases: tuple[ExecutorPhase, ...] = ("transit", "approach")
    max_sim_time: float = 20.0
    tcp_follows_opening: bool = True

    def __post_init__(self) -> None:
        for key in ("pregrasp_distance", "approach_speed", "lift_height", "lift_speed",
                    "success_height", "max_sim_time"):  # fmt: skip
            _check(getattr(self, key) > 0, f"executor.{key}", "must be > 0")
        for key in ("width_margin", "hold_time", "contact_force_threshold"):
            _check(getattr(self, key) >= 0, f"executor.{key}", "must be >= 0")
        _check(
            self.success_height <= self.lift_height,
            "executor.success_height",
            f"must be <= executor.lift_height ({self.lift_height} m): no lifted object rises "
            "further",
        )
        _check(0 < self.speed_fraction <= 1, "executor.speed_fraction", "must be within (0, 1]")
        phases = get_args(ExecutorPhase)
        # from_dict checks YAML values; this catches a bad phase given in code
        _check(
            all(p in phases for p in self.collision_phases),
            "executor.collision_phases",
            f"entries must be among {', '.join(phases)}",
        )
        _check(
            len(set(self.collision_phases)) == len(self.collision_phases),
            "executor.collision_phases",
            "lists a phase twice",
        )
        _check(
            not self.abort_on_collision or "approach" in self.collision_phases,
            "executor.abort_on_collision",
            "aborts the approach on a collision, so executor.collision_phases must hold approach",
        )


@dataclass(frozen=True)
class CameraConfig:
    """The wrist depth camera and the views it captures.

    Attributes:
        intrinsics: Name of an intrinsics preset (``d435i``).
        noise: Apply the D435i-like depth noise model.
        views: Number of viewpoints on a ring above the workspace (the arm moves the wrist camera
            to each, as in the paper's KinectFusion capture).
        view_radius: Horizontal distance of the ring from the workspace centre [m].
        view_height: Height of the camera above the table [m].
        target: The point every view looks at [m].
        fusion: ``tsdf`` (KinectFusion-style volume) or ``points`` (back-projection + voxel grid).
        voxel_size: Voxel size of fusion and of the output cloud [m].
        workspace: ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` crop of the fused cloud [m].
            A scene is only valid when every object's centre lies inside it (3 cm inside its
            x-y edges), so that the cameras can see every object.
    """

    intrinsics: str = "d435i"
    noise: bool = True
    views: int = 4
    view_radius: float = 0.25
    view_height: float = 0.55
    target: tuple[float, float, float] = (0.0, 0.0, 0.02)
    fusion: Literal["tsdf", "points"] = "tsdf"
    voxel_size: float = 0.003
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (-0.22, -0.22, -0.005),
        (0.22, 0.22, 0.25),
    )

    def __post_init__(self) -> None:
        _check(self.views >= 1, "camera.views", "must be >= 1")
        _check(self.voxel_size > 0, "camera.voxel_size", "must be > 0")
        _check(self.view_radius >= 0, "camera.view_radius", "must be >= 0")
        _check(self.view_height > 0, "camera.view_height", "must be > 0 (above the table)")
        low, high = self.workspace
        _check(
            all(a < b for a, b in zip(low, high)),
            "camera.workspace",
            "needs [[xmin, ymin, zmin], [xmax, ymax, zmax]] with each min < max",
        )


#: The benchmark's seed splits (``protocol.split``). ``dev``: the seeds policies were tuned on
#: (scene ``i``: ``protocol.seed + i``, as before the split existed); ``test``: seeds kept for the
#: final figures of shipped weights only (scene ``i``: ``protocol.seed + TEST_SEED_OFFSET + i``).
ProtocolSplit = Literal["dev", "test"]

#: Shift of the ``test`` split's seeds, and so the most scenes a split may hold: dev seeds are
#: ``seed + [0, 1000)`` and test seeds ``seed + [1000, 2000)``, so a dev run never reaches a test
#: seed, and both stay below the other seed ranges of a task (checked by tests/test_splits.py):
#: datagen's training and held-out scenes start at ``seed + datagen.SEED_OFFSET`` (10 000, then
#: ``SPLITS`` shifts of 10^5) and object-fit drops at ``object_fit.SEED_BASE`` (500 000).
TEST_SEED_OFFSET = 1000


#: How a benchmark run's scenes end and are scored (``protocol.mode``).
#:
#: * ``attempts``: up to ``attempts_per_scene`` grasp attempts per scene, with the optional stops
#:   (the paper's real-robot protocol, Section IV-F).
#: * ``clutter_removal``: VGN's and GIGA's simulated clutter-removal rounds (docs/clutter_removal.md):
#:   every scene is a round that ends when the table is clear, when no grasp is found, or after
#:   :data:`CLUTTER_REMOVAL_MAX_CONSECUTIVE_FAILURES` failed grasps in a row, never on an attempt
#:   budget; reports add the grasp success rate and declutter rate of those rounds
#:   (:func:`ncd_bench.metrics.summarize_clutter_removal`).
ProtocolMode = Literal["attempts", "clutter_removal"]

#: VGN's ``MAX_CONSECUTIVE_FAILURES`` (ethz-asl/vgn and UT-Austin-RPL/GIGA,
#: src/vgn/experiments/clutter_removal.py): a clutter-removal round ends after this many failed
#: grasps in a row.
CLUTTER_REMOVAL_MAX_CONSECUTIVE_FAILURES = 2

#: Why the protocol ended a scene (:attr:`ncd_bench.episode.Episode.stop_reason`, results.jsonl's
#: ``stop_reason``): the table is clear (``protocol.stop_when_clear``), the last attempt executed
#: no grasp (while ``protocol.max_consecutive_failures`` is on), that many failures in a row, or
#: the attempts per scene are used up. When two hold at once, the first of these is the reason.
StopReason = Literal["clear", "no_grasp", "consecutive_failures", "attempts"]


#: The D435i depth model's range of sub-pixel disparity RMS error [px]: 0.05 on well textured
#: surfaces to ~0.19 worst case (the datasheet's 2 % at 2 m); see camera.DepthNoiseConfig.
D435I_SUBPIXEL_RANGE = (0.05, 0.19)


@dataclass(frozen=True)
class RandomizeConfig:
    """Per-scene domain randomization, for training corpora (off when the section is absent).

    Every range is ``[low, high]``, drawn uniformly per scene from a random stream of its own,
    so a task without this section draws exactly the scenes it drew before. Mass and friction
    are drawn per object. MuJoCo takes the larger friction of two touching geoms, and the
    2F-85's pads override theirs (``priority``), so object and table friction change how objects
    slide on the table and on each other, not how the fingers hold them.

    Attributes:
        object_count: Objects per scene ``[min, max]`` (replaces ``objects.count``).
        placement_modes: Placement mode drawn per scene among these (replaces
            ``placement.mode``).
        object_mass_scale: Factor on each object's mass and inertia.
        object_friction: Sliding friction coefficient of each object (default 0.8).
        table_friction: Sliding friction coefficient of the table top (default 0.8).
        depth_subpixel: Sub-pixel disparity RMS error [px] of the depth noise (default 0.08),
            within the D435i model's range.
        depth_dropout: Probability that a valid depth pixel drops out (default 0.002).
    """

    object_count: tuple[int, int] | None = None
    placement_modes: tuple[Literal["pile", "packed"], ...] | None = None
    object_mass_scale: tuple[float, float] | None = None
    object_friction: tuple[float, float] | None = None
    table_friction: tuple[float, float] | None = None
    depth_subpixel: tuple[float, float] | None = None
    depth_dropout: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        for key in ("object_count", "object_mass_scale", "object_friction", "table_friction",
                    "depth_subpixel", "depth_dropout"):  # fmt: skip
            value = getattr(self, key)
            if value is not None:
                _check(value[0] <= value[1], f"randomize.{key}", "needs [low, high], low <= high")
        if self.object_count is not None:
            _check(self.object_count[0] >= 1, "randomize.object_count", "must be >= 1")
        if self.placement_modes is not None:
            _check(len(self.placement_modes) >= 1, "randomize.placement_modes", "must not be empty")
        for key in ("object_mass_scale", "object_friction", "table_friction"):
            value = getattr(self, key)
            if value is not None:
                _check(value[0] > 0, f"randomize.{key}", "must be > 0")
        if self.depth_subpixel is not None:
            lo, hi = D435I_SUBPIXEL_RANGE
            _check(
                lo <= self.depth_subpixel[0] and self.depth_subpixel[1] <= hi,
                "randomize.depth_subpixel",
                f"must lie within the D435i model's {lo}-{hi} px",
            )
        if self.depth_dropout is not None:
            _check(
                0 <= self.depth_dropout[0] and self.depth_dropout[1] <= 0.05,
                "randomize.depth_dropout",
                "must lie within 0-0.05 (a sensor losing more is broken, not noisy)",
            )


@dataclass(frozen=True)
class ProtocolConfig:
    """How many scenes and attempts a benchmark run makes, and how a scene ends.

    Attributes:
        mode: ``attempts`` (the paper's real-robot protocol) or ``clutter_removal`` (VGN's
            rounds; see :data:`ProtocolMode`). ``clutter_removal`` fixes the stop rules, so the
            keys below must say the same: ``max_consecutive_failures`` 2, ``stop_when_clear``
            true, and ``attempts_per_scene`` at least twice the objects per scene (the most a
            round can take, so the budget never ends one; checked by :class:`TaskConfig`).
        scenes: Number of scenes (the paper: 20; a round each in ``clutter_removal``), at most
            ``TEST_SEED_OFFSET`` per split.
        attempts_per_scene: Grasp attempts per scene (the paper: 5).
        max_consecutive_failures: Stop a scene after this many failures in a row, or at an
            attempt that executed no grasp (VGN's rounds); ``0`` disables both rules.
        stop_when_clear: End a scene early when the table is clear.
        seed: Base seed of the scenes (:meth:`scene_seed`).
        split: ``dev`` (scene ``i`` uses ``seed + i``; the seeds used to tune policies) or
            ``test`` (``seed + TEST_SEED_OFFSET + i``; only for the final figures of shipped
            weights, e.g. ``ncd-bench bench TASK --split test``).
    """

    mode: ProtocolMode = "attempts"
    scenes: int = 20
    attempts_per_scene: int = 5
    max_consecutive_failures: int = 0
    stop_when_clear: bool = True
    seed: int = 0
    split: ProtocolSplit = "dev"

    def __post_init__(self) -> None:
        modes = get_args(ProtocolMode)
        # from_dict checks YAML values; this catches a bad value given in code
        _check(self.mode in modes, "protocol.mode", f"must be one of {', '.join(modes)}")
        if self.mode == "clutter_removal":
            limit = CLUTTER_REMOVAL_MAX_CONSECUTIVE_FAILURES
            _check(
                self.max_consecutive_failures == limit,
                "protocol.max_consecutive_failures",
                f"must be {limit} with protocol.mode clutter_removal (VGN's rule: a round ends "
                f"after {limit} failed grasps in a row), got {self.max_consecutive_failures}",
            )
            _check(
                self.stop_when_clear,
                "protocol.stop_when_clear",
                "must be true with protocol.mode clutter_removal (a round ends when the table "
                "is clear)",
            )
        _check(self.scenes >= 1, "protocol.scenes", "must be >= 1")
        _check(
            self.scenes <= TEST_SEED_OFFSET,
            "protocol.scenes",
            f"must be <= {TEST_SEED_OFFSET} (a split holds {TEST_SEED_OFFSET} seeds; more "
            "dev scenes would reach the test split's seeds)",
        )
        _check(self.attempts_per_scene >= 1, "protocol.attempts_per_scene", "must be >= 1")
        _check(
            self.max_consecutive_failures >= 0,
            "protocol.max_consecutive_failures",
            "must be >= 0 (0: off)",
        )
        _check(self.seed >= 0, "protocol.seed", "must be >= 0 (numpy seeds are non-negative)")
        choices = get_args(ProtocolSplit)
        # from_dict checks YAML values; this catches a bad value given in code
        _check(self.split in choices, "protocol.split", f"must be one of {', '.join(choices)}")

    def scene_seed(self, index: int) -> int:
        """Seed of scene ``index`` of this split: the one rule every scene generator uses.

        Raises:
            ConfigError: ``index`` outside ``0 .. TEST_SEED_OFFSET - 1`` (e.g. a ``--scenes``
                override past the split's seeds).
        """
        _check(
            0 <= index < TEST_SEED_OFFSET,
            "protocol.scenes",
            f"scene {index} is outside the {self.split} split's {TEST_SEED_OFFSET} seeds "
            f"(scenes 0-{TEST_SEED_OFFSET - 1})",
        )
        return self.seed + index + (TEST_SEED_OFFSET if self.split == "test" else 0)


@dataclass(frozen=True)
class TaskConfig:
    """A whole task: scene generation, robot, camera, grasp execution and benchmark protocol."""

    name: str = "task"
    description: str = ""
    objects: ObjectsConfig = field(default_factory=ObjectsConfig)
    placement: PlacementConfig = field(default_factory=PlacementConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    randomize: RandomizeConfig | None = None

    def __post_init__(self) -> None:
        if self.protocol.mode == "clutter_removal":
            most = self.max_objects_per_scene()
            # Every success removes an object and two failures in a row end the round, so a
            # round of n objects takes at most 2n attempts (no-grasp attempts included).
            _check(
                self.protocol.attempts_per_scene >= 2 * most,
                "protocol.attempts_per_scene",
                f"must be >= {2 * most} with protocol.mode clutter_removal (twice the "
                f"{most} objects of a scene: the most attempts a round can take, so the budget "
                f"never ends a round before VGN's rules do), got "
                f"{self.protocol.attempts_per_scene}",
            )

    def max_objects_per_scene(self) -> int:
        """The most objects a scene of this task holds (``randomize.object_count`` draws them)."""
        randomize = self.randomize
        if randomize is not None and randomize.object_count is not None:
            return randomize.object_count[1]
        return self.objects.count

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (lists instead of tuples), every key: what run identities
        (``run.json``) and data fingerprints are computed from."""
        return plain_data(dataclasses.asdict(self))

    def replace(self, **changes: Any) -> TaskConfig:
        """A copy with whole sections or top-level fields replaced."""
        return dataclasses.replace(self, **changes)


def load_task(path_or_name: str | Path) -> TaskConfig:
    """Load a task config from a YAML file path or a shipped task name (``pile``, ``smoke``, ...).

    Raises:
        ConfigError: the file is missing, is not valid YAML, or has unknown keys or bad values.
    """
    path = Path(path_or_name)
    # a shipped name wins over a folder of that name in the working directory (an --out)
    if not path.suffix and not path.is_file():
        path = TASKS_DIR / f"{path_or_name}.yaml"
    if not path.is_file():
        shipped = sorted(p.stem for p in TASKS_DIR.glob("*.yaml"))
        raise ConfigError(
            f"task '{path_or_name}' not found: no file {path}; shipped tasks: {', '.join(shipped)}"
        )
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    if raw is None:
        raw = {}
    try:
        task = from_dict(TaskConfig, raw)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    if "name" not in raw:
        task = task.replace(name=path.stem)
    return task


T = TypeVar("T")


def from_dict(cls: type[T], data: Any, path: str = "") -> T:
    """Build dataclass ``cls`` from plain data, rejecting unknown keys and wrong types."""
    if not isinstance(data, dict):
        raise ConfigError(f"{path or 'config'}: expected a mapping, got {type(data).__name__}")
    hints = get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        where = f"{path}.{key}" if path else str(key)
        if key not in names:
            raise ConfigError(f"{where}: unknown key; valid keys: {', '.join(names)}")
        kwargs[key] = _convert(hints[key], value, where)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(str(exc)) from None


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = get_origin(tp)
    args = get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in (a for a in args if a is not type(None)):
            try:
                return _convert(arg, value, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0])
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{where}: {value!r} is not one of {', '.join(map(str, args))}")
        return value
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def _check(ok: bool, where: str, message: str) -> None:
    if not ok:
        raise ConfigError(f"{where}: {message}")


def differing_keys(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys where two plain-data values differ (for "... differ" error messages)."""
    if isinstance(a, dict) and isinstance(b, dict):
        keys = sorted(set(a) | set(b))
        return [d for k in keys for d in differing_keys(a.get(k), b.get(k), f"{prefix}{k}.")]
    return [] if a == b else [prefix.rstrip(".") or "(value)"]


def plain_data(obj: Any) -> Any:
    """Nested dicts/lists/tuples as plain JSON/YAML data (tuples become lists)."""
    if isinstance(obj, dict):
        return {k: plain_data(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain_data(v) for v in obj]
    return obj
