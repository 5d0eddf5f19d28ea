"""Tests for ncd_bench.grasp: the GraspBatch container, the rotation convention and I/O."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from ncd_bench.grasp import (
    GRASPNET_ARRAY_LEN,
    GraspBatch,
    approach_angle_to_rotation,
    contact_points_torch,
    reference_axes,
    rotation_to_approach_angle,
    rotations_torch,
)
from ncd_bench.gripper import GSR_HEIGHT, ROBOTIQ_2F85

AXES = {
    "+x": [1.0, 0, 0],
    "-x": [-1.0, 0, 0],
    "+y": [0, 1.0, 0],
    "-y": [0, -1.0, 0],
    "+z": [0, 0, 1.0],
    "-z": [0, 0, -1.0],
}


def random_grasps(m: int, seed: int = 0) -> np.ndarray:
    """(M, 9) random grasps with unit v, angles in (-pi, pi], widths/depths in range."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(m, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return np.column_stack(
        [
            rng.uniform(-0.3, 0.3, (m, 3)),
            v,
            rng.uniform(-np.pi, np.pi, m),
            rng.uniform(0.0, 0.085, m),
            rng.uniform(0.01, 0.04, m),
        ]
    )


def graspnet_viewpoint_to_matrix(towards: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """graspnetAPI's batch_viewpoint_params_to_matrix, restated for the compatibility test."""
    axis_x = towards
    axis_y = np.stack([-axis_x[:, 1], axis_x[:, 0], np.zeros(len(axis_x))], axis=-1)
    axis_y[np.linalg.norm(axis_y, axis=-1) == 0] = [0, 1, 0]
    axis_x = axis_x / np.linalg.norm(axis_x, axis=-1, keepdims=True)
    axis_y = axis_y / np.linalg.norm(axis_y, axis=-1, keepdims=True)
    axis_z = np.cross(axis_x, axis_y)
    c, s = np.cos(angle), np.sin(angle)
    r1 = np.zeros((len(angle), 3, 3))
    r1[:, 0, 0] = 1
    r1[:, 1, 1], r1[:, 1, 2], r1[:, 2, 1], r1[:, 2, 2] = c, -s, s, c
    return np.stack([axis_x, axis_y, axis_z], axis=-1) @ r1


# --- construction and validation -------------------------------------------------------------


def test_from_array_normalizes_and_copies() -> None:
    a = random_grasps(5)
    a[:, 3:6] *= 3.0
    original = a.copy()
    g = GraspBatch.from_array(a)
    np.testing.assert_allclose(np.linalg.norm(g.approaches, axis=1), 1.0)
    np.testing.assert_array_equal(a, original)  # input untouched
    assert len(g) == 5
    np.testing.assert_array_equal(g.scores, 0.0)
    np.testing.assert_array_equal(g.object_ids, -1)
    assert g.object_ids.dtype == np.int64


def test_batch_is_immutable() -> None:
    g = GraspBatch.from_array(random_grasps(3))
    with pytest.raises(ValueError):
        g.array[0, 0] = 1.0
    with pytest.raises(ValueError):
        g.widths[0] = 1.0
    with pytest.raises(AttributeError):
        g.array = np.zeros((3, 9))  # type: ignore[misc]
    a = g.to_array()
    a[0, 0] = 42.0  # to_array is a writable copy
    assert g.centers[0, 0] != 42.0


def test_column_properties() -> None:
    a = random_grasps(4)
    g = GraspBatch.from_array(a, scores=np.arange(4.0), object_ids=np.arange(4))
    np.testing.assert_array_equal(g.centers, a[:, 0:3])
    np.testing.assert_allclose(g.approaches, a[:, 3:6])
    np.testing.assert_array_equal(g.angles, a[:, 6])
    np.testing.assert_array_equal(g.widths, a[:, 7])
    np.testing.assert_array_equal(g.depths, a[:, 8])
    np.testing.assert_array_equal(g.scores, np.arange(4.0))


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros(9),  # 1-D
        np.zeros((2, 8)),  # wrong column count
        np.full((1, 9), np.nan),
        np.array([[0, 0, 0, 0, 0, 0, 0, 0.05, 0.02]]),  # zero-length v
        np.array([[0, 0, 0, 1, 0, 0, 0, -0.01, 0.02]]),  # negative width
        np.array([[0, 0, 0, 1, 0, 0, np.inf, 0.05, 0.02]]),
    ],
)
def test_from_array_rejects_bad_input(bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        GraspBatch.from_array(bad)


def test_per_grasp_columns_are_validated() -> None:
    a = random_grasps(3)
    with pytest.raises(ValueError, match="scores"):
        GraspBatch.from_array(a, scores=np.zeros(2))
    with pytest.raises(ValueError, match="object_ids"):
        GraspBatch.from_array(a, object_ids=np.array([0.5, 1.0, 2.0]))


def test_empty_batch() -> None:
    g = GraspBatch.from_array(np.zeros((0, 9)))
    assert len(g) == 0
    assert g.rotations().shape == (0, 3, 3)
    assert g.to_graspnet().shape == (0, GRASPNET_ARRAY_LEN)
    assert len(g.nms()) == 0
    assert len(GraspBatch.concatenate([])) == 0


# --- rotation convention ---------------------------------------------------------------------


def test_rotations_are_proper_and_start_with_v() -> None:
    g = GraspBatch.from_array(random_grasps(200))
    r = g.rotations()
    np.testing.assert_allclose(
        np.einsum("mki,mkj->mij", r, r), np.broadcast_to(np.eye(3), r.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(r), 1.0)
    np.testing.assert_allclose(r[:, :, 0], g.approaches, atol=1e-15)


@pytest.mark.parametrize(
    ("v", "y0", "z0"),
    [
        ("+x", "+y", "+z"),
        ("-x", "-y", "+z"),
        ("+y", "-x", "+z"),
        ("-y", "+x", "+z"),
        ("+z", "+y", "-x"),
        ("-z", "+y", "+x"),
    ],
)
def test_convention_table(v: str, y0: str, z0: str) -> None:
    """The table in the module docstring."""
    r = approach_angle_to_rotation(AXES[v], 0.0)
    np.testing.assert_allclose(r[:, 1], AXES[y0], atol=1e-15)
    np.testing.assert_allclose(r[:, 2], AXES[z0], atol=1e-15)


def test_phi_rotates_closing_axis_about_v() -> None:
    v = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    y0, z0 = reference_axes(v)
    r = approach_angle_to_rotation(v, np.pi / 2)
    np.testing.assert_allclose(r[:, 1], z0, atol=1e-15)
    np.testing.assert_allclose(r[:, 2], -y0, atol=1e-15)
    # Horizontal v: z0 is world up, so phi = 0 closes horizontally.
    _, z0h = reference_axes(np.array([0.6, 0.8, 0.0]))
    np.testing.assert_allclose(z0h, [0, 0, 1], atol=1e-15)


def test_pole_fallback_is_limit_along_plus_x_meridian() -> None:
    for sign in (1.0, -1.0):
        at_pole = approach_angle_to_rotation([0, 0, sign], 0.3)
        tilt = 1e-7
        near = approach_angle_to_rotation([tilt, 0, sign * np.sqrt(1 - tilt**2)], 0.3)
        np.testing.assert_allclose(near, at_pole, atol=1e-6)


def test_matches_graspnet_convention() -> None:
    a = random_grasps(100, seed=3)
    v = np.concatenate([a[:, 3:6], np.array([AXES[k] for k in AXES])])
    phi = np.concatenate([a[:, 6], np.linspace(-3, 3, 6)])
    np.testing.assert_allclose(
        approach_angle_to_rotation(v, phi), graspnet_viewpoint_to_matrix(v, phi), atol=1e-14
    )


def round_trip_cases() -> list[np.ndarray]:
    """Approach vectors for the round trips: random, the axes, and just off the poles."""
    rng = np.random.default_rng(7)
    v = rng.normal(size=(50, 3))
    special = np.array(list(AXES.values()))
    tiny = np.array([[1e-12, 0, 1], [0, -1e-12, -1], [1e-10, 1e-10, 1], [-1e-9, 0, -1]])
    return [v, special, tiny]


@pytest.mark.parametrize("v", round_trip_cases(), ids=["random", "axes", "near-poles"])
def test_from_rotations_inverts_rotations(v: np.ndarray) -> None:
    m = len(v)
    rng = np.random.default_rng(1)
    phis = [rng.uniform(-np.pi, np.pi, m), np.zeros(m), np.full(m, np.pi), np.full(m, -np.pi / 2)]
    for phi in phis:
        a = np.column_stack([rng.normal(size=(m, 3)), v, phi, np.full(m, 0.05), np.full(m, 0.02)])
        g = GraspBatch.from_array(a)
        r = g.rotations()
        g2 = GraspBatch.from_rotations(g.centers, r, g.widths, g.depths)
        np.testing.assert_allclose(g2.rotations(), r, atol=1e-12)
        np.testing.assert_allclose(g2.approaches, g.approaches, atol=1e-15)
        # Angles agree modulo 2 pi (pi and -pi are the same rotation).
        np.testing.assert_allclose(np.angle(np.exp(1j * (g2.angles - g.angles))), 0.0, atol=1e-12)


def test_rotations_from_arbitrary_matrices_round_trip() -> None:
    r = Rotation.random(300, random_state=4).as_matrix()
    r[:6] = [approach_angle_to_rotation(AXES[k], 1.0) for k in AXES]  # exact poles too
    g = GraspBatch.from_rotations(np.zeros((300, 3)), r, np.full(300, 0.04), np.full(300, 0.02))
    np.testing.assert_allclose(g.rotations(), r, atol=1e-12)
    v, phi = rotation_to_approach_angle(r)
    np.testing.assert_allclose(approach_angle_to_rotation(v, phi), r, atol=1e-12)


def test_from_rotations_rejects_non_rotations() -> None:
    reflection = np.diag([1.0, 1.0, -1.0])[None]
    with pytest.raises(ValueError, match="rotation"):
        GraspBatch.from_rotations(np.zeros((1, 3)), reflection, [0.05], [0.02])
    with pytest.raises(ValueError, match="shape"):
        GraspBatch.from_rotations(np.zeros((1, 3)), np.eye(3), [0.05], [0.02])
    with pytest.raises(ValueError, match="centers"):
        GraspBatch.from_rotations(np.zeros((2, 3)), np.eye(3)[None], [0.05], [0.02])


def test_tool_poses() -> None:
    g = GraspBatch.from_array(random_grasps(6))
    t = g.tool_poses()
    assert t.shape == (6, 4, 4)
    np.testing.assert_array_equal(t[:, 3], np.broadcast_to([0, 0, 0, 1.0], (6, 4)))
    np.testing.assert_allclose(t[:, :3, :3], g.rotations())
    np.testing.assert_array_equal(t[:, :3, 3], g.centers)


def test_contact_points() -> None:
    g = GraspBatch.from_array(random_grasps(20))
    left, right = g.contact_points()
    np.testing.assert_allclose(np.linalg.norm(right - left, axis=1), g.widths, atol=1e-15)
    np.testing.assert_allclose((left + right) / 2, g.centers, atol=1e-15)
    r = g.rotations()
    # Left is the -y finger, and the contacts lie in the pad plane x = 0.
    local_left = np.einsum("mji,mj->mi", r, left - g.centers)
    np.testing.assert_allclose(local_left[:, 0], 0.0, atol=1e-15)
    np.testing.assert_allclose(local_left[:, 1], -g.widths / 2, atol=1e-15)
    # Eq. 13 verbatim: offset d_det = h + d along the approach axis.
    l13, _ = g.contact_points(x_offset=g.depths + GSR_HEIGHT)
    np.testing.assert_allclose(
        np.einsum("mji,mj->mi", r, l13 - g.centers)[:, 0], g.depths + GSR_HEIGHT, atol=1e-15
    )


def test_gsr_boxes_in_the_grasp_frame() -> None:
    """Identity grasp frame: the boxes are the table of ncd_bench.collision."""
    s = ROBOTIQ_2F85
    w, d = 0.06, 0.02
    g = GraspBatch.from_array([[0.1, 0.2, 0.3, 1, 0, 0, 0, w, d]])
    np.testing.assert_allclose(g.rotations()[0], np.eye(3), atol=1e-15)
    left, right = g.finger_boxes()
    np.testing.assert_allclose(
        left.centers[0], [0.1 + d - s.finger_length / 2, 0.2 - w / 2 - s.finger_width / 2, 0.3]
    )
    np.testing.assert_allclose(
        right.half_extents[0], [s.finger_length / 2, s.finger_width / 2, s.height / 2]
    )
    palm = g.palm_boxes()
    np.testing.assert_allclose(palm.centers[0, 0], 0.1 + d - s.finger_length - s.base_depth / 2)
    np.testing.assert_allclose(
        palm.half_extents[0], [s.base_depth / 2, w / 2 + s.finger_width, s.height / 2]
    )
    sweep = g.approach_boxes()
    x_hi = d - s.finger_length - s.base_depth
    np.testing.assert_allclose(sweep.centers[0, 0], 0.1 + x_hi - s.approach_distance / 2)
    closing = g.closing_boxes()
    np.testing.assert_allclose(closing.half_extents[0], [s.finger_length / 2, w / 2, s.height / 2])
    corners = palm.corners()[0]
    np.testing.assert_allclose(corners.min(axis=0), palm.centers[0] - palm.half_extents[0])
    assert palm.contains(palm.centers).all()


# --- indexing, ordering, NMS -------------------------------------------------------------------


def test_indexing_and_concatenate() -> None:
    g = GraspBatch.from_array(random_grasps(10), scores=np.arange(10.0), object_ids=np.arange(10))
    assert isinstance(g[3], GraspBatch) and len(g[3]) == 1
    np.testing.assert_array_equal(g[-1].array, g.array[-1:])
    np.testing.assert_array_equal(g[2:5].scores, [2.0, 3.0, 4.0])
    mask = g.scores > 6
    np.testing.assert_array_equal(g[mask].object_ids, [7, 8, 9])
    np.testing.assert_array_equal(g[np.array([9, 0])].object_ids, [9, 0])
    with pytest.raises(IndexError):
        g[10]
    with pytest.raises(IndexError):
        g[np.ones(3, dtype=bool)]
    both = GraspBatch.concatenate([g[:4], g[4:]])
    np.testing.assert_array_equal(both.array, g.array)
    np.testing.assert_array_equal(both.object_ids, g.object_ids)


def test_sort_by_score() -> None:
    g = GraspBatch.from_array(random_grasps(5), scores=[0.2, 0.9, 0.5, 0.9, 0.1])
    np.testing.assert_array_equal(g.sort_by_score().scores, [0.9, 0.9, 0.5, 0.2, 0.1])
    np.testing.assert_array_equal(
        g.sort_by_score(descending=False).scores, [0.1, 0.2, 0.5, 0.9, 0.9]
    )
    assert g.scores[0] == 0.2  # the original is unchanged


def test_nms_removes_near_duplicates() -> None:
    base = approach_angle_to_rotation([0, 0, -1.0], 0.0)
    turn = Rotation.from_rotvec([0, 0, np.deg2rad(10)]).as_matrix()  # 10 deg about world z
    flip = base @ np.diag([1.0, -1.0, -1.0])  # 180 deg about the approach axis
    far_turn = Rotation.from_rotvec([0, 0, np.deg2rad(60)]).as_matrix() @ base
    rotations = np.stack([base, turn @ base, base, flip, far_turn])
    centers = np.array([[0, 0, 0], [0.01, 0, 0], [0.2, 0, 0], [0, 0.005, 0], [0, 0, 0.01]])
    scores = np.array([0.9, 0.8, 0.5, 0.7, 0.6])
    g = GraspBatch.from_rotations(centers, rotations, np.full(5, 0.05), np.full(5, 0.02), scores)
    # 1: 1 cm and 10 deg from 0 -> gone; 2: far -> kept; 3: flipped 0 -> gone (symmetric);
    # 4: rotated 60 deg -> kept.
    np.testing.assert_array_equal(g.nms_indices(), [0, 4, 2])
    np.testing.assert_array_equal(g.nms_indices(symmetric=False), [0, 3, 4, 2])
    kept = g.nms()
    np.testing.assert_array_equal(kept.scores, [0.9, 0.6, 0.5])
    assert len(g.nms(translation_thresh=0.001)) == 5


def test_near_finds_grasps_close_to_another_batch() -> None:
    base = approach_angle_to_rotation([0, 0, -1.0], 0.0)
    flip = base @ np.diag([1.0, -1.0, -1.0])
    far_turn = Rotation.from_rotvec([0, 0, np.deg2rad(60)]).as_matrix() @ base
    g = GraspBatch.from_rotations(
        np.array([[0.01, 0, 0], [0.2, 0, 0], [0, 0.005, 0], [0, 0, 0.01]]),
        np.stack([base, base, flip, far_turn]),
        np.full(4, 0.05),
        np.full(4, 0.02),
    )
    failed = GraspBatch.from_rotations(np.zeros((1, 3)), base[None], [0.05], [0.02])
    np.testing.assert_array_equal(g.near(failed), [True, False, True, False])
    np.testing.assert_array_equal(g.near(failed, symmetric=False), [True, False, False, False])
    assert not g.near(GraspBatch.concatenate([])).any()


def test_nms_many_duplicates_is_vectorized_and_consistent() -> None:
    rng = np.random.default_rng(2)
    a = random_grasps(1, seed=5).repeat(500, axis=0)
    a[:, :3] += rng.normal(0, 0.001, (500, 3))  # all within a few mm, same orientation
    g = GraspBatch.from_array(a, scores=rng.uniform(size=500))
    kept = g.nms()
    assert len(kept) == 1
    assert kept.scores[0] == g.scores.max()


def _greedy_nms(g: GraspBatch, translation: float, rotation_deg: float) -> list[int]:
    """Textbook greedy NMS, every pair tested (the reference of ``nms_indices``)."""
    r = g.rotations()
    flip = np.diag([1.0, -1.0, -1.0])  # 180 deg about the approach: the same 2F-85 grasp

    def angle_deg(i: int, j: int) -> float:
        turns = [r[i].T @ r[j], r[i].T @ r[j] @ flip]
        return min(np.rad2deg(Rotation.from_matrix(t).magnitude()) for t in turns)

    kept: list[int] = []
    for j in np.argsort(-g.scores, kind="stable"):
        close = [
            np.linalg.norm(g.centers[i] - g.centers[j]) < translation
            and angle_deg(i, j) < rotation_deg
            for i in kept
        ]
        if not any(close):
            kept.append(int(j))
    return kept


@pytest.mark.parametrize("spread", [0.01, 0.1])
def test_nms_matches_textbook_greedy(spread: float) -> None:
    # Clustered candidates (a detector's: several bins per seed) and spread-out ones.
    rng = np.random.default_rng(4)
    a = random_grasps(40, seed=6).repeat(8, axis=0)
    a[:, :3] = a[:, :3] * spread / 0.1 + rng.normal(0, 0.01, (320, 3))
    g = GraspBatch.from_array(a, scores=rng.uniform(size=320))
    kept = g.nms_indices()
    assert 1 < len(kept) < len(g)  # some suppressed, some kept
    np.testing.assert_array_equal(kept, _greedy_nms(g, 0.03, 30.0))


# --- I/O -------------------------------------------------------------------------------------


def test_graspnet_round_trip() -> None:
    g = GraspBatch.from_array(
        random_grasps(30), scores=np.linspace(0, 1, 30), object_ids=np.arange(30) % 4
    )
    arr = g.to_graspnet()
    assert arr.shape == (30, GRASPNET_ARRAY_LEN)
    np.testing.assert_array_equal(arr[:, 0], g.scores)
    np.testing.assert_array_equal(arr[:, 1], g.widths)
    np.testing.assert_array_equal(arr[:, 2], GSR_HEIGHT)
    np.testing.assert_array_equal(arr[:, 3], g.depths)
    np.testing.assert_allclose(arr[:, 4:13].reshape(-1, 3, 3), g.rotations())  # row-major
    np.testing.assert_array_equal(arr[:, 13:16], g.centers)
    np.testing.assert_array_equal(arr[:, 16], g.object_ids)
    back = GraspBatch.from_graspnet(arr)
    np.testing.assert_allclose(back.rotations(), g.rotations(), atol=1e-12)
    np.testing.assert_array_equal(back.object_ids, g.object_ids)
    np.testing.assert_array_equal(back.scores, g.scores)
    np.testing.assert_allclose(back.to_graspnet(), arr, atol=1e-12)
    # GraspNet files are float32: still accepted.
    back32 = GraspBatch.from_graspnet(arr.astype(np.float32))
    np.testing.assert_allclose(back32.rotations(), g.rotations(), atol=1e-6)
    with pytest.raises(ValueError):
        GraspBatch.from_graspnet(arr[:, :16])


def test_npy_round_trip(tmp_path: Path) -> None:
    g = GraspBatch.from_array(
        random_grasps(12), scores=np.arange(12.0), object_ids=np.arange(12) - 3
    )
    path = tmp_path / "grasps.npy"
    g.save_npy(path)
    back = GraspBatch.load_npy(path)
    np.testing.assert_array_equal(back.array, g.array)
    np.testing.assert_array_equal(back.scores, g.scores)
    np.testing.assert_array_equal(back.object_ids, g.object_ids)
    np.save(tmp_path / "bad.npy", np.zeros((3, 5)))
    with pytest.raises(ValueError):
        GraspBatch.load_npy(tmp_path / "bad.npy")


# --- torch -----------------------------------------------------------------------------------


def test_torch_matches_numpy() -> None:
    a = random_grasps(100, seed=11)
    v = np.concatenate([a[:, 3:6], np.array(list(AXES.values()))])
    phi = np.concatenate([a[:, 6], np.linspace(-3, 3, 6)])
    r_t = rotations_torch(torch.from_numpy(v), torch.from_numpy(phi))
    np.testing.assert_allclose(r_t.numpy(), approach_angle_to_rotation(v, phi), atol=1e-14)
    g = GraspBatch.from_array(a)
    left, right = contact_points_torch(
        torch.from_numpy(a[:, :3]),
        torch.from_numpy(a[:, 3:6]),
        torch.from_numpy(a[:, 6]),
        torch.from_numpy(a[:, 7]),
    )
    l_np, r_np = g.contact_points()
    np.testing.assert_allclose(left.numpy(), l_np, atol=1e-14)
    np.testing.assert_allclose(right.numpy(), r_np, atol=1e-14)
    # float32 works too, and the pole has finite gradients (the fallback is a constant).
    v32 = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -2.0]], requires_grad=True)
    phi32 = torch.zeros(2, requires_grad=True)
    rotations_torch(v32, phi32).sum().backward()
    assert torch.isfinite(v32.grad).all() and torch.isfinite(phi32.grad).all()


def test_torch_gradcheck() -> None:
    a = random_grasps(4, seed=2)
    centers = torch.tensor(a[:, :3], requires_grad=True)
    approach = torch.tensor(a[:, 3:6] * 1.7, requires_grad=True)  # unnormalized on purpose
    angle = torch.tensor(a[:, 6], requires_grad=True)
    width = torch.tensor(a[:, 7], requires_grad=True)
    offset = torch.tensor(a[:, 8], requires_grad=True)
    assert torch.autograd.gradcheck(rotations_torch, (approach, angle))
    assert torch.autograd.gradcheck(
        lambda c, v, p, w, o: torch.cat(contact_points_torch(c, v, p, w, o), dim=-1),
        (centers, approach, angle, width, offset),
    )


def test_empty_index_list_selects_nothing() -> None:
    g = GraspBatch.from_array(np.array([[0, 0, 0, 0, 0, -1, 0, 0.05, 0.02]]))
    assert len(g[[]]) == 0
