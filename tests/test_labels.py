"""Tests for ncd_bench.labels: analytic force-closure / collision grasp labels."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import trimesh

from ncd_bench.collision import grasp_collides
from ncd_bench.force_closure import force_closure_mu
from ncd_bench.grasp import GraspBatch, approach_angle_to_rotation
from ncd_bench.gripper import MAX_WIDTH
from ncd_bench.label_candidates import fibonacci_views
from ncd_bench.label_config import LabelConfig
from ncd_bench.labels import GraspLabels, evaluate_grasps, label_scene, label_scenes
from ncd_bench.mesh_slicing import line_mesh_hits
from ncd_bench.scene_collision import SceneCollider, empty_on_objects, object_closing_counts
from ncd_bench.scene_geometry import SceneGeometry

#: A light label config: the tests need the logic, not the density.
FAST = LabelConfig(point_spacing=0.012, views_per_point=2, collision_spacing=0.003)


# --- helpers ---------------------------------------------------------------------------------


def box(
    extents: tuple[float, float, float], xy: tuple[float, float] = (0.0, 0.0), yaw: float = 0.0
):
    """A box standing on the table (z = 0), rotated by ``yaw`` about z."""
    t = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
    t[:3, 3] = [xy[0], xy[1], extents[2] / 2]
    return trimesh.creation.box(extents=extents, transform=t)


def cylinder(radius: float, height: float, xy: tuple[float, float] = (0.0, 0.0)):
    """An upright cylinder standing on the table."""
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=64)
    m.apply_translation([xy[0], xy[1], height / 2])
    return m


def sphere(radius: float, xy: tuple[float, float]):
    m = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    m.apply_translation([xy[0], xy[1], radius])
    return m


def geometry(*meshes: trimesh.Trimesh) -> SceneGeometry:
    return SceneGeometry(tuple(meshes), tuple(range(len(meshes))))


def grasp(center, approach, closing, width: float, depth: float) -> GraspBatch:
    """One grasp from its centre, approach and closing axes."""
    x = np.asarray(approach, float)
    y = np.asarray(closing, float)
    x, y = x / np.linalg.norm(x), y / np.linalg.norm(y)
    r = np.column_stack([x, y, np.cross(x, y)])
    return GraspBatch.from_rotations([center], r[None], [width], [depth])


def in_plane(approach, angle_deg: float) -> np.ndarray:
    """The closing axis of grasp.py's convention for an approach and an in-plane angle."""
    return approach_angle_to_rotation(np.asarray(approach, float), math.radians(angle_deg))[:, 1]


@pytest.fixture(scope="module")
def three_objects() -> SceneGeometry:
    return geometry(
        box((0.05, 0.04, 0.06), (0.0, 0.0), 0.3),
        cylinder(0.025, 0.1, (0.12, 0.02)),
        sphere(0.03, (-0.02, 0.12)),
    )


@pytest.fixture(scope="module")
def three_labels(three_objects: SceneGeometry) -> GraspLabels:
    return label_scene(three_objects, FAST, np.random.default_rng(7))


# --- force closure ---------------------------------------------------------------------------


def test_force_closure_sign_convention_and_levels() -> None:
    y = np.array([[0.0, 1.0, 0.0]])
    # Box across parallel faces: outward normals point away from the other contact.
    assert force_closure_mu([[0, -1, 0]], [[0, 1, 0]], y)[0] == pytest.approx(0.2)
    # Inward normals (wrong convention) never pass.
    assert force_closure_mu([[0, 1, 0]], [[0, -1, 0]], y)[0] == 0.0
    # A normal 30 deg off the axis needs mu > tan(30 deg) = 0.577 -> level 0.6.
    n = [[0.0, -math.cos(math.radians(30)), math.sin(math.radians(30))]]
    assert force_closure_mu(n, [[0, 1, 0]], y)[0] == pytest.approx(0.6)
    # 60 deg off needs mu > 1.73: fails at every level.
    n = [[0.0, -math.cos(math.radians(60)), math.sin(math.radians(60))]]
    assert force_closure_mu(n, [[0, 1, 0]], y)[0] == 0.0


# --- single grasps against hand-built scenes ------------------------------------------------


