"""Tests for ncd_bench.collision: the exact GSR collision function C(P, G)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ncd_bench import collision_culling
from ncd_bench.collision import (
    PointIndex,
    empty_grasps,
    grasp_collides,
    grasp_collisions,
    grasp_collisions_torch,
    gsr_counts,
    gsr_counts_grown,
    gsr_counts_torch,
)
from ncd_bench.grasp import GraspBatch, approach_angle_to_rotation
from ncd_bench.gripper import ROBOTIQ_2F85, GripperSpec
from ncd_bench.gsr import grown_gsr

S = ROBOTIQ_2F85
RNG_SEED = 1234


# --- scene helpers ---------------------------------------------------------------------------


def table_points(
    rng: np.random.Generator, n: int = 4000, half: float = 0.3, z: float = 0.0
) -> np.ndarray:
    """Uniform points on the square table ``|x|, |y| <= half`` at height z."""
    return np.column_stack([rng.uniform(-half, half, (n, 2)), np.full(n, z)])


def cylinder_points(
    rng: np.random.Generator,
    radius: float,
    height: float,
    n: int = 3000,
    xy: tuple[float, float] = (0, 0),
) -> np.ndarray:
    """Points on the side and top of an upright cylinder standing on z = 0."""
    n_top = n // 5
    t = rng.uniform(0, 2 * np.pi, n - n_top)
    side = np.column_stack(
        [radius * np.cos(t), radius * np.sin(t), rng.uniform(0, height, n - n_top)]
    )
    t2, r2 = rng.uniform(0, 2 * np.pi, n_top), radius * np.sqrt(rng.uniform(0, 1, n_top))
    top = np.column_stack([r2 * np.cos(t2), r2 * np.sin(t2), np.full(n_top, height)])
    return np.concatenate([side, top]) + [xy[0], xy[1], 0.0]


def box_points(
    rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, n: int = 3000
) -> np.ndarray:
    """Points on the six faces of an axis-aligned box, uniform by area."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    size = hi - lo
    faces = [(axis, side) for axis in range(3) for side in (0, 1)]
    areas = np.array([np.prod(np.delete(size, axis)) for axis, _ in faces])
    counts = rng.multinomial(n, areas / areas.sum())
    out = []
    for (axis, side), k in zip(faces, counts, strict=True):
        p = lo + rng.uniform(0, 1, (k, 3)) * size
        p[:, axis] = hi[axis] if side else lo[axis]
        out.append(p)
    return np.concatenate(out)


def grasp(
    center: list[float], approach: list[float], angle: float, width: float, depth: float
) -> GraspBatch:
    return GraspBatch.from_array([[*center, *approach, angle, width, depth]])


def brute_force(
    points: np.ndarray, grasps: GraspBatch, spec: GripperSpec = S
) -> tuple[np.ndarray, np.ndarray]:
    """Reference counts from the explicit GSR boxes (independent of the fast kernel)."""
    left, right = grasps.finger_boxes(spec)
    inside = (
        left.contains(points)
        | right.contains(points)
        | grasps.palm_boxes(spec).contains(points)
        | grasps.approach_boxes(spec).contains(points)
    )
    return inside.sum(axis=1), grasps.closing_boxes(spec).contains(points).sum(axis=1)


