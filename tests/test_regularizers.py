"""Tests for ncd_bench.regularizers: eqs. 10-15, their gradients, and the SDFs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from ncd_bench.grasp import GraspBatch
from ncd_bench.regularizers import (
    MeshSDF,
    PointCloudSDF,
    RegularizerConfig,
    c_f_from_mu,
    contact_points,
    ffc_loss,
    grasp_centroids,
    regularization,
    regularizer_metrics,
    surface_alignment_loss,
    symmetry_loss,
)

# A 6 x 5 x 10 cm box at the origin; grasps approach along +x and, at phi = 0, close along y
# (GraspNet convention: v = +x gives y0 = +y, z0 = +z), squeezing the two 5 cm-apart y faces.
BOX_EXTENTS = (0.06, 0.05, 0.10)
HALF_Y = BOX_EXTENTS[1] / 2
F64 = torch.float64


@pytest.fixture(scope="module")
def box() -> trimesh.Trimesh:
    return trimesh.creation.box(BOX_EXTENTS)


@pytest.fixture(scope="module")
def box_sdf(box: trimesh.Trimesh) -> MeshSDF:
    # 6000 samples on 0.022 m^2: ~2 mm spacing, plenty for a box (the SDF is exact per face).
    return MeshSDF(box, n_samples=6000, seed=0)


def grasp(
    center: tuple[float, float, float] = (0.0, 0.0, 0.0),
    phi_deg: float = 0.0,
    width: float = 2 * HALF_Y,
    depth: float = 0.02,
) -> torch.Tensor:
    """One (1, 9) float64 grasp approaching along +x, with gradients."""
    row = [*center, 1.0, 0.0, 0.0, math.radians(phi_deg), width, depth]
    return torch.tensor([row], dtype=F64, requires_grad=True)


def step(g: torch.Tensor, loss: torch.Tensor, lr: float) -> torch.Tensor:
    """One plain gradient-descent step on the grasp parameters."""
    (grad,) = torch.autograd.grad(loss.sum(), g)
    return (g - lr * grad).detach().requires_grad_(True)


# --- configuration -------------------------------------------------------------------------


def test_paper_defaults() -> None:
    cfg = RegularizerConfig()
    assert (cfg.c_f, cfg.d1, cfg.d2) == (0.953, 0.02, 0.01)
    assert (cfg.delta1, cfg.delta2, cfg.alpha, cfg.beta) == (1.0, 1.0, 0.1, 0.05)
    assert cfg.use_ffc and cfg.use_sym and cfg.use_sa
    assert cfg.sa_mode == "band" and cfg.normal_convention == "outward" and cfg.contacts == "pad"
    with pytest.raises(ValueError):
        RegularizerConfig(sa_mode="nope")  # type: ignore[arg-type]


def test_c_f_from_mu() -> None:
    assert c_f_from_mu(0.0) == 1.0
    assert c_f_from_mu(1.0) == pytest.approx(1 / math.sqrt(2))
    assert c_f_from_mu(0.3) == pytest.approx(1 / math.sqrt(1.09))
    # The paper's 0.953 sits at mu ~ 0.318.
    assert c_f_from_mu(0.318) == pytest.approx(0.953, abs=5e-4)
    with pytest.raises(ValueError):
        c_f_from_mu(-0.1)


# --- eq. 11 --------------------------------------------------------------------------------


def test_ffc_sign_convention() -> None:
    p1 = torch.tensor([[0.0, -HALF_Y, 0.0]], dtype=F64)
    p2 = torch.tensor([[0.0, HALF_Y, 0.0]], dtype=F64)
    n_out1 = torch.tensor([[0.0, -1.0, 0.0]], dtype=F64)  # outward normal of the -y face
    n_out2 = -n_out1
    assert ffc_loss(p1, p2, n_out1, n_out2).item() == 0.0
    # Inward normals are wrong under the default convention (cos = -1 on both sides) ...
    assert ffc_loss(p1, p2, n_out2, n_out1).item() == pytest.approx(2 * (0.953 + 1))
    # ... and right when declared, or when orientation is ignored.
    assert ffc_loss(p1, p2, n_out2, n_out1, convention="inward").item() == 0.0
    assert ffc_loss(p1, p2, n_out2, n_out1, convention="unoriented").item() == 0.0


def test_ffc_zero_for_box_squeezed_across_parallel_faces(box_sdf: MeshSDF) -> None:
    out = regularization(grasp(), sdf=box_sdf, centroids=torch.zeros(3, dtype=F64))
    assert out["ffc"].item() == 0.0
    # Inside the friction cone (acos 0.953 = 17.6 deg) the loss stays 0, outside it does not.
    assert regularization(grasp(phi_deg=15.0), sdf=box_sdf, cfg=_only("ffc"))["ffc"].item() == 0
    assert regularization(grasp(phi_deg=25.0), sdf=box_sdf, cfg=_only("ffc"))["ffc"].item() > 0


def test_ffc_value_of_rotated_grasp(box_sdf: MeshSDF) -> None:
    out = regularization(grasp(phi_deg=25.0), sdf=box_sdf, cfg=_only("ffc"))
    assert out["ffc"].item() == pytest.approx(2 * (0.953 - math.cos(math.radians(25.0))))


def test_ffc_gradient_step_reduces_loss(box_sdf: MeshSDF) -> None:
    cfg = _only("ffc")
    g = grasp(phi_deg=25.0)
    before = regularization(g, sdf=box_sdf, cfg=cfg)["ffc"]
    g2 = step(g, before, lr=0.05)
    after = regularization(g2, sdf=box_sdf, cfg=cfg)["ffc"]
    assert after.item() < before.item()
    # The step turns the closing axis back towards the face normals: |phi| decreases.
    assert abs(g2[0, 6].item()) < abs(g[0, 6].item())


# --- eq. 12 --------------------------------------------------------------------------------


def test_symmetry_value_and_gradient() -> None:
    cfg = _only("sym")
    c = torch.zeros(3, dtype=F64)
    assert regularization(grasp(), centroids=c, cfg=cfg)["sym"].item() == pytest.approx(0.0)
    g = grasp(center=(0.0, 0.01, 0.0))  # 1 cm off centre along the closing axis
    before = regularization(g, centroids=c, cfg=cfg)["sym"]
    assert before.item() == pytest.approx(0.02)  # |0.015 - 0.035|
    (grad,) = torch.autograd.grad(before.sum(), g, retain_graph=True)
    # Descent direction on the centre points towards the centroid.
    assert torch.dot(-grad[0, :3], c - g[0, :3].detach()).item() > 0
    g2 = step(g, before, lr=1e-3)
    assert regularization(g2, centroids=c, cfg=cfg)["sym"].item() < before.item()


def test_symmetry_per_grasp_centroids() -> None:
    pl = torch.tensor([[0.0, -1.0, 0.0], [0.0, -1.0, 0.0]], dtype=F64)
    pr = torch.tensor([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]], dtype=F64)
    c = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.5, 0.0]], dtype=F64)
    np.testing.assert_allclose(symmetry_loss(pl, pr, c).numpy(), [0.0, 1.0])


# --- eq. 14 --------------------------------------------------------------------------------


def test_surface_alignment_band_and_literal() -> None:
    s = torch.tensor([-0.03, -0.02, 0.0, 0.005, 0.01, 0.015, 0.02, 0.03], dtype=F64)
    band = surface_alignment_loss(s, s).numpy() / 2
    np.testing.assert_allclose(band, [0.01, 0, 0, 0, 0, 0.005, 0.01, 0.02], atol=1e-15)
    lit = surface_alignment_loss(s, s, mode="literal").numpy() / 2
    # Literal eq. 14: never below d1 - d2 = 0.01 per contact, flat on [d2, d1].
    np.testing.assert_allclose(lit, [0.05, 0.04, 0.02, 0.015, 0.01, 0.01, 0.01, 0.02], atol=1e-15)
    assert lit.min() == pytest.approx(0.01)
    cfg = RegularizerConfig(sa_mode="literal")
    np.testing.assert_allclose(surface_alignment_loss(s, s, cfg).numpy() / 2, lit)


def test_surface_alignment_pulls_detached_contacts_to_surface(box_sdf: MeshSDF) -> None:
    cfg = _only("sa")
    g = grasp(width=2 * HALF_Y + 0.06)  # each contact 3 cm off its face
    out = regularization(g, sdf=box_sdf, cfg=cfg)
    assert out["sa"].item() == pytest.approx(2 * (0.03 - 0.01), abs=1e-9)
    (grad,) = torch.autograd.grad(out["sa"].sum(), g, retain_graph=True)
    assert grad[0, 7].item() > 0  # descent closes the gripper
    # The same at the level of the contact points: -grad is anti-parallel to the outward normal.
    p1, p2 = contact_points(g.detach())
    pts = torch.stack([p1, p2]).requires_grad_(True)
    q = box_sdf.query(pts)
    (gp,) = torch.autograd.grad(surface_alignment_loss(q.sdf[0], q.sdf[1]).sum(), pts)
    assert (torch.sum(-gp * q.normals, dim=-1) < 0).all()
    g2 = step(g, out["sa"], lr=0.2)
    assert regularization(g2, sdf=box_sdf, cfg=cfg)["sa"].item() < out["sa"].item()


# --- gradients -----------------------------------------------------------------------------


def test_gradcheck_float64(box_sdf: MeshSDF) -> None:
    """Finite, correct gradients of every term on a toy case away from the ReLU/abs kinks."""
    c = torch.tensor([0.002, -0.001, 0.003], dtype=F64)
    # Rotated by 25 deg (FFC active), off-centre (sym != 0), 3 cm wide of the faces (SA active).
    g = grasp(center=(0.001, 0.004, -0.002), phi_deg=25.0, width=2 * HALF_Y + 0.06).detach()
    g[0, 3:6] = torch.tensor([0.98, 0.1, -0.05], dtype=F64)  # generic, off-axis approach
    g.requires_grad_(True)
    out = regularization(g, sdf=box_sdf, centroids=c)
    assert all(out[k].item() > 1e-4 for k in ("ffc", "sym", "sa"))
    for key in ("ffc", "sym", "sa", "reg"):
        assert torch.autograd.gradcheck(
            lambda x, key=key: regularization(x, sdf=box_sdf, centroids=c)[key], (g,)
        )
    (grad,) = torch.autograd.grad(out["reg"].sum(), g)
    assert torch.isfinite(grad).all()


def test_gradients_finite_at_degenerate_grasps(box_sdf: MeshSDF) -> None:
    """w = 0 (coincident contacts) and contacts on the centroid must not produce NaN."""
    g = grasp(width=0.0)
    out = regularization(g, sdf=box_sdf, centroids=torch.zeros(3, dtype=F64))
    (grad,) = torch.autograd.grad(out["reg"].sum(), g)
    assert torch.isfinite(out["reg"]).all() and torch.isfinite(grad).all()


def test_pointcloud_sdf_gradcheck_and_values() -> None:
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-1, 1, (400, 2)), np.zeros(400)]  # the plane z = 0
    nrm = np.tile([0.0, 0.0, 2.0], (400, 1))  # not unit: normalized by the SDF
    sdf = PointCloudSDF(pts, nrm, k=3, chunk_elems=257)  # tiny blocks exercise the merge
    q = torch.tensor([[0.1, 0.2, 0.05], [-0.3, 0.4, -0.02]], dtype=F64, requires_grad=True)
    np.testing.assert_allclose(sdf(q).detach().numpy(), [0.05, -0.02], atol=1e-12)
    assert torch.autograd.gradcheck(sdf, (q,))
    # Blocked search = unblocked search.
    ref = PointCloudSDF(pts, nrm, k=3)
    big = torch.as_tensor(rng.uniform(-1, 1, (50, 3)))
    assert torch.equal(sdf.nearest(big), ref.nearest(big))
    with pytest.raises(ValueError):
        PointCloudSDF(np.zeros((0, 3)), np.zeros((0, 3)))


def test_mesh_sdf_sign_and_approximation(box: trimesh.Trimesh, box_sdf: MeshSDF) -> None:
    q = np.array([[0.0, 0.045, 0.0], [0.0, 0.0, 0.0], [0.0, -0.02, 0.0], [0.01, 0.0, -0.06]])
    exact = box_sdf.exact(q)
    np.testing.assert_allclose(exact, [0.02, -0.025, -0.005, 0.01], atol=1e-9)
    approx = box_sdf(torch.as_tensor(q)).numpy()
    # Away from edges the sampled plane distance equals the exact one.
    np.testing.assert_allclose(approx[[0, 2, 3]], exact[[0, 2, 3]], atol=1e-9)
    _, normals = box_sdf.exact_query(q[[0, 3]])
    np.testing.assert_allclose(normals, [[0, 1, 0], [0, 0, -1]], atol=1e-12)


# --- batch API -----------------------------------------------------------------------------


def test_switches_and_missing_inputs(box_sdf: MeshSDF) -> None:
    g = grasp(center=(0.0, 0.01, 0.0), phi_deg=25.0, width=2 * HALF_Y + 0.06)
    c = torch.zeros(3, dtype=F64)
    full = regularization(g, sdf=box_sdf, centroids=c)
    cfg = RegularizerConfig()
    expected = cfg.alpha * (full["ffc"] + full["sym"]) + cfg.beta * full["sa"]
    torch.testing.assert_close(full["reg"], expected)
    no_sym = regularization(g, sdf=box_sdf, cfg=RegularizerConfig(use_sym=False))
    assert no_sym["sym"].item() == 0.0
    torch.testing.assert_close(no_sym["reg"], expected - cfg.alpha * full["sym"])
    with pytest.raises(ValueError, match="centroids"):
        regularization(g, sdf=box_sdf)
    with pytest.raises(ValueError, match="normals"):
        regularization(g, centroids=c)
    # Explicit normals / distances replace the SDF.
    n1 = torch.tensor([[0.0, -1.0, 0.0]], dtype=F64)
    explicit = regularization(
        g, centroids=c, normals=(n1, -n1), sdf_values=(full["sa"][:1] * 0, full["sa"][:1] * 0)
    )
    torch.testing.assert_close(explicit["ffc"], full["ffc"])
    assert explicit["sa"].item() == 0.0


def test_regularizer_metrics(box_sdf: MeshSDF) -> None:
    rows = np.array(
        [
            [0, 0, 0, 1, 0, 0, 0.0, 2 * HALF_Y, 0.02],  # good
            [0, 0.01, 0, 1, 0, 0, math.radians(25), 2 * HALF_Y + 0.06, 0.02],  # bad on all
        ]
    )
    batch = GraspBatch.from_array(rows, object_ids=np.array([3, 7]))
    m = regularizer_metrics(batch, sdf=box_sdf, centroids={3: np.zeros(3), 7: np.zeros(3)})
    assert m["ffc_ok"].tolist() == [True, False]
    # Exact mesh distances: the rotated, shifted left pad sits at y = 0.01 - 0.055 cos 25 deg.
    left_gap = (HALF_Y + 0.03) * math.cos(math.radians(25)) - 0.01 - HALF_Y
    np.testing.assert_allclose(m["sdf_left"], [0.0, left_gap], atol=1e-12)
    assert m["ffc"][0] == 0 and m["sym"][0] == pytest.approx(0, abs=1e-12) and m["sa"][0] == 0
    assert (np.array([m["ffc"][1], m["sym"][1], m["sa"][1]]) > 0).all()
    approx = regularizer_metrics(batch, sdf=box_sdf, centroids=np.zeros(3), exact=False)
    np.testing.assert_allclose(approx["reg"], m["reg"], atol=1e-6)
    # Missing inputs give NaN, not errors.
    only_sym = regularizer_metrics(batch, centroids=np.zeros(3))
    assert np.isnan(only_sym["ffc"]).all() and np.isnan(only_sym["reg"]).all()
    assert np.isfinite(only_sym["sym"]).all()
    empty = regularizer_metrics(batch[np.zeros(0, int)], sdf=box_sdf, centroids=np.zeros(3))
    assert all(v.shape == (0,) for v in empty.values())


def test_grasp_centroids_lookup_and_fallback() -> None:
    rows = np.zeros((3, 9))
    rows[:, 3] = 1.0
    rows[:, 0] = [0.0, 1.0, 2.1]
    batch = GraspBatch.from_array(rows, object_ids=np.array([5, -1, -1]))
    table = {5: [9.0, 9.0, 9.0], 6: [1.0, 0.0, 0.0], 8: [2.0, 0.0, 0.0]}
    np.testing.assert_allclose(grasp_centroids(batch, table), [[9, 9, 9], [1, 0, 0], [2, 0, 0]])
    assert grasp_centroids(batch, [1.0, 2.0, 3.0]).shape == (3, 3)
    with pytest.raises(ValueError):
        grasp_centroids(batch, np.zeros((2, 3)))


def _only(term: str) -> RegularizerConfig:
    """A config with only ``term`` enabled."""
    return RegularizerConfig(use_ffc=term == "ffc", use_sym=term == "sym", use_sa=term == "sa")