def test_centred_horizontal_grasp_on_cylinder_is_force_closure_and_free() -> None:
    g = geometry(cylinder(0.025, 0.1))
    ev = evaluate_grasps(grasp([0, 0, 0.05], [1, 0, 0], [0, 1, 0], 0.06, 0.02), g)
    assert ev.mu[0] == pytest.approx(0.2)
    assert not ev.collision[0] and not ev.empty[0]
    assert ev.object_ids[0] == 0
    assert ev.contact_width[0] == pytest.approx(0.05, abs=1e-3)
    assert ev.success_at(0.2)[0]


def test_box_across_parallel_faces_needs_the_lowest_mu() -> None:
    g = geometry(box((0.1, 0.04, 0.05)))
    ev = evaluate_grasps(grasp([0, 0, 0.035], [0, 0, -1], [0, 1, 0], 0.05, 0.01), g)
    assert ev.mu[0] == pytest.approx(0.2)
    assert not ev.collision[0] and not ev.empty[0]
    assert ev.contact_width[0] == pytest.approx(0.04)


def test_grasp_across_a_box_corner_fails_at_low_mu() -> None:
    g = geometry(box((0.04, 0.04, 0.1)))
    # A horizontal line at 43 deg to the x axis cutting off the (+x, +y) corner: the contact
    # normals are 43 and 47 deg off the closing axis, so mu > tan(47 deg) = 1.07 is needed.
    a = math.radians(43.0)
    closing = np.array([math.cos(a), -math.sin(a), 0.0])
    center = np.array([0.012, 0.012, 0.05])
    ev = evaluate_grasps(grasp(center, [0, 0, -1], closing, 0.04, 0.02), g)
    assert not ev.empty[0]
    assert ev.mu[0] == pytest.approx(1.2)
    assert not ev.force_closure_at(0.8)[0]


def test_palm_through_the_table_collides() -> None:
    g = geometry(box((0.04, 0.04, 0.03)))
    # Horizontal approach with a vertical closing axis on a low box: the palm and approach
    # volumes span +-0.03 m about z = 0.015 and cut the table top.
    bad = grasp([0, 0, 0.015], [1, 0, 0], [0, 0, 1], 0.04, 0.02)
    ev = evaluate_grasps(bad, g)
    assert ev.mu[0] == pytest.approx(0.2)  # the contacts themselves are fine
    assert ev.collision[0]
    assert not ev.success_at(1.2)[0]
    # Raised above the table (the same grasp on a box lifted by 3 cm) it is free.
    lifted = geometry(box((0.04, 0.04, 0.03)).apply_translation([0, 0, 0.03]))
    ok = grasp([0, 0, 0.045], [1, 0, 0], [0, 0, 1], 0.04, 0.02)
    assert not evaluate_grasps(ok, lifted).collision[0]


def test_finger_hitting_a_close_neighbour_collides() -> None:
    g_near = geometry(box((0.04, 0.04, 0.05)), box((0.04, 0.04, 0.05), (0.05, 0.0)))
    g_far = geometry(box((0.04, 0.04, 0.05)), box((0.04, 0.04, 0.05), (0.15, 0.0)))
    top_down = grasp([0, 0, 0.035], [0, 0, -1], [1, 0, 0], 0.05, 0.01)
    near, far = evaluate_grasps(top_down, g_near), evaluate_grasps(top_down, g_far)
    assert near.mu[0] == far.mu[0] == pytest.approx(0.2)
    assert near.collision[0] and not far.collision[0]


def test_grasp_beside_the_objects_is_empty() -> None:
    g = geometry(box((0.04, 0.04, 0.05)))
    ev = evaluate_grasps(grasp([0.2, 0.0, 0.035], [0, 0, -1], [1, 0, 0], 0.05, 0.01), g)
    assert ev.empty[0] and ev.object_ids[0] == -1 and ev.mu[0] == 0
    assert not ev.success_at(1.2)[0]


def test_empty_inputs() -> None:
    ev = evaluate_grasps(GraspBatch(np.zeros((0, 9))), geometry(box((0.04, 0.04, 0.05))))
    assert len(ev) == 0 and ev.success_at(0.4).shape == (0,)
    nothing = SceneGeometry((), ())
    assert len(label_scene(nothing, FAST)) == 0
    assert nothing.collision_points().shape == (0, 3)
    one = grasp([0, 0, 0.035], [0, 0, -1], [1, 0, 0], 0.05, 0.01)
    ev = evaluate_grasps(one.array, nothing)  # a plain (M, 9) array works too
    assert ev.empty[0] and not ev.collision[0]


