"""Shared test set-up: headless GL, an asset cache, small hand-built worlds, a training corpus."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from ncd_bench import robot as robot_lib  # noqa: E402
from ncd_bench.config import RobotConfig  # noqa: E402
from ncd_bench.gripper import MAX_WIDTH  # noqa: E402


def light_datagen_config():
    """Datagen settings light enough for tests: the logic, not the density."""
    from ncd_bench.datagen import DatagenConfig
    from ncd_bench.label_config import LabelConfig

    return DatagenConfig(
        ncd_pairs=2000,
        max_points=8000,
        labels=LabelConfig(point_spacing=0.012, views_per_point=3),
        ncd_round=20_000,
        ncd_max_candidates=120_000,
    )


def needs_weights(test):
    """Marks ``test`` to be skipped where the shipped weights are missing (a decorator; the
    import of torch waits for a test module that uses it)."""
    from ncd_bench.models.policy import SHIPPED_WEIGHTS

    return pytest.mark.skipif(
        not SHIPPED_WEIGHTS.is_file(),
        reason=f"no shipped weights at {SHIPPED_WEIGHTS} (make train)",
    )(test)


#: The objects of the model tests' training corpus (:func:`dataset`).
MODEL_TEST_OBJECTS = ("box_gelatin", "box_small", "can_tuna", "foam_brick", "marker")


@pytest.fixture(scope="session")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two light smoke-task training shards of three objects each, made once per test run for
    the model tests (test_network, test_losses, test_train, test_learned_policy, test_ncd_eval,
    test_shard_scenes) and test_mining (which only reads it); test_datagen makes its own."""
    from ncd_bench.config import load_task
    from ncd_bench.datagen import generate_dataset

    base = load_task("smoke")
    task = base.replace(objects=replace(base.objects, names=MODEL_TEST_OBJECTS, count=3))
    out = tmp_path_factory.mktemp("models-data")
    generate_dataset(task, 2, out, progress=False, cfg=light_datagen_config())
    return out


@pytest.fixture(scope="module")
def shard(dataset: Path) -> dict[str, np.ndarray]:
    """The first shard of :func:`dataset`, loaded."""
    from ncd_bench.datagen import load_shard

    return load_shard(dataset / "scene_00000.npz")


#: The third-party assets beside the repository (present in CI and on developer machines).
SHARED_ASSETS = Path(__file__).resolve().parents[1].parent / "shared" / "assets"


@pytest.fixture(scope="session")
def shared_assets() -> Path:
    return SHARED_ASSETS


@pytest.fixture(autouse=True, scope="session")
def _session_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Keep the asset cache of a test run out of the user's home (CI sets NCD_BENCH_CACHE)."""
    if "NCD_BENCH_CACHE" not in os.environ:
        os.environ["NCD_BENCH_CACHE"] = str(tmp_path_factory.mktemp("ncd-cache"))


def box_world(
    half: float = 0.025,
    mass: float = 0.2,
    pos: tuple[float, float, float] | None = None,
    cfg: RobotConfig | None = None,
) -> tuple[mujoco.MjModel, mujoco.MjData, robot_lib.Robot]:
    """The robot over the table with one free box resting on the table top."""
    spec = mujoco.MjSpec.from_file(str(robot_lib.SCENE_XML))
    robot_lib.attach_robot(spec, cfg or RobotConfig())
    body = spec.worldbody.add_body(name="box", pos=list(pos or (0.0, 0.0, half)))
    body.add_freejoint()
    body.add_geom(
        name="box",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[half] * 3,
        mass=mass,
        contype=2,
        conaffinity=7,
        condim=4,
        friction=[0.8, 0.01, 0.0001],
    )
    model = spec.compile()
    data = mujoco.MjData(model)
    robot = robot_lib.Robot.from_model(model)
    robot.set_configuration(data, robot_lib.HOME_Q, width=MAX_WIDTH)
    return model, data, robot


def top_down_pose(position: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    """T_world_tcp with the approach straight down and the closing axis at ``yaw`` in the table plane."""
    approach = np.array([0.0, 0.0, -1.0])
    closing = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([approach, closing, np.cross(approach, closing)])
    T[:3, 3] = position
    return T


def top_down_line(
    robot: robot_lib.Robot,
    data: mujoco.MjData,
    start: np.ndarray,
    goal: np.ndarray,
    q: np.ndarray,
    steps: int = 30,
) -> np.ndarray:
    """Joint path of a straight tcp line from ``start`` to ``goal``, approach pointing down."""
    out = []
    for s in np.linspace(0, 1, steps):
        q = robot.ik(data, top_down_pose(start + s * (goal - start)), q)
        out.append(q)
    return np.array(out)