def random_scene(seed: int, n_points: int, m: int) -> tuple[np.ndarray, GraspBatch]:
    """Random clutter-like points (table + boxes) and random grasps around them."""
    rng = np.random.default_rng(seed)
    pts = [table_points(rng, n_points // 2, half=0.25)]
    for _ in range(4):
        lo = np.append(rng.uniform(-0.2, 0.15, 2), 0.0)
        pts.append(box_points(rng, lo, lo + rng.uniform(0.03, 0.1, 3), n_points // 8))
    points = np.concatenate(pts)
    v = rng.normal(size=(m, 3))
    v[:, 2] = -np.abs(v[:, 2])  # mostly from above
    a = np.column_stack(
        [
            points[rng.integers(0, len(points), m)] + rng.normal(0, 0.02, (m, 3)),
            v,
            rng.uniform(-np.pi, np.pi, m),
            rng.uniform(0.0, S.max_width, m),
            rng.uniform(0.01, 0.04, m),
        ]
    )
    return points, GraspBatch.from_array(a)


# --- scenario tests --------------------------------------------------------------------------


def test_cylinder_side_grasp_is_free_and_not_empty() -> None:
    """A 5 cm cylinder grasped from the side at width 0.07: nothing in the GSR, full between."""
    rng = np.random.default_rng(RNG_SEED)
    points = np.concatenate([cylinder_points(rng, radius=0.025, height=0.12), table_points(rng)])
    g = grasp([0, 0, 0.06], [1, 0, 0], 0.0, 0.07, 0.02)  # closing axis = world y
    counts = gsr_counts(points, g)
    assert counts.collisions[0] == 0
    assert counts.closing[0] > 100
    assert not grasp_collides(points, g)[0]
    assert not empty_grasps(points, g)[0]
    # The same grasp closed to 4 cm puts the fingers inside the cylinder.
    assert grasp_collides(points, grasp([0, 0, 0.06], [1, 0, 0], 0.0, 0.04, 0.02))[0]
    # Top-down on the same cylinder, fingers 3 cm down its side: still free of the table.
    top = grasp([0, 0, 0.12 - 0.01], [0, 0, -1], 0.0, 0.07, 0.02)
    assert grasp_collisions(points, top)[0] == 0


def test_finger_through_box_collides() -> None:
    rng = np.random.default_rng(RNG_SEED)
    box = box_points(rng, [0.0, 0.02, 0.0], [0.1, 0.1, 0.1])  # face at y = 0.02
    # Width 0.06 puts the right finger (+y) at y in [0.03, 0.04]: inside the box volume,
    # crossing its faces at x = 0 (front) only if the finger spans it: x in [d - L, d].
    g = grasp([0.01, 0.0, 0.05], [1, 0, 0], 0.0, 0.06, 0.02)
    n = grasp_collisions(box, g)[0]
    assert n > 0
    assert n == brute_force(box, g)[0][0]
    # Move the grasp 8 cm away along -y: fingers clear of the box, the GSR is empty.
    assert grasp_collisions(box, grasp([0.01, -0.08, 0.05], [1, 0, 0], 0.0, 0.06, 0.02))[0] == 0


def test_palm_hits_table_edge() -> None:
    """Pinching the table's edge too deep: the fingers pass above/below, the palm hits the edge."""
    rng = np.random.default_rng(RNG_SEED)
    points = table_points(rng, n=20000)  # |x|, |y| <= 0.3 at z = 0; edge x = -0.3 faces -x
    d = 0.02

    def pinch(x_center: float) -> GraspBatch:
        # Approach +x towards the edge, closing axis vertical (phi = pi/2 -> y = world z),
        # centre 1 mm above the table: the table passes between the fingers.
        return grasp([x_center, 0.0, 0.001], [1, 0, 0], np.pi / 2, 0.05, d)

    palm_x = S.finger_length - d + S.base_depth / 2  # palm centre this far behind the centre
    hit = pinch(-0.3 + palm_x)  # the edge lies in the palm volume
    n = grasp_collisions(points, hit)[0]
    assert n > 0
    assert n == brute_force(points, hit)[0][0]
    assert n == hit.palm_boxes().contains(points).sum()  # only the palm is hit
    # Edge between the fingers, palm still in front of it: no collision, and not empty.
    shallow = pinch(-0.3 + (S.finger_length - d) / 2)
    assert grasp_collisions(points, shallow)[0] == 0
    assert not empty_grasps(points, shallow)[0]


def test_top_down_palm_and_fingers_hit_table() -> None:
    rng = np.random.default_rng(RNG_SEED)
    points = table_points(rng)
    # Top-down with the fingertips 5 mm above the table: free. Lower the grasp 3 cm: the
    # fingers and then the palm enter the table.
    free = grasp([0, 0, 0.02 + 0.005], [0, 0, -1], 0.3, 0.06, 0.02)
    assert grasp_collisions(points, free)[0] == 0
    low = grasp([0, 0, 0.02 - S.finger_length - 0.005], [0, 0, -1], 0.3, 0.06, 0.02)
    assert grasp_collisions(points, low)[0] > 0
    assert low.palm_boxes().contains(points).sum() > 0


def test_approach_volume_hit() -> None:
    """A shelf above a top-down grasp blocks the straight approach from the pre-grasp pose."""
    rng = np.random.default_rng(RNG_SEED)
    obj = cylinder_points(rng, 0.025, 0.1)
    g = grasp([0, 0, 0.09], [0, 0, -1], 0.0, 0.07, 0.02)
    assert grasp_collisions(obj, g)[0] == 0
    tip_z = 0.09 - 0.02
    shelf_z = tip_z + S.finger_length + S.base_depth + S.approach_distance / 2
    shelf = table_points(rng, 3000, half=0.1, z=shelf_z)
    assert grasp_collisions(np.concatenate([obj, shelf]), g)[0] > 0
    assert g.approach_boxes().contains(shelf).sum() == grasp_collisions(shelf, g)[0]
    # A shelf beyond the pre-grasp stand-off does not count.
    high = table_points(rng, 3000, half=0.1, z=shelf_z + S.approach_distance)
    assert grasp_collisions(np.concatenate([obj, high]), g)[0] == 0


def test_empty_grasp_detection() -> None:
    rng = np.random.default_rng(RNG_SEED)
    points = cylinder_points(rng, 0.025, 0.1)
    g = GraspBatch.concatenate(
        [
            grasp([0, 0, 0.05], [1, 0, 0], 0.0, 0.07, 0.02),  # around the cylinder
            grasp([0.3, 0.3, 0.05], [1, 0, 0], 0.0, 0.07, 0.02),  # in the air
        ]
    )
    np.testing.assert_array_equal(empty_grasps(points, g), [False, True])
    closing = gsr_counts(points, g).closing
    assert closing[1] == 0
    np.testing.assert_array_equal(
        empty_grasps(points, g, min_points=int(closing[0]) + 1), [True, True]
    )


def test_threshold_semantics() -> None:
    points, grasps = random_scene(3, 2000, 50)
    n = grasp_collisions(points, grasps)
    assert (n == 0).any() and (n > 5).any()
    np.testing.assert_array_equal(grasp_collides(points, grasps), n > 0)
    np.testing.assert_array_equal(grasp_collides(points, grasps, threshold=5), n > 5)


# --- exactness: all paths equal a brute-force reference ---------------------------------------


@pytest.mark.parametrize(("seed", "n_points", "m"), [(0, 2500, 200), (1, 5000, 100), (2, 500, 40)])
def test_paths_equal_brute_force(seed: int, n_points: int, m: int) -> None:
    points, grasps = random_scene(seed, n_points, m)
    ref_gsr, ref_closing = brute_force(points, grasps)
    assert ref_gsr.sum() > 0 and ref_closing.sum() > 0  # the scene exercises both regions
    for method in ("culled", "dense", "auto"):
        counts = gsr_counts(points, grasps, method=method)
        np.testing.assert_array_equal(counts.collisions, ref_gsr, err_msg=method)
        np.testing.assert_array_equal(counts.closing, ref_closing, err_msg=method)
    t_points, t_grasps = torch.from_numpy(points), torch.from_numpy(grasps.to_array())
    for method in ("culled", "dense"):
        coll, clos = gsr_counts_torch(t_points, t_grasps, method=method)
        assert coll.dtype == torch.int64
        np.testing.assert_array_equal(coll.numpy(), ref_gsr, err_msg=method)
        np.testing.assert_array_equal(clos.numpy(), ref_closing, err_msg=method)
    np.testing.assert_array_equal(grasp_collisions_torch(t_points, t_grasps).numpy(), ref_gsr)


@pytest.mark.parametrize("seed", [0, 1])
def test_counts_of_several_growths_in_one_pass_equal_one_call_each(seed: int) -> None:
    # Widths below 2 g (closing region gone when grown) and shrinking included.
    points, grasps = random_scene(seed, 4000, 150)
    grows = (-0.004, -0.001, 0.0, 0.002, 0.03)
    index = PointIndex(points)
    for method in ("culled", "dense"):
        got = gsr_counts_grown(
            index if method == "culled" else points, grasps, grows, method=method
        )
        assert got.collisions.shape == got.closing.shape == (len(grasps), len(grows))
        for k, g in enumerate(grows):
            want = gsr_counts(points, *grown_gsr(grasps, ROBOTIQ_2F85, g), method=method)
            np.testing.assert_array_equal(got.collisions[:, k], want.collisions, err_msg=f"{g}")
            np.testing.assert_array_equal(got.closing[:, k], want.closing, err_msg=f"{g}")
        assert got.collisions[:, 1:].sum() > 0 and got.closing.sum() > 0
    empty = gsr_counts_grown(np.zeros((0, 3)), grasps, grows)
    assert empty.collisions.shape == (len(grasps), len(grows)) and not empty.collisions.any()
    with pytest.raises(ValueError, match="grows"):
        gsr_counts_grown(points, grasps, ())
    with pytest.raises(ValueError, match="grows"):
        gsr_counts_grown(points, grasps, (float("nan"),))


def test_dense_grasp_clusters_and_long_candidate_lists() -> None:
    """Many grasps at one spot (full 32-grasp tiles, > 1024 candidates per tile)."""
    rng = np.random.default_rng(5)
    points = rng.uniform(-0.1, 0.1, (8000, 3))
    a = np.column_stack(
        [
            rng.normal(0, 0.01, (200, 3)),
            rng.normal(size=(200, 3)),
            rng.uniform(-np.pi, np.pi, 200),
            rng.uniform(0, 0.085, 200),
            rng.uniform(0.01, 0.04, 200),
        ]
    )
    grasps = GraspBatch.from_array(a)
    ref = brute_force(points, grasps)
    counts = gsr_counts(points, grasps, method="culled")
    np.testing.assert_array_equal(counts.collisions, ref[0])
    np.testing.assert_array_equal(counts.closing, ref[1])


def test_torch_float32_inputs_and_custom_spec() -> None:
    points, grasps = random_scene(4, 1500, 60)
    spec = GripperSpec(finger_width=0.015, height=0.03, approach_distance=0.05)
    ref = brute_force(
        points.astype(np.float32).astype(np.float64),
        GraspBatch.from_array(grasps.to_array().astype(np.float32)),
        spec,
    )
    coll, clos = gsr_counts_torch(
        torch.from_numpy(points).float(), torch.from_numpy(grasps.to_array()).float(), spec
    )
    np.testing.assert_array_equal(coll.numpy(), ref[0])
    np.testing.assert_array_equal(clos.numpy(), ref[1])


def test_rotations_used_by_collision_follow_the_convention() -> None:
    """A grasp built from a rotation matrix tests the region in that frame."""
    r = approach_angle_to_rotation([0.0, 0.6, -0.8], 1.1)
    g = GraspBatch.from_rotations([[0.0, 0.0, 0.1]], r[None], [0.05], [0.02])
    local = np.array(
        [[0.02 - 0.01, 0.03, 0.0], [0.0, 0.0, 0.0], [-0.1, 0.0, 0.0], [-0.1, 0.0, 0.011]]
    )
    world = local @ r.T + [0.0, 0.0, 0.1]
    # In the right finger, in the closing region, in the sweep, above the slab.
    np.testing.assert_array_equal(
        [grasp_collisions(world[i : i + 1], g)[0] for i in range(4)], [1, 0, 1, 0]
    )
    assert gsr_counts(world, g).closing[0] == 1


# --- input validation ------------------------------------------------------------------------


def test_bad_inputs_raise() -> None:
    g = grasp([0, 0, 0], [1, 0, 0], 0.0, 0.05, 0.02)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        grasp_collisions(np.zeros((5, 2)), g)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        grasp_collisions(np.zeros(3), g)
    bad = np.zeros((4, 3))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        grasp_collisions(bad, g)
    with pytest.raises(ValueError):
        grasp_collisions(np.zeros((4, 3)), np.zeros((2, 8)))
    with pytest.raises(ValueError, match="method"):
        gsr_counts(np.zeros((4, 3)), g, method="fast")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="NaN"):
        grasp_collisions_torch(torch.full((3, 3), float("nan")), torch.from_numpy(g.to_array()))
    with pytest.raises(ValueError, match="grasps_array"):
        grasp_collisions_torch(torch.zeros(3, 3), torch.zeros(2, 8))
    with pytest.raises(ValueError):
        grasp_collisions_torch(torch.zeros(3, 3), torch.zeros(1, 9))  # zero-length v


def test_empty_inputs() -> None:
    g = grasp([0, 0, 0], [1, 0, 0], 0.0, 0.05, 0.02)
    np.testing.assert_array_equal(grasp_collisions(np.zeros((0, 3)), g), [0])
    assert grasp_collisions(np.zeros((10, 3)), GraspBatch.from_array(np.zeros((0, 9)))).shape == (
        0,
    )
    assert grasp_collisions_torch(torch.zeros(0, 3), torch.from_numpy(g.to_array())).tolist() == [0]
    # Plain (M, 9) arrays are accepted as well as GraspBatch.
    np.testing.assert_array_equal(
        grasp_collisions(np.zeros((1, 3)), g.to_array()), grasp_collisions(np.zeros((1, 3)), g)
    )


# --- exactness of the culling on adversarial inputs ------------------------------------------

#: A gripper whose GSR half extents are powers of two: on axis-aligned grasps with dyadic
#: centres every grasp-frame coordinate of a dyadic point is computed exactly (in any order of
#: evaluation), so points can sit exactly on the GSR faces.
DYADIC = GripperSpec(
    finger_width=1 / 64, height=1 / 32, finger_length=1 / 16, base_depth=1 / 16,
    approach_distance=1 / 8,
)  # fmt: skip
#: Widths with w/2 + w_f a power of two (the first closes the region between the fingers).
DYADIC_WIDTHS = (0.0, 1 / 32, 3 / 32, 7 / 32, 8 - 1 / 32)
AXES = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))


def local_reference(
    local: np.ndarray, widths: np.ndarray, depths: np.ndarray, spec: GripperSpec
) -> tuple[np.ndarray, np.ndarray]:
    """Counts from the GSR inequalities evaluated on known grasp-frame coordinates (M, N, 3)."""
    x, y, z = local[..., 0], np.abs(local[..., 1]), np.abs(local[..., 2])
    d, half_w = depths[:, None], widths[:, None] / 2
    slab = z < spec.height / 2
    tip_side = (x > d - spec.finger_length) & (x <= d)
    closing = slab & tip_side & (y < half_w)
    outer = (
        slab
        & (y <= half_w + spec.finger_width)
        & (x >= d - spec.finger_length - spec.base_depth - spec.approach_distance)
        & (x <= d)
    )
    return (outer & ~closing).sum(axis=1), closing.sum(axis=1)


def face_coordinates(
    width: float, depth: float, spec: GripperSpec, eps: float, on_faces: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grasp-frame x, y, z values on every GSR / closing-region face (unless ``on_faces`` is
    False), +-eps off them and midway between them."""
    x_faces = depth - np.array(
        [spec.finger_length + spec.base_depth + spec.approach_distance,
         spec.finger_length + spec.base_depth, spec.finger_length, 0.0]
    )  # fmt: skip
    y_faces = np.array([width / 2, width / 2 + spec.finger_width])
    y_faces = np.concatenate([y_faces, -y_faces])
    z_faces = np.array([spec.height / 2, -spec.height / 2])

    def around(faces: np.ndarray) -> np.ndarray:
        mid = (faces[:, None] + faces[None, :])[np.triu_indices(len(faces), 1)] / 2
        near = [faces - eps, faces + eps, mid] + ([faces] if on_faces else [])
        return np.unique(np.concatenate(near))

    return around(x_faces), around(y_faces), np.append(around(z_faces), 0.0)


def grid(xs: np.ndarray, ys: np.ndarray, zs: np.ndarray) -> np.ndarray:
    return np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1).reshape(-1, 3)


def assert_all_paths(
    points: np.ndarray, grasps: GraspBatch, spec: GripperSpec, expected: tuple | None
) -> None:
    """Culled, dense and auto agree within NumPy and within torch, and equal ``expected``.

    Without ``expected`` (points within round-off of a face) each library's paths must agree
    with its dense path: culling never changes what the float64 evaluation counts (NumPy and
    torch may round such points differently). The paths run on the raw points and on a
    :class:`PointIndex` of them.
    """
    t_points, t_grasps = torch.from_numpy(points), torch.from_numpy(grasps.to_array())
    index = PointIndex(points)
    numpy_paths = {
        m: gsr_counts(points, grasps, spec, method=m) for m in ("culled", "dense", "auto")
    }
    numpy_paths |= {
        f"index {m}": gsr_counts(index, grasps, spec, method=m) for m in ("culled", "auto")
    }
    torch_paths = {
        m: tuple(c.numpy() for c in gsr_counts_torch(t_points, t_grasps, spec, method=m))
        for m in ("culled", "dense")
    }
    torch_paths["index culled"] = tuple(
        c.numpy() for c in gsr_counts_torch(index, t_grasps, spec, method="culled")
    )
    for lib, results in (("numpy", numpy_paths), ("torch", torch_paths)):
        ref = expected if expected is not None else results["dense"]
        for method, (coll, clos) in results.items():
            np.testing.assert_array_equal(coll, ref[0], err_msg=f"{lib} {method}")
            np.testing.assert_array_equal(clos, ref[1], err_msg=f"{lib} {method}")


def test_culling_exact_for_points_on_faces() -> None:
    """Points exactly on, just inside and just outside every face, exact arithmetic throughout.

    Axis-aligned grasps (all six approach directions) of the dyadic gripper at dyadic centres,
    every width from 0 to 8 m, each with the grid of its face coordinates (+-2^-20 m) and
    dyadic clutter; the patch boxes of the culling then touch the GSR faces exactly.
    """
    rng = np.random.default_rng(7)
    rows, local_sets = [], []
    for i, (axis, width) in enumerate((a, w) for a in AXES for w in DYADIC_WIDTHS):
        center = np.array([(i % 5) / 16, (i // 5) / 16 - 0.25, (i % 3) / 32])
        depth = (1 + i % 3) / 32
        rows.append([*center, *axis, 0.0, width, depth])
        local_sets.append(grid(*face_coordinates(width, depth, DYADIC, 2.0**-20)))
    grasps = GraspBatch.from_array(rows)
    r = grasps.rotations()
    assert set(np.unique(r)) <= {-1.0, 0.0, 1.0}  # exact frames
    world = [loc @ r[k].T + grasps.centers[k] for k, loc in enumerate(local_sets)]
    clutter = np.round(rng.uniform(-0.5, 0.5, (4000, 3)) * 4096) / 4096  # dyadic
    points = np.concatenate([*world, clutter])
    # Exact grasp-frame coordinates of every point for every grasp (a signed permutation).
    local = np.einsum("mji,mnj->mni", r, points[None] - grasps.centers[:, None, :])
    expected = local_reference(local, grasps.widths, grasps.depths, DYADIC)
    assert expected[0].min() > 0 and expected[1][grasps.widths > 0].min() > 0
    assert_all_paths(points, grasps, DYADIC, expected)


def test_culling_exact_near_faces_random_frames() -> None:
    """Random frames, extreme widths: points 1e-9 m off every face count as the inequalities say,
    points exactly on a face (within round-off of it) count the same on every path."""
    rng = np.random.default_rng(11)
    spec = GripperSpec(finger_width=0.003, height=0.004, approach_distance=0.3)
    widths = np.array([0.0, 1e-6, 0.002, 0.05, 0.085, 1.5, 20.0])
    m = len(widths)
    a = np.column_stack(
        [
            rng.uniform(-0.2, 0.2, (m, 3)),
            rng.normal(size=(m, 3)),
            rng.uniform(-np.pi, np.pi, m),
            widths,
            rng.uniform(-0.01, 0.05, m),
        ]
    )
    grasps = GraspBatch.from_array(a)
    r = grasps.rotations()
    near, on = [], []
    for k in range(m):
        xs, ys, zs = face_coordinates(widths[k], grasps.depths[k], spec, 1e-9, on_faces=False)
        sel = rng.random(len(xs) * len(ys) * len(zs)) < 0.5
        near.append(grid(xs, ys, zs)[sel] @ r[k].T + grasps.centers[k])
        xs, ys, zs = face_coordinates(widths[k], grasps.depths[k], spec, 0.0)
        on.append(grid(xs, ys, zs) @ r[k].T + grasps.centers[k])
    near_points = np.concatenate(near)
    far = rng.normal(size=(500, 3)) * 1e3  # far away from everything
    points = np.concatenate([near_points, far])
    # Reference from the construction: only each grasp's own grid is near its faces; the
    # other points are classified with a margin far above round-off.
    local = np.einsum("mji,mnj->mni", r, points[None] - grasps.centers[:, None, :])
    assert_all_paths(points, grasps, spec, local_reference(local, widths, grasps.depths, spec))
    # Exactly on the faces: the paths agree with each other (the same float64 evaluation),
    # for the whole batch and for each grasp alone (the smallest kernel jobs).
    on_points = np.concatenate([np.concatenate(on), far])
    assert_all_paths(on_points, grasps, spec, None)
    for k in range(m):
        assert_all_paths(on_points, grasps[k : k + 1], spec, None)


@pytest.mark.parametrize("offset", [1e6, 1e16])
def test_culling_exact_far_from_the_origin(offset: float) -> None:
    """A scene far from the world origin: margins grow with the coordinates' magnitude (at 1e16
    float64 cannot resolve the gripper, but culled and dense still count the same)."""
    points, grasps = random_scene(8, 3000, 40)
    shifted = GraspBatch.from_array(grasps.to_array() + np.r_[offset, -offset, offset, [0] * 6])
    far_points = points + [offset, -offset, offset]
    near_origin = np.random.default_rng(8).uniform(-0.2, 0.2, (500, 3))
    assert_all_paths(np.concatenate([far_points, near_origin]), shifted, S, None)
    if offset < 1e10:  # still resolvable: compare with the box reference too
        ref = brute_force(far_points, shifted)
        counts = gsr_counts(far_points, shifted, method="culled")
        np.testing.assert_array_equal(counts.collisions, ref[0])
        np.testing.assert_array_equal(counts.closing, ref[1])


def test_culling_keeps_isolated_gsr_corners() -> None:
    """Lone points at the corners of each GSR box (on its bounding sphere), each its own patch.

    The tightest case of the sphere tests: a corner 1e-9 m inside the box counts, one just
    outside the slab does not, for grasps of every width far apart from each other.
    """
    rng = np.random.default_rng(3)
    widths = np.array([0.0, 0.01, 0.085, 0.5, 4.0])
    m = len(widths)
    a = np.column_stack(
        [
            np.arange(m)[:, None] * [1.0, 0.5, -0.25] + rng.uniform(-0.01, 0.01, (m, 3)),
            rng.normal(size=(m, 3)),
            rng.uniform(-np.pi, np.pi, m),
            widths,
            rng.uniform(0.0, 0.04, m),
        ]
    )
    grasps = GraspBatch.from_array(a)
    r = grasps.rotations()
    span = S.finger_length + S.base_depth + S.approach_distance
    eps = 1e-9
    corners = []
    for k in range(m):
        xs = grasps.depths[k] - np.array([span - eps, eps])
        ys = np.array([-1.0, 1.0]) * (widths[k] / 2 + S.finger_width - eps)
        zs = np.array([-1.0, 1.0, -1.0, 1.0]) * S.height / 2 + np.array([eps, -eps, -eps, eps])
        corners.append(grid(xs, ys, zs) @ r[k].T + grasps.centers[k])
    points = np.concatenate(corners)
    local = np.einsum("mji,mnj->mni", r, points[None] - grasps.centers[:, None, :])
    expected = local_reference(local, widths, grasps.depths, S)
    np.testing.assert_array_equal(expected[0], 8)  # the 8 corners just inside the slab
    assert_all_paths(points, grasps, S, expected)


# --- PointIndex: the per-cloud work done once --------------------------------------------------


def test_point_index_equals_raw_points() -> None:
    """One index serves several grasp batches and specs with exactly the raw-points counts."""
    points, grasps = random_scene(7, 6000, 400)
    index = PointIndex(points)
    assert len(index) == len(points)
    np.testing.assert_array_equal(index.points, points)
    spec = GripperSpec(finger_width=0.015, height=0.03, approach_distance=0.05)
    batches = [(grasps, S), (grasps[:37], S), (grasps[100:], spec)]
    for g, sp in batches:
        ref = brute_force(points, g, sp)
        for method in ("culled", "dense", "auto"):
            raw = gsr_counts(points, g, sp, method=method)
            ind = gsr_counts(index, g, sp, method=method)
            for a, b, r in zip(raw, ind, ref, strict=True):
                np.testing.assert_array_equal(a, r, err_msg=method)
                np.testing.assert_array_equal(b, r, err_msg=method)
        np.testing.assert_array_equal(grasp_collisions(index, g, sp), ref[0])
        np.testing.assert_array_equal(grasp_collides(index, g, sp), ref[0] > 0)
        np.testing.assert_array_equal(grasp_collides(index, g, sp, threshold=3), ref[0] > 3)
        np.testing.assert_array_equal(empty_grasps(index, g, sp), empty_grasps(points, g, sp))
        t_g = torch.from_numpy(g.to_array())
        coll, clos = gsr_counts_torch(index, t_g, sp)
        np.testing.assert_array_equal(coll.numpy(), ref[0])
        np.testing.assert_array_equal(clos.numpy(), ref[1])
        np.testing.assert_array_equal(grasp_collisions_torch(index, t_g, sp).numpy(), ref[0])
    # (M, 9) arrays work with an index too.
    np.testing.assert_array_equal(
        grasp_collisions(index, grasps.to_array()), grasp_collisions(points, grasps)
    )


def test_point_index_empty_cloud_and_grasps_outside_the_cloud() -> None:
    g = GraspBatch.from_array(random_scene(8, 800, 50)[1].to_array())
    empty = PointIndex(np.zeros((0, 3)))
    assert len(empty) == 0
    for method in ("culled", "dense", "auto"):
        counts = gsr_counts(empty, g, method=method)
        np.testing.assert_array_equal(counts.collisions, np.zeros(len(g), np.int64))
        np.testing.assert_array_equal(counts.closing, np.zeros(len(g), np.int64))
    np.testing.assert_array_equal(empty_grasps(empty, g), np.ones(len(g), bool))
    assert grasp_collisions_torch(empty, torch.from_numpy(g.to_array())).tolist() == [0] * len(g)
    # No grasps at all.
    points, _ = random_scene(8, 800, 1)
    index = PointIndex(points)
    none = GraspBatch.from_array(np.zeros((0, 9)))
    assert grasp_collisions(index, none).shape == (0,)
    assert grasp_collisions_torch(index, torch.zeros(0, 9, dtype=torch.float64)).shape == (0,)
    # Grasps far outside the cloud (no candidate patch at all), mixed with ones inside it.
    far = g.to_array().copy()
    far[::2, :3] += [5.0, -3.0, 2.0]
    for method in ("culled", "auto"):
        raw = gsr_counts(points, far, method=method)
        ind = gsr_counts(index, far, method=method)
        np.testing.assert_array_equal(ind.collisions, raw.collisions)
        np.testing.assert_array_equal(ind.closing, raw.closing)
        np.testing.assert_array_equal(ind.collisions[::2], 0)
    assert gsr_counts(index, far).collisions[1::2].sum() > 0


def test_point_index_copies_and_validates_the_points() -> None:
    points, grasps = random_scene(9, 2000, 80)
    before = grasp_collisions(points, grasps)
    index = PointIndex(points)
    points[:] = 0.0  # the caller's array changes; the index keeps its own copy
    np.testing.assert_array_equal(grasp_collisions(index, grasps), before)
    with pytest.raises(ValueError):
        index.points[0, 0] = 1.0  # read-only
    assert "PointIndex(2000 points" in repr(index)
    # float32 and list inputs are converted like raw points.
    small = random_scene(9, 300, 1)[0]
    np.testing.assert_array_equal(
        PointIndex(small.tolist()).points, PointIndex(small.astype(np.float64)).points
    )
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        PointIndex(np.zeros((5, 2)))
    bad = np.zeros((4, 3))
    bad[1, 2] = np.inf
    with pytest.raises(ValueError, match="NaN"):
        PointIndex(bad)


@pytest.mark.parametrize(("n_points", "n_balls"), [(300, 5), (5000, 37), (60000, 101)])
def test_ball_patches_is_conservative(n_points: int, n_balls: int) -> None:
    """The float32 ball test keeps every patch whose sphere meets a ball, and little else.

    The sizes cover one and several BLAS products per chunk (patch counts below and above
    ``_BLAS_ITEM_MACS / 96``) and ball counts that do not fill the last product.
    """
    rng = np.random.default_rng(n_points)
    points = rng.uniform(-0.5, 0.5, (n_points, 3)) * [1.0, 1.0, 0.2]
    cloud = PointIndex(points).culling
    assert cloud is not None
    patches = cloud.patches
    centers = rng.uniform(-0.6, 0.6, (n_balls, 3))
    radii = rng.uniform(0.0, 0.15, n_balls)
    slack = 1e-6
    cand, start = collision_culling._ball_patches(patches, centers, radii, slack)
    dist = np.linalg.norm(centers[:, None, :] - patches.centers.T[None], axis=2)
    reach = radii[:, None] + patches.radii[None] + slack
    for i in range(n_balls):
        got = np.zeros(len(patches.radii), bool)
        got[cand[start[i] : start[i + 1]]] = True
        assert got[dist[i] <= reach[i]].all()  # conservative
        assert (dist[i][got] <= reach[i][got] + 1e-3).all()  # and not much more


def random_grasps(rng: np.random.Generator, m: int, spread: float) -> GraspBatch:
    """M grasps with centres in a cube of half-size ``spread``, any approach and angle."""
    rows = np.column_stack(
        [
            rng.uniform(-spread, spread, (m, 3)),
            rng.normal(size=(m, 3)),
            rng.uniform(-np.pi, np.pi, m),
            rng.uniform(0.0, 0.085, m),
            rng.uniform(0.01, 0.04, m),
        ]
    )
    return GraspBatch.from_array(rows)


def test_housing_counts_points_of_the_palm_box_only() -> None:
    from ncd_bench.collision import housing_collisions
    from ncd_bench.gripper import HOUSING_LENGTH, PALM_HALF_Y, PALM_HALF_Z

    grasps = random_grasps(np.random.default_rng(5), 6, 0.2)
    r = grasps.rotations()
    face = grasps.depths - ROBOTIQ_2F85.finger_length
    # In each grasp's frame: the 8 corners of the housing box, 0.1 mm inside; then the front
    # four moved just in front of the palm face and the back four just above / below the box.
    signs = np.array([[sx, sy, sz] for sx in (0, 1) for sy in (-1, 1) for sz in (-1, 1)])
    for k in range(len(grasps)):
        local_in = np.column_stack(
            [
                np.where(signs[:, 0] == 0, face[k] - 1e-4, face[k] - HOUSING_LENGTH + 1e-4),
                signs[:, 1] * (PALM_HALF_Y - 1e-4),
                signs[:, 2] * (PALM_HALF_Z - 1e-4),
            ]
        )
        local_out = local_in.copy()
        local_out[:4, 0] = face[k] + 1e-4
        local_out[4:, 2] = signs[4:, 2] * (PALM_HALF_Z + 1e-4)
        world = np.concatenate([local_in, local_out]) @ r[k].T + grasps.centers[k]
        assert housing_collisions(world, grasps[k : k + 1])[0] == len(local_in), k
    assert housing_collisions(np.zeros((0, 3)), grasps).tolist() == [0] * 6


def test_housing_region_is_the_palm_box_and_grows_by_the_margin() -> None:
    from ncd_bench.collision import housing_collisions, region_collides
    from ncd_bench.gripper import HOUSING_LENGTH, PALM_HALF_Y, PALM_HALF_Z

    rng = np.random.default_rng(11)
    grasps = random_grasps(rng, 40, 0.05)
    points = rng.uniform(-0.25, 0.25, (300, 3))
    r, face = grasps.rotations(), grasps.depths - ROBOTIQ_2F85.finger_length
    local = (
        np.einsum("nj,mjk->mnk", points, r) - np.einsum("mj,mjk->mk", grasps.centers, r)[:, None, :]
    )

    def brute(grow: float) -> np.ndarray:
        x = local[..., 0] - face[:, None]
        inside = (x <= grow) & (x >= -HOUSING_LENGTH - grow)
        inside &= np.abs(local[..., 1]) <= PALM_HALF_Y + grow
        inside &= np.abs(local[..., 2]) < PALM_HALF_Z + grow
        return inside.sum(axis=1)

    assert np.array_equal(housing_collisions(points, grasps), brute(0.0))
    assert brute(0.0).sum() > 0
    gsr = grasp_collides(points, grasps)
    for grow in (-0.002, 0.0, 0.002):
        body = region_collides(points, grasps, "body", grow=grow)
        gsr_g = grasp_collides(points, *grown_gsr(grasps, ROBOTIQ_2F85, grow))
        assert np.array_equal(body, gsr_g | (brute(grow) > 0)), grow
    assert np.array_equal(region_collides(points, grasps, "gsr"), gsr)
    assert (region_collides(points, grasps, "body") & ~gsr).any()  # the housing adds some
    with pytest.raises(ValueError, match="region"):
        region_collides(points, grasps, "arm")  # type: ignore[arg-type]