# --- the exact line / mesh intersection ------------------------------------------------------


@pytest.mark.parametrize(
    "make",
    [
        lambda: trimesh.creation.icosphere(2, 0.04),
        lambda: box((0.05, 0.03, 0.02)),
        lambda: trimesh.creation.annulus(0.02, 0.04, 0.03),
        lambda: trimesh.creation.icosphere(5, 0.04),  # 20k faces: the face-culling path
    ],
)
def test_line_hits_match_trimesh_ray_casting(make) -> None:
    mesh = make()
    rng = np.random.default_rng(0)
    n = 200
    origins = mesh.bounds.mean(axis=0) + rng.uniform(-0.02, 0.02, (n, 3))
    normal = rng.normal(size=(n, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    u, w = (np.stack(a) for a in zip(*(reference_axes_of(v) for v in normal), strict=True))
    angle = rng.uniform(0, np.pi)
    hits = line_mesh_hits(mesh, origins, normal, u, w, [[math.cos(angle), math.sin(angle)]], 1.0)
    direction = math.cos(angle) * u + math.sin(angle) * w
    start = origins - direction  # a ray from 1 m behind covers the whole line
    loc, ray, _ = mesh.ray.intersects_location(start, direction, multiple_hits=True)
    for i in range(n):
        ours = np.sort(hits.t[hits.plane == i])
        theirs = np.sort((loc[ray == i] - origins[i]) @ direction[i])
        assert ours.shape == theirs.shape, f"line {i}: {ours} vs {theirs}"
        np.testing.assert_allclose(ours, theirs, atol=1e-9)


def reference_axes_of(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = approach_angle_to_rotation(v, 0.0)
    return r[:, 1], r[:, 2]


def test_line_through_a_mesh_edge_is_counted_once() -> None:
    # The face centre of a box lies on the diagonal edge shared by its two triangles.
    mesh = box((0.04, 0.04, 0.04))
    hits = line_mesh_hits(
        mesh,
        [[0, 0, 0.02]],
        [[0, 0, 1]],
        [[1, 0, 0]],
        [[0, 1, 0]],
        [[1, 0], [0, 1], [math.sqrt(0.5), math.sqrt(0.5)]],
        1.0,
    )
    for line in range(3):
        assert np.sum(hits.line == line) == 2


# --- label_scene -----------------------------------------------------------------------------


def test_label_scene_gives_many_candidates_with_a_sensible_good_share(three_labels) -> None:
    labels = three_labels
    assert len(labels) > 5000
    assert set(np.unique(labels.object_ids)) == {0, 1, 2}
    assert set(np.unique(labels.mu)) <= {0.0, *np.float32(FAST.mu_levels)}
    fc = labels.force_closure(1.2).mean()
    good = labels.good(1.2).mean()
    assert 0.2 < fc < 1.0
    assert 0.002 < good < 0.5
    assert labels.good(0.2).sum() <= labels.good(0.6).sum() <= labels.good(1.2).sum()
    assert labels.good(0.2).sum() > 0
    # Widths within the stroke; depths from the config; scores are GraspNet's 1.1 - mu.
    assert labels.grasps.widths.max() <= MAX_WIDTH + 1e-12
    assert labels.grasps.widths.min() >= FAST.width_margin
    assert set(np.unique(labels.grasps.depths)) <= set(FAST.depths)
    fcm = labels.mu > 0
    np.testing.assert_allclose(labels.grasps.scores[fcm], 1.1 - labels.mu[fcm], atol=1e-6)
    assert np.all(labels.grasps.scores[~fcm] == 0)


def test_label_scene_box_faces_get_the_lowest_mu() -> None:
    labels = label_scene(geometry(box((0.1, 0.04, 0.05))), FAST, np.random.default_rng(0))
    y = labels.grasps.rotations()[:, :, 1]
    # Closing within 8 deg of straight across the 4 cm faces: alignment > 0.99 > cos(atan(0.2)).
    align = np.abs(y[:, 1])
    across = align > 0.99
    assert across.sum() > 20
    np.testing.assert_allclose(labels.mu[across], 0.2)
    np.testing.assert_allclose(
        labels.grasps.widths[across], 0.04 / align[across] + FAST.width_margin, rtol=1e-9
    )
    assert labels.good(0.2)[across].any()


def test_label_scene_rejects_widths_beyond_the_stroke() -> None:
    cube = geometry(box((0.1, 0.1, 0.1)))
    labels = label_scene(cube, FAST, np.random.default_rng(0))
    assert len(labels) > 0  # cuts across edges and corners still fit
    assert labels.grasps.widths.max() <= MAX_WIDTH + 1e-12
    # With a wider stroke, the face-to-face grasps (0.1 m + margin) appear.
    wide = label_scene(cube, replace(FAST, max_width=0.2), np.random.default_rng(0))
    y = wide.grasps.rotations()[:, :, 1]
    face_to_face = np.abs(y).max(axis=1) > 0.9999
    assert face_to_face.sum() > 10
    assert wide.grasps.widths[face_to_face].min() >= 0.1 + FAST.width_margin - 1e-9


def test_grasps_from_below_collide_with_the_table_and_are_skipped(three_objects, three_labels):
    assert three_labels.grasps.approaches[:, 2].max() <= FAST.max_approach_z + 1e-12
    # Labelled anyway, every steep approach from below has its palm in the table top (at
    # v_z = 0.5 a grasp near the top of the 10 cm cylinder can still clear it).
    one = geometry(three_objects.meshes[1])
    labels = label_scene(one, replace(FAST, max_approach_z=1.0), np.random.default_rng(0))
    from_below = labels.grasps.approaches[:, 2] > 0.7
    assert from_below.sum() > 100
    assert labels.collision[from_below].all()


def test_neighbour_makes_label_grasps_collide() -> None:
    a = box((0.04, 0.04, 0.05))
    rng = np.random.default_rng(3)
    alone = label_scene(geometry(a), FAST, rng)
    y = alone.grasps.rotations()[:, :, 1]
    toward = (np.abs(y[:, 0]) > 0.99) & alone.good(1.2)
    assert toward.sum() > 5
    near = geometry(a, box((0.04, 0.04, 0.05), (0.05, 0.0)))
    ev = evaluate_grasps(alone.grasps[toward], near, FAST)
    assert ev.collision.all()


def test_label_scene_is_deterministic_for_a_seed(three_objects) -> None:
    one = geometry(three_objects.meshes[0])
    a = label_scene(one, FAST, np.random.default_rng(5))
    b = label_scene(one, FAST, np.random.default_rng(5))
    c = label_scene(one, FAST, np.random.default_rng(6))
    np.testing.assert_array_equal(a.grasps.array, b.grasps.array)
    np.testing.assert_array_equal(a.mu, b.mu)
    np.testing.assert_array_equal(a.collision, b.collision)
    assert a.grasps.array.shape != c.grasps.array.shape or not np.array_equal(
        a.grasps.array, c.grasps.array
    )
    # No generator: seeded from the config.
    d = label_scene(one, replace(FAST, seed=5))
    e = label_scene(one, replace(FAST, seed=5))
    np.testing.assert_array_equal(d.grasps.array, e.grasps.array)


def test_fast_collision_and_empty_match_the_exact_functions(three_objects, three_labels) -> None:
    cfg = FAST
    sub = three_labels.grasps[np.random.default_rng(0).choice(len(three_labels), 3000, False)]
    parts = three_objects._collision_parts(
        cfg.collision_spacing, cfg.table_margin, cfg.collision_seed
    )
    points = np.concatenate([*parts.objects, parts.table])
    np.testing.assert_array_equal(
        SceneCollider(parts, 0.0, cfg.spec)(sub), grasp_collides(points, sub, cfg.spec)
    )
    counts = object_closing_counts(parts, sub, cfg.spec)
    np.testing.assert_array_equal(
        empty_on_objects(parts, sub, cfg.spec, cfg.empty_min_points),
        counts.max(axis=1) < cfg.empty_min_points,
    )
    # Per-object closing counts add up to the closing count of all object points.
    from ncd_bench.collision import gsr_counts

    closing = gsr_counts(np.concatenate(parts.objects), sub, cfg.spec).closing
    np.testing.assert_array_equal(counts.sum(axis=1), closing)


def test_evaluate_reproduces_the_labels(three_objects, three_labels) -> None:
    sub = np.random.default_rng(1).choice(len(three_labels), 2000, replace=False)
    ev = evaluate_grasps(three_labels.grasps[sub], three_objects, FAST)
    same = ev.object_ids == three_labels.object_ids[sub]
    assert same.mean() > 0.99
    np.testing.assert_array_equal(ev.mu[same], three_labels.mu[sub][same])
    np.testing.assert_array_equal(ev.collision, three_labels.collision[sub])
    np.testing.assert_array_equal(ev.empty, three_labels.empty[sub])
    np.testing.assert_allclose(
        ev.contact_width[same],
        three_labels.grasps.widths[sub][same] - FAST.width_margin,
        atol=1e-9,
    )


def test_save_load_round_trip(tmp_path, three_labels) -> None:
    path = tmp_path / "labels.npz"
    three_labels.save(path)
    back = GraspLabels.load(path)
    assert len(back) == len(three_labels)
    # GraspBatch re-normalizes the approach on load: equal up to round-off.
    np.testing.assert_allclose(back.grasps.array, three_labels.grasps.array, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(back.grasps.scores, three_labels.grasps.scores)
    np.testing.assert_array_equal(back.object_ids, three_labels.object_ids)
    np.testing.assert_array_equal(back.mu, three_labels.mu)
    np.testing.assert_array_equal(back.collision, three_labels.collision)
    np.testing.assert_array_equal(back.empty, three_labels.empty)
    assert back.mu_levels == three_labels.mu_levels
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a GraspLabels file"):
        GraspLabels.load(tmp_path / "other.npz")


def test_label_scenes_in_processes_matches_in_process() -> None:
    scenes = [geometry(box((0.05, 0.04, 0.03))), geometry(cylinder(0.02, 0.06))]
    cfg = replace(FAST, point_spacing=0.02)
    serial = label_scenes(scenes, cfg, workers=1)
    parallel = label_scenes(scenes, cfg, workers=2)
    for s, p in zip(serial, parallel, strict=True):
        np.testing.assert_array_equal(s.grasps.array, p.grasps.array)
        np.testing.assert_array_equal(s.collision, p.collision)


# --- geometry and config ---------------------------------------------------------------------


def test_collision_points_cover_objects_and_the_table_near_them() -> None:
    g = geometry(box((0.04, 0.04, 0.05)))
    pts = g.collision_points(0.003, table_margin=0.1)
    table = pts[pts[:, 2] == 0.0]
    assert len(table) > 0.9 * (0.24 / 0.003) ** 2 * 0.8  # most of the 0.24 m square footprint
    assert np.abs(table[:, :2]).max() <= 0.12 + 1e-9
    on_box = pts[pts[:, 2] > 1e-6]
    assert len(on_box) > 0.5 * box((0.04, 0.04, 0.05)).area / 0.003**2
    # Deterministic for a seed.
    np.testing.assert_array_equal(pts, g.collision_points(0.003, table_margin=0.1))
    # No holes much bigger than the spacing (the box bottom is covered by table points too).
    from scipy.spatial import cKDTree

    probe = box((0.04, 0.04, 0.05)).sample(2000, seed=0)
    assert cKDTree(pts).query(probe)[0].max() < 2 * 0.003


def test_fibonacci_views_are_unit_and_spread() -> None:
    v = fibonacci_views(300)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0)
    assert abs(v.mean(axis=0)).max() < 0.01


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(point_spacing=0),
        dict(num_views=0),
        dict(mu_levels=(0.4, 0.2)),
        dict(depths=()),
        dict(min_width=0.1),
        dict(views_per_point=0),
        dict(depths=(0.06,)),
    ],
)
def test_bad_config_raises(kwargs) -> None:
    with pytest.raises(ValueError, match="LabelConfig"):
        LabelConfig(**kwargs)


def test_bad_geometry_raises() -> None:
    m = box((0.04, 0.04, 0.05))
    with pytest.raises(ValueError, match="object_ids"):
        SceneGeometry((m,), (0, 1))
    with pytest.raises(ValueError, match="unique"):
        SceneGeometry((m, m), (1, 1))


def test_scene_geometry_collides_is_the_labels_collision(three_objects, three_labels) -> None:
    pick = np.random.default_rng(0).choice(len(three_labels), 400, replace=False)
    flags = three_objects.collides(three_labels.grasps[pick], FAST)
    np.testing.assert_array_equal(flags, np.asarray(three_labels.collision, dtype=bool)[pick])
    assert 0 < flags.sum() < len(flags)
