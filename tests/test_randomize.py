"""Per-scene domain randomization (``randomize:``): drawn per seed, applied to physics and camera."""

from __future__ import annotations

import numpy as np
import pytest

from ncd_bench.config import RandomizeConfig, from_dict, load_task
from ncd_bench.exceptions import ConfigError
from ncd_bench.scene import draw_variation, generate_scene

RANDOMIZE = {
    "object_count": [2, 4],
    "placement_modes": ["pile", "packed"],
    "object_mass_scale": [0.5, 2.0],
    "object_friction": [0.4, 1.1],
    "table_friction": [0.3, 1.0],
    "depth_subpixel": [0.05, 0.19],
    "depth_dropout": [0.0, 0.01],
}


def _task():
    smoke = load_task("smoke")
    return smoke.replace(randomize=from_dict(RandomizeConfig, RANDOMIZE, "randomize"))


def test_a_task_without_the_section_draws_nothing_and_says_so_in_its_identity() -> None:
    smoke = load_task("smoke")
    assert smoke.randomize is None
    assert draw_variation(smoke, 7, 31) == {}
    assert smoke.to_dict()["randomize"] is None  # the whole task, the section as null
    assert _task().to_dict()["randomize"] is not None


def test_draws_are_per_seed_reproducible_and_within_the_ranges() -> None:
    task = _task()
    draws = [draw_variation(task, seed, 31) for seed in range(40)]
    assert draws[3] == draw_variation(task, 3, 31)
    assert len({repr(d) for d in draws}) == 40
    counts = {d["object_count"] for d in draws}
    assert counts == {2, 3, 4}
    assert {d["placement_mode"] for d in draws} == {"pile", "packed"}
    for d in draws:
        assert len(d["object_mass_scale"]) == d["object_count"] == len(d["object_friction"])
        assert all(0.5 <= v <= 2.0 for v in d["object_mass_scale"])
        assert 0.3 <= d["table_friction"] <= 1.0 and 0.05 <= d["depth_subpixel"] <= 0.19
    # The count is capped by the pool.
    assert all(draw_variation(task, s, 3)["object_count"] <= 3 for s in range(20))


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("object_count", [5, 3], "low <= high"),
        ("object_count", [0, 3], ">= 1"),
        ("table_friction", [0.0, 1.0], "> 0"),
        ("depth_subpixel", [0.01, 0.1], "D435i"),
        ("depth_dropout", [0.0, 0.3], "0-0.05"),
        ("placement_modes", ["heap"], "not one of"),
    ],
)
def test_bad_ranges_are_rejected_naming_the_key(key: str, value, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        from_dict(RandomizeConfig, {key: value}, "randomize")


def test_a_randomized_scene_has_the_drawn_count_masses_frictions_and_noise() -> None:
    from ncd_bench.wrist_camera import WristCamera

    task = _task()
    seed = next(s for s in range(100) if draw_variation(task, s, 31)["placement_mode"] == "pile")
    scene = generate_scene(task, seed)
    v = scene.variation
    assert v == draw_variation(task, seed, 31)
    assert len(scene.objects) == v["object_count"]
    m = scene.model
    for i, (asset, obj) in enumerate(zip(scene.assets, scene.objects)):
        body = m.body(obj.body).id
        assert m.body_mass[body] == pytest.approx(asset.mass * v["object_mass_scale"][i])
        assert obj.mass == pytest.approx(m.body_mass[body])
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body]
        assert np.allclose(m.geom_friction[geoms, 0], v["object_friction"][i])
    assert m.geom_friction[m.geom("table").id, 0] == pytest.approx(v["table_friction"])
    assert scene.to_dict()["variation"] == v
    with WristCamera(scene, rgb=False) as camera:
        assert camera.noise.subpixel == v["depth_subpixel"]
        assert camera.noise.random_dropout == v["depth_dropout"]
