"""The network (models/network, backbone, detector, ncd): forward passes, plans, weight files."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import needs_weights

from ncd_bench.collision import grasp_collides
from ncd_bench.config import ConfigError
from ncd_bench.datagen import DatagenConfig
from ncd_bench.exceptions import NcdBenchError
from ncd_bench.grasp import GraspBatch, rotations_torch
from ncd_bench.gripper import FINGER_WIDTH, MAX_WIDTH
from ncd_bench.models.backbone import Conv3d, GridSpec, VoxelUNet, sample_field, voxelize
from ncd_bench.models.detector import DetectorConfig, GraspHeads, farthest_point_sampling
from ncd_bench.models.ncd import gsr_keypoints, positional_encoding
from ncd_bench.models.network import (
    WEIGHTS_FORMAT,
    ModelConfig,
    NCDGraspNet,
    _dict_hash,
    config_hash,
    load_model,
    save_model,
)
from ncd_bench.models.policy import SHIPPED_WEIGHTS

# --- building blocks -------------------------------------------------------------------------


def test_positional_encoding_has_the_nerf_layout() -> None:
    x = torch.tensor([[0.25, -0.5]])
    enc = positional_encoding(x, 8)
    assert enc.shape == (1, 2 * 17)
    assert torch.allclose(enc[0, :2], x[0])
    # channel 0, frequency 0: sin(pi x)
    assert math.isclose(float(enc[0, 2]), math.sin(math.pi * 0.25), abs_tol=1e-6)


def test_keypoints_lie_on_the_gripper() -> None:
    # approach straight down at the origin, closing axis along world y (phi = 0 for v = -z)
    g = torch.tensor([[0.0, 0.0, 0.1, 0.0, 0.0, -1.0, 0.0, 0.06, 0.02]])
    k = gsr_keypoints(g)[0]
    assert torch.allclose(k[0], g[0, :3])  # the centre
    # fingertips: d = 0.02 below the centre along the approach, w/2 + w_f/2 to each side
    tips = k[1:3]
    assert torch.allclose(tips[:, 2], torch.full((2,), 0.08))
    assert torch.allclose(tips[:, 1].abs(), torch.full((2,), 0.03 + FINGER_WIDTH / 2))
    assert float(tips[0, 1]) * float(tips[1, 1]) < 0
    assert bool((k[7:, 2] > 0.1).all())  # palm and approach path behind the centre


def test_fast_conv3d_matches_the_reference() -> None:
    torch.manual_seed(0)
    fast = Conv3d(8, 8, 3, padding=1)
    ref = torch.nn.Conv3d(8, 8, 3, padding=1)
    ref.load_state_dict(fast.state_dict())
    x = torch.randn(1, 8, 8, 8, 8)
    assert torch.allclose(fast(x), ref(x), atol=1e-4)


def test_voxelize_and_sample_a_field() -> None:
    grid = GridSpec()
    pts = torch.tensor([[0.0, 0.0, 0.05], [0.1, -0.1, 0.02], [5.0, 0.0, 0.0]])  # last: outside
    nrm = torch.tensor([[0.0, 0.0, 1.0]] * 3)
    vox = voxelize(pts, nrm, grid)
    assert vox.shape == (1, 8, *grid.shape)
    assert int(vox[0, 0].sum()) == 2  # two occupied voxels; the outside point is dropped
    fine, coarse = VoxelUNet()(vox)
    feats = sample_field(coarse, pts, grid)
    assert feats.shape == (3, coarse.shape[1])
    assert torch.equal(feats[2], torch.zeros_like(feats[2]))  # outside the grid reads zero


def test_farthest_point_sampling_spreads_out() -> None:
    pts = torch.tensor([[0.0, 0, 0], [0.01, 0, 0], [1.0, 0, 0], [0.5, 0, 0]])
    idx = farthest_point_sampling(pts, 2, start=0)
    assert idx.tolist() == [0, 2]


# --- weight files ----------------------------------------------------------------------------


def test_weights_round_trip_and_hash_checks(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = NCDGraspNet()
    path = tmp_path / "m.pt"
    save_model(path, model, {"note": "test"})
    loaded, meta = load_model(path, expected=ModelConfig())
    assert meta == {"note": "test"}
    for (k, a), (_, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), k
    other = replace(ModelConfig(), coarse_channels=16)
    assert config_hash(other) != config_hash(ModelConfig())
    with pytest.raises(NcdBenchError, match="model config"):
        load_model(path, expected=other)
    blob = torch.load(path, weights_only=True)
    blob["config_hash"] = "0" * 16
    torch.save(blob, path)
    with pytest.raises(NcdBenchError, match="does not match"):
        load_model(path)
    with pytest.raises(NcdBenchError, match="not found"):
        load_model(tmp_path / "missing.pt")


def test_smaller_heads_round_trip_and_the_shipped_files_store_every_key(tmp_path: Path) -> None:
    """The later size options: a smaller head saves and loads with its own hash; the shipped
    files are of the current format, with every key of their config stored."""
    small = replace(ModelConfig(), detector=DetectorConfig(local_hidden=16, op_hidden=96))
    assert config_hash(small) != config_hash(ModelConfig())
    model = NCDGraspNet(small)
    assert model.heads.local_mlp[0].out_features == 16
    assert model.heads.op_head[0].out_features == 96
    save_model(tmp_path / "small.pt", model)
    loaded, _ = load_model(tmp_path / "small.pt", expected=small)
    assert loaded.cfg == small
    light = replace(small, light_decoder=not small.light_decoder)
    assert config_hash(light) != config_hash(small)
    voxels = torch.rand(1, 8, *GridSpec().shape)
    shapes = [f.shape for f in NCDGraspNet(small).backbone(voxels)]
    assert [f.shape for f in NCDGraspNet(light).backbone(voxels)] == shapes
    for path in sorted(SHIPPED_WEIGHTS.parent.glob("*.pt")):
        blob = torch.load(path, weights_only=True)
        cfg = load_model(path)[0].cfg
        assert blob["format"] == WEIGHTS_FORMAT and blob["config"] == cfg.to_dict(), path
        assert set(blob["config"]) == {f.name for f in dataclasses.fields(ModelConfig)}
        assert set(blob["config"]["detector"]) == {f.name for f in dataclasses.fields(cfg.detector)}
        assert config_hash(cfg) == blob["config_hash"]


# --- detector heads: cylinder grouping and angle frames --------------------------------------


def _grouped_points(sampling: str) -> torch.Tensor:
    """Grasp-frame points a cylinder at the centre of a dense 20 x 20 cm plate groups."""
    xs = torch.linspace(-0.1, 0.1, 101)
    plate = torch.stack(torch.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)
    points = torch.cat([plate, torch.zeros(len(plate), 1)], 1)
    normals = torch.tensor([[0.0, 0.0, 1.0]]).expand_as(points).contiguous()
    heads = GraspHeads(DetectorConfig(cylinder_sampling=sampling), GridSpec(), 8)
    rot = rotations_torch(torch.tensor([[0.0, 0.0, -1.0]]), torch.zeros(1))
    local, _, inside = heads._cylinder(points, normals, torch.zeros(1, 3), rot)
    assert bool(inside.all())
    return local[0] * heads.cfg.cylinder_radius


def test_cylinder_grouping_spans_the_stroke() -> None:
    r = DetectorConfig().cylinder_radius
    uniform = _grouped_points("uniform")
    radial = uniform[:, 1:].norm(dim=1)
    assert bool((radial <= r + 1e-6).all())  # every pick inside the cylinder
    # a uniform subset reaches the rim (the gripper's half-stroke is 4.25 cm) ...
    assert float(radial.max()) > 0.8 * r
    assert torch.equal(uniform, _grouped_points("uniform"))  # the same on every call
    # ... the nearest neighbours only the seed's surroundings
    nearest = _grouped_points("nearest")[:, 1:].norm(dim=1)
    assert float(nearest.max()) < 0.5 * r


@pytest.mark.parametrize("n_points", [6000, 150])
def test_cylinder_picks_match_a_test_of_every_point(n_points: int) -> None:
    # The grouped query tests each seed group's nearby points only; the reference tests every
    # point of the cloud in the seed's frame and keeps the k inside ones of smallest key. 150
    # points: too few near a group, the query falls back to every point.
    torch.manual_seed(3)
    heads = GraspHeads(DetectorConfig(), GridSpec(), 8)
    cfg = heads.cfg
    points = torch.rand(n_points, 3) * torch.tensor([0.4, 0.4, 0.1]) - torch.tensor([0.2, 0.2, 0])
    seeds = points[torch.randperm(n_points)[:100]]
    approach = torch.nn.functional.normalize(torch.randn(100, 3) - torch.tensor([0, 0, 2.0]), dim=1)
    rot = rotations_torch(approach, torch.zeros(100))
    k = min(cfg.cylinder_samples, n_points)
    got = heads._uniform_picks(points, seeds, rot[:, :, 0], k)
    keys = torch.rand(n_points, generator=torch.Generator().manual_seed(0))
    above, below = cfg.cylinder_height
    checked = 0
    for i in range(len(seeds)):
        local = (points - seeds[i]) @ rot[i]  # x along the approach
        inside = (
            (local[:, 0] >= -above)
            & (local[:, 0] <= below)
            & (local[:, 1:].norm(dim=1) <= cfg.cylinder_radius)
        )
        # away from the boundary by round-off only: the two tests may split a point on it
        idx = torch.nonzero(inside).squeeze(1)
        want = idx[torch.argsort(keys[idx])][:k]
        assert torch.equal(got[i, : len(want)], want)
        checked += len(want)
    assert checked > 0


def test_angle_frames_turn_the_scores_with_the_object() -> None:
    # A bar along world x, seen from straight above: turning the bar by one angle step about
    # the approach shifts the per-angle outputs by one angle (weights shared across angles).
    torch.manual_seed(0)
    cfg = DetectorConfig()
    heads = GraspHeads(cfg, GridSpec(), 8)
    step = math.pi / cfg.num_angles
    t = torch.linspace(-0.04, 0.04, 41)

    def scores(yaw: float) -> torch.Tensor:
        bar = torch.stack([t * math.cos(yaw), t * math.sin(yaw), torch.zeros_like(t)], 1)
        normals = torch.tensor([[0.0, 0.0, 1.0]]).expand_as(bar).contiguous()
        s, _, _ = heads.operate(
            bar, normals, torch.zeros(1, 3), torch.tensor([[0.0, 0.0, -1.0]]), torch.zeros(1, 64)
        )
        return s[0]

    with torch.no_grad():
        base, turned = scores(0.3), scores(0.3 + step)
    # Seen along the approach (-z) the bar turned by +step about world z looks turned by
    # -step: the frame of angle a sees it as the frame of angle a + 1 saw the original.
    assert torch.allclose(turned[:-1], base[1:], atol=1e-5)
    assert not torch.allclose(base[0], base[3], atol=1e-3)  # angles are told apart


def test_folded_angle_frames_match_explicitly_turned_points() -> None:
    torch.manual_seed(1)
    cfg = DetectorConfig()
    heads = GraspHeads(cfg, GridSpec(), 8)
    points = torch.rand(600, 3) * 0.1 - 0.05
    normals = torch.nn.functional.normalize(torch.randn(600, 3), dim=1)
    seeds = points[:5]
    approach = torch.nn.functional.normalize(torch.randn(5, 3) - torch.tensor([0, 0, 2.0]), dim=1)
    feats = torch.randn(5, cfg.point_channels)
    with torch.no_grad():
        s, w, t = heads.operate(points, normals, seeds, approach, feats)
        # the reference: every angle's frame built explicitly, the cylinder grouped in it
        for a, phi in enumerate(heads.angles):
            rot = rotations_torch(approach, phi.expand(5))
            local, n_local, inside = heads._cylinder(points, normals, seeds, rot)
            f = heads.local_mlp(torch.cat([local, n_local], dim=-1))
            f = (f * inside[..., None]).max(dim=1).values
            up = rot[:, 2, :]
            out = heads.op_head(torch.cat([f, feats, up], dim=-1)).view(5, 3, -1)
            assert torch.allclose(s[:, a], out[:, 0], atol=1e-4)
            assert torch.allclose(w[:, a], out[:, 1] * MAX_WIDTH, atol=1e-4)


def test_unknown_cylinder_sampling_is_rejected() -> None:
    with pytest.raises(ConfigError, match="cylinder_sampling"):
        DetectorConfig(cylinder_sampling="random")


# --- weight formats and the upgrade script ---------------------------------------------------


def _upgrade_script():
    import importlib.util

    path = Path(__file__).parents[1] / "bench" / "upgrade_weights.py"
    spec = importlib.util.spec_from_file_location("upgrade_weights", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _old_layout(blob: dict, fmt: int, drop: dict) -> dict:
    """``blob`` (a saved file) as format ``fmt`` wrote it: the keys of ``drop`` (model keys;
    ``"detector"``: a list of detector keys) left out of the config, the hash of what is left."""
    config = json.loads(json.dumps(blob["config"]))
    for key in drop.get("detector", ()):
        del config["detector"][key]
    for key in (k for k in drop if k != "detector"):
        del config[key]
    return {**blob, "format": fmt, "config": config, "config_hash": _dict_hash(config)}


def test_weights_of_an_older_format_are_refused_naming_the_upgrade(tmp_path: Path) -> None:
    path = tmp_path / "v2.pt"
    save_model(path, NCDGraspNet())
    blob = torch.load(path, weights_only=True)
    torch.save(_old_layout(blob, 2, {"ncd_region": 1, "detector": ["op_hidden"]}), path)
    with pytest.raises(NcdBenchError) as err:
        load_model(path)
    message = str(err.value)
    assert f"{path}: weight file format 2" in message and f"format {WEIGHTS_FORMAT} only" in message
    assert f"bench/upgrade_weights.py {path}" in message
    torch.save({**blob, "format": 99}, path)
    with pytest.raises(NcdBenchError, match="weight file format 99.*newer ncd-bench"):
        load_model(path)
    # a file of this format whose config lacks a key would take today's default: refused
    torch.save({**_old_layout(blob, 2, {"ncd_region": 1}), "format": WEIGHTS_FORMAT}, path)
    with pytest.raises(NcdBenchError, match="config is not complete.*ncd_region"):
        load_model(path)


def test_the_upgrade_script_turns_old_files_into_ones_that_plan_the_same(tmp_path: Path) -> None:
    """A format-1 file (nearest-point grouping, one operation-head pass, no later keys) and a
    format-2 one (the later keys left out at their defaults): upgraded, they load with the
    values they were trained with and plan bit for bit as the model that wrote them."""
    script = _upgrade_script()
    rng = np.random.default_rng(0)
    cloud = np.concatenate([rng.uniform(-0.1, 0.1, (1500, 3)) * [1, 1, 0.3] + [0, 0, 0.03]])
    normals = rng.normal(size=cloud.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    first = ModelConfig(detector=DetectorConfig(cylinder_sampling="nearest", angle_frames=False))
    cases = {
        1: (
            first,
            {
                "ncd_region": 1,
                "light_decoder": 1,
                "ncd_evidence": 1,
                "ncd_evidence_points": 1,
                "detector": ["cylinder_sampling", "angle_frames", "local_hidden", "op_hidden"],
            },
        ),
        2: (
            ModelConfig(),
            {
                "ncd_region": 1,
                "light_decoder": 1,
                "ncd_evidence": 1,
                "ncd_evidence_points": 1,
                "detector": ["local_hidden", "op_hidden"],
            },
        ),
    }
    for fmt, (cfg, drop) in cases.items():
        torch.manual_seed(fmt)
        model = NCDGraspNet(cfg).eval()
        current = tmp_path / f"current{fmt}.pt"
        save_model(current, model, {"note": fmt})
        old, new = tmp_path / f"v{fmt}.pt", tmp_path / f"v{fmt}_upgraded.pt"
        torch.save(_old_layout(torch.load(current, weights_only=True), fmt, drop), old)
        assert script.main([str(old), str(new)]) == 0
        loaded, meta = load_model(new, expected=cfg)
        assert loaded.cfg == cfg
        old_hash = torch.load(old, weights_only=True)["config_hash"]
        assert meta == {"note": fmt, "upgraded_from": {"format": fmt, "config_hash": old_hash}}
        assert torch.load(new, weights_only=True)["config_hash"] == config_hash(cfg)
        a = model.plan(cloud, normals, rng=np.random.default_rng(1))
        b = loaded.plan(cloud, normals, rng=np.random.default_rng(1))
        for key in ("s_grasp", "f", "objectness", "graspness"):
            assert np.array_equal(getattr(a, key), getattr(b, key), equal_nan=True), key
        assert np.array_equal(a.candidates.to_array(), b.candidates.to_array())
        assert np.array_equal(a.grasps.to_array(), b.grasps.to_array())
        assert script.main([str(new)]) == 0  # already upgraded: nothing to do
    # in place; a file whose hash does not match its config is not upgraded
    assert script.main([str(old)]) == 0 and load_model(old)[0].cfg == ModelConfig()
    bad = _old_layout(torch.load(current, weights_only=True), 2, {"ncd_region": 1})
    torch.save({**bad, "config_hash": "0" * 16}, old)
    assert script.main([str(old), str(new)]) == 1


@needs_weights
def test_the_shipped_weights_are_what_the_upgrade_makes_of_their_format_2_files(
    tmp_path: Path,
) -> None:
    """The shipped files were converted once (format 2 -> 3): in their format-2 layout (the
    later keys left out at the values of before them, as 0.1.0 saved them), the upgrade gives
    back their config, hash and tensors."""
    script = _upgrade_script()
    # what 0.1.0's ModelConfig.to_dict left out, at these values
    left_out = {"ncd_region": "gsr", "light_decoder": False, "ncd_evidence": []}
    left_out.update(ncd_evidence_points=20_000)
    detector_left_out = {"local_hidden": 64, "op_hidden": 256}
    for path in sorted(SHIPPED_WEIGHTS.parent.glob("*.pt")):
        blob = torch.load(path, weights_only=True)
        cfg = blob["config"]
        drop = {k: 1 for k, v in left_out.items() if cfg[k] == v}
        drop["detector"] = [k for k, v in detector_left_out.items() if cfg["detector"][k] == v]
        meta = {k: v for k, v in blob["meta"].items() if k != "upgraded_from"}
        old = _old_layout({**blob, "meta": meta}, 2, drop)
        # the format-2 file's own hash, as the conversion recorded it
        assert blob["meta"]["upgraded_from"] == {"format": 2, "config_hash": old["config_hash"]}
        upgraded = script.upgraded_blob(old, path.name)
        assert upgraded["config"] == cfg and upgraded["config_hash"] == blob["config_hash"]
        assert upgraded["meta"] == blob["meta"]
        assert upgraded["state_dict"].keys() == blob["state_dict"].keys()
        assert all(torch.equal(v, blob["state_dict"][k]) for k, v in upgraded["state_dict"].items())


# --- shipped weights -------------------------------------------------------------------------


@needs_weights
def test_shipped_weights_plan_deterministically(shard: dict[str, np.ndarray]) -> None:
    model, meta = load_model(SHIPPED_WEIGHTS)
    assert SHIPPED_WEIGHTS.stat().st_size <= 20 * 2**20
    a = model.plan(shard["points"], shard["normals"], rng=np.random.default_rng(3))
    b = model.plan(shard["points"], shard["normals"], rng=np.random.default_rng(3))
    assert len(a.grasps) > 0
    assert np.array_equal(a.grasps.to_array(), b.grasps.to_array())
    assert np.all(np.diff(a.grasps.scores) <= 1e-12)  # ranked best first
    assert np.all((a.f >= 0) & (a.f <= 1))


@needs_weights
@pytest.mark.parametrize("which", ["ncd", "ncd-evidence"])
def test_ncd_separates_grasps_through_and_around_an_isolated_box(which: str) -> None:
    """A 6 cm box on the table: grasps whose fingers pass through it collide, grasps that
    straddle it from above (opening 8 cm) are free; NCD must agree with the exact check."""
    import trimesh

    from ncd_bench.collision import PointIndex, grasp_collides
    from ncd_bench.models.policy import SHIPPED_EVIDENCE_WEIGHTS

    model, _ = load_model(SHIPPED_WEIGHTS if which == "ncd" else SHIPPED_EVIDENCE_WEIGHTS)
    box = trimesh.creation.box((0.06, 0.06, 0.06))
    box.apply_translation((0.0, 0.0, 0.03))
    pts, idx = trimesh.sample.sample_surface_even(box, 6000, seed=0)
    nrm = box.face_normals[idx]
    keep = pts[:, 2] > 1e-4  # the camera does not see the bottom face
    table = np.stack(np.meshgrid(np.linspace(-0.2, 0.2, 60), np.linspace(-0.2, 0.2, 60)), -1)
    table = np.column_stack([table.reshape(-1, 2), np.zeros(3600)])
    table = table[(np.abs(table[:, 0]) > 0.035) | (np.abs(table[:, 1]) > 0.035)]
    cloud = np.concatenate([pts[keep], table]).astype(np.float32)
    normals = np.concatenate([nrm[keep], np.tile([0.0, 0.0, 1.0], (len(table), 1))])
    # closing axis along a face normal (phi = 0 or pi/2), fingers 1-2 cm outside the faces
    free = GraspBatch.from_array(
        [
            [0.0, 0.0, 0.045, 0.0, 0.0, -1.0, a, w, 0.02]
            for a in (0.0, 1.5708)
            for w in (0.08, 0.075)
        ]
    )
    # same approach, fingers 1-1.5 cm inside the box (width 3-4 cm < 6 cm): through it
    through = GraspBatch.from_array(
        [[0.0, 0.0, 0.045, 0.0, 0.0, -1.0, a, w, 0.02] for a in (0.0, 1.5708) for w in (0.03, 0.04)]
    )
    grasps = GraspBatch.concatenate([free, through])
    exact = grasp_collides(cloud, grasps)
    assert not exact[:4].any() and exact[4:].all()
    with torch.no_grad():
        p, n = torch.from_numpy(cloud), torch.from_numpy(normals.astype(np.float32))
        index = PointIndex(cloud.astype(np.float64)) if model.cfg.ncd_evidence else None
        f = torch.sigmoid(
            model.ncd(model.fields(p, n), torch.from_numpy(grasps.to_array()).float(), index)
        )
    assert bool((f[:4] > 0.5).all()) and bool((f[4:] < 0.5).all()), f


@needs_weights
def test_shipped_evidence_weights_keep_the_ncd_detector(shard: dict[str, np.ndarray]) -> None:
    # ncd-evidence retrained only the NCD decoder of the shipped ncd weights: the same
    # candidates and s_grasp, another f; all shipped weights together stay within 20 MiB.
    from ncd_bench.models.policy import SHIPPED_EVIDENCE_WEIGHTS

    base, _ = load_model(SHIPPED_WEIGHTS)
    model, meta = load_model(SHIPPED_EVIDENCE_WEIGHTS)
    assert model.cfg.ncd_evidence and meta["train_config"]["train_only_ncd"]
    a, b = base.state_dict(), model.state_dict()
    assert all(torch.equal(v, a[k]) for k, v in b.items() if not k.startswith("ncd."))
    pa = base.plan(shard["points"], shard["normals"])
    pb = model.plan(shard["points"], shard["normals"])
    assert np.array_equal(pa.candidates.to_array(), pb.candidates.to_array())
    assert np.array_equal(pa.s_grasp, pb.s_grasp) and not np.array_equal(pa.f, pb.f)
    assert sum(w.stat().st_size for w in SHIPPED_WEIGHTS.parent.glob("*.pt")) <= 20 * 2**20


# --- inference, loading errors, the body NCD -------------------------------------------------


def test_bf16_decoder_agrees_with_float32_or_says_it_falls_back(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    from ncd_bench.models import ncd as ncd_module

    torch.manual_seed(0)
    model = NCDGraspNet().eval()
    pts = torch.rand(3000, 3) * torch.tensor([0.3, 0.3, 0.1]) - torch.tensor([0.15, 0.15, 0.0])
    nrm = torch.nn.functional.normalize(torch.randn(3000, 3), dim=1)
    g = torch.tensor([[0.0, 0.0, 0.05, 0.0, 0.0, -1.0, 0.3, 0.05, 0.02]]).repeat(256, 1)
    g[:, :3] += torch.randn(256, 3) * 0.03
    with torch.no_grad():
        fields = model.fields(pts, nrm)
        ref = model.ncd(fields, g)
        with ncd_module.decoder_precision(True):
            low = model.ncd(fields, g)
        assert low.dtype == torch.float32
        if ncd_module.bf16_supported():
            assert torch.allclose(torch.sigmoid(low), torch.sigmoid(ref), atol=0.02)
        monkeypatch.setattr(ncd_module, "bf16_supported", lambda: False)
        with caplog.at_level("WARNING"), ncd_module.decoder_precision(True):
            same = model.ncd(fields, g)
    assert torch.equal(same, ref)
    assert "float32" in caplog.text


def test_weights_that_do_not_fit_the_network_are_one_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "m.pt"
    save_model(path, NCDGraspNet())
    blob = torch.load(path, weights_only=True)
    key = next(iter(blob["state_dict"]))
    blob["state_dict"][key] = torch.zeros(3)  # another version's layer shape
    torch.save(blob, path)
    with pytest.raises(NcdBenchError, match="do not fit"):
        load_model(path)
    path.write_text("not a torch file")
    with pytest.raises(NcdBenchError, match="not an ncd-bench weight file"):
        load_model(path)


def test_untrained_model_still_plans_and_refine_raises_f(shard: dict[str, np.ndarray]) -> None:
    """Low graspness everywhere (an untrained net) still gives seeds (min_candidates), and the
    refinement steps never lower the NCD's f of the grasps they move."""
    from ncd_bench.models.network import InferenceConfig

    torch.manual_seed(0)
    model = NCDGraspNet().eval()
    # objectness logits of an untrained net sit near 0.5: accept every point as an object
    cfg = InferenceConfig(objectness_threshold=0.0, num_seeds=32)
    r = model.plan(shard["points"], shard["normals"], cfg=cfg)
    assert len(r.candidates) > 0
    r2 = model.plan(
        shard["points"], shard["normals"], cfg=replace(cfg, refine_steps=4, refine_top=8)
    )
    top = np.argsort(-(r.s_grasp * r.f))[:8]
    assert np.all(r2.f[top] >= r.f[top] - 1e-3)


def test_body_keypoints_add_points_inside_the_palm_housing() -> None:
    from ncd_bench.collision import housing_collisions
    from ncd_bench.models.ncd import NUM_KEYPOINTS, num_keypoints

    g = torch.tensor([[0.0, 0.0, 0.1, 0.0, 0.0, -1.0, 0.3, 0.04, 0.02]])
    gsr, body = gsr_keypoints(g), gsr_keypoints(g, "body")
    assert gsr.shape[1] == NUM_KEYPOINTS and body.shape[1] == num_keypoints("body") > NUM_KEYPOINTS
    assert torch.equal(body[:, :NUM_KEYPOINTS], gsr)  # the GSR's come first, unchanged
    extra = body[0, NUM_KEYPOINTS:].double().numpy()
    for p in extra:
        assert housing_collisions(p[None], g.double().numpy())[0] == 1


def test_init_from_widens_a_gsr_ncd_into_a_body_one_with_the_same_output() -> None:
    from ncd_bench.models.network import ModelConfig, init_from

    torch.manual_seed(0)
    source = NCDGraspNet().eval()
    body = NCDGraspNet(ModelConfig(ncd_region="body")).eval()
    init_from(body, source)
    pts = torch.rand(500, 3) * torch.tensor([0.3, 0.3, 0.1]) + torch.tensor([-0.15, -0.15, 0.0])
    nrm = torch.nn.functional.normalize(torch.randn(500, 3), dim=1)
    g = torch.tensor([[0.0, 0.0, 0.05, 0.0, 0.0, -1.0, 0.3, 0.04, 0.02]] * 3)
    g[:, 0] = torch.tensor([-0.05, 0.0, 0.05])
    with torch.no_grad():
        want = source.ncd(source.fields(pts, nrm), g)
        got = body.ncd(body.fields(pts, nrm), g)
    assert torch.allclose(got, want, atol=1e-5)
    with pytest.raises(NcdBenchError, match="init weights"):
        init_from(source, body)  # a body NCD cannot start a GSR one
    with pytest.raises(ConfigError, match="ncd_region"):
        ModelConfig(ncd_region="arm")


@pytest.mark.skipif(
    not (
        SHIPPED_WEIGHTS.is_file() and SHIPPED_WEIGHTS.with_name("ncd_procedural_body.pt").is_file()
    ),
    reason="no shipped weights (make train)",
)
def test_body_ncd_flags_a_neighbour_in_the_palm_housing_that_the_gsr_misses() -> None:
    """A 6 cm box grasped from above, a tall neighbour 2.5 cm beside the finger plane: outside
    the paper's 2 cm GSR, inside the 7.5 cm tall housing. The body NCD calls the grasp
    colliding, the paper-GSR NCD free; with the neighbour 7 cm away both call it free."""
    import trimesh

    from ncd_bench.collision import region_collides
    from ncd_bench.models.policy import SHIPPED_BODY_WEIGHTS

    body, _ = load_model(SHIPPED_BODY_WEIGHTS)
    gsr, _ = load_model(SHIPPED_WEIGHTS)
    assert body.cfg.ncd_region == "body" and gsr.cfg.ncd_region == "gsr"
    assert SHIPPED_WEIGHTS.stat().st_size + SHIPPED_BODY_WEIGHTS.stat().st_size <= 20 * 2**20
    grasp = GraspBatch.from_array([[0.0, 0.0, 0.045, 0.0, 0.0, -1.0, 0.0, 0.08, 0.02]])
    normal_axis = grasp.rotations()[0][:, 2]  # the grasp's z: off the finger plane

    def f_of(model: NCDGraspNet, cloud: np.ndarray, normals: np.ndarray) -> float:
        with torch.no_grad():
            fields = model.fields(torch.from_numpy(cloud), torch.from_numpy(normals))
            return float(
                torch.sigmoid(model.ncd(fields, torch.from_numpy(grasp.to_array()).float()))[0]
            )

    for gap, inside in ((0.025, True), (0.07, False)):
        target = trimesh.creation.box((0.06, 0.06, 0.06))
        target.apply_translation((0.0, 0.0, 0.03))
        neighbour = trimesh.creation.box((0.04, 0.04, 0.13))
        centre = normal_axis * (gap + 0.02)
        neighbour.apply_translation((centre[0], centre[1], 0.065))
        parts = [trimesh.sample.sample_surface_even(m, 6000, seed=0) for m in (target, neighbour)]
        meshes = (target, neighbour)
        pts = np.concatenate([p for p, _ in parts])
        nrm = np.concatenate([m.face_normals[i] for m, (_, i) in zip(meshes, parts, strict=True)])
        keep = pts[:, 2] > 1e-4  # the camera does not see the bottom faces
        table = np.stack(np.meshgrid(*[np.linspace(-0.2, 0.2, 60)] * 2), -1).reshape(-1, 2)
        table = np.column_stack([table, np.zeros(len(table))])
        cloud = np.concatenate([pts[keep], table]).astype(np.float32)
        normals = np.concatenate([nrm[keep], np.tile([0.0, 0.0, 1.0], (len(table), 1))])
        normals = normals.astype(np.float32)
        exact = cloud.astype(np.float64)
        assert not grasp_collides(exact, grasp)[0]
        assert region_collides(exact, grasp, "body")[0] == inside
        assert (f_of(body, cloud, normals) < 0.5) == inside, gap
        assert f_of(gsr, cloud, normals) > 0.5, gap


# --- NCD with observed-cloud evidence (ncd-evidence) -----------------------------------------


def _box_cloud(n: int = 4000) -> np.ndarray:
    """Points on the faces of a 4 x 4 x 8 cm box standing at the origin."""
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.02, -0.02, 0.0], [0.02, 0.02, 0.08], size=(n, 3))
    axis = rng.integers(0, 2, size=n)  # onto an x or a y face
    side = rng.choice([-0.02, 0.02], size=n)
    pts[np.arange(n), axis] = side
    return pts


def test_observed_evidence_counts_points_in_the_grown_gsr() -> None:
    from ncd_bench.collision import PointIndex, gsr_counts
    from ncd_bench.gripper import ROBOTIQ_2F85
    from ncd_bench.gsr import grown_gsr
    from ncd_bench.models.ncd import observed_evidence

    cloud = _box_cloud()
    # from above, fingers closing along world y: around the box (w 6 cm), and with w 3 cm,
    # where the fingers (y in 1.5-2.5 cm) cut through its faces at y = +-2 cm
    g = torch.tensor(
        [[0.0, 0.0, 0.08, 0.0, 0.0, -1.0, 0.0, 0.06, 0.03], [0, 0, 0.08, 0, 0, -1.0, 0, 0.03, 0.03]]
    )
    grows = (-0.002, 0.0, 0.002)
    ev = observed_evidence(PointIndex(cloud), g, grows)
    assert ev.shape == (2, 6) and ev.dtype == torch.float32
    batch = GraspBatch.from_array(g.double().numpy())
    for k, grow in enumerate(grows):
        c = gsr_counts(cloud, *grown_gsr(batch, ROBOTIQ_2F85, grow))
        assert np.allclose(ev[:, 2 * k].numpy(), np.log1p(c.collisions), atol=1e-6)
        assert np.allclose(ev[:, 2 * k + 1].numpy(), np.log1p(c.closing), atol=1e-6)
    gsr, closing = ev[:, 0::2], ev[:, 1::2]
    assert gsr[0, 1] == 0 and gsr[1, 1] > 3  # around: nothing in the GSR; through: the faces
    assert (gsr[:, 0] <= gsr[:, 1]).all() and (gsr[:, 1] <= gsr[:, 2]).all()  # nested regions
    assert closing[0, 1] > 3  # the box between the fingers of the grasp around it


def test_evidence_ncd_starts_as_its_paper_ncd_and_needs_the_cloud() -> None:
    from ncd_bench.collision import PointIndex
    from ncd_bench.models.network import ModelConfig, init_from

    torch.manual_seed(0)
    source = NCDGraspNet().eval()
    cfg = ModelConfig(ncd_evidence=(-0.002, 0.0, 0.002))
    model = NCDGraspNet(cfg).eval()
    assert model.ncd.input_dim == source.ncd.input_dim + 6
    init_from(model, source)
    cloud = _box_cloud()
    pts = torch.from_numpy(cloud.astype(np.float32))
    nrm = torch.nn.functional.normalize(torch.randn(len(cloud), 3), dim=1)
    g = torch.tensor([[0.0, 0.0, 0.08, 0.0, 0.0, -1.0, 0.0, 0.02, 0.03]] * 2)
    g[1, 7] = 0.06
    with torch.no_grad():
        want = source.ncd(source.fields(pts, nrm), g)
        got = model.ncd(model.fields(pts, nrm), g, PointIndex(cloud))
        with pytest.raises(ValueError, match="pass cloud"):
            model.ncd(model.fields(pts, nrm), g)
    assert torch.allclose(got, want, atol=1e-5)  # the evidence's weights start at zero
    with pytest.raises(NcdBenchError, match="init weights"):
        init_from(source, model)  # evidence cannot be dropped
    plan = model.plan(cloud, nrm.numpy())  # plan counts the whole cloud itself
    assert len(plan.candidates) == len(plan.f) and np.isfinite(plan.f).all()
    # The option is stored, as every key; bad growths are clear errors.
    assert ModelConfig().to_dict()["ncd_evidence"] == [] and cfg.to_dict()["ncd_evidence"]
    with pytest.raises(ConfigError, match="ncd_evidence"):
        ModelConfig(ncd_evidence=(0.05,))
    with pytest.raises(ConfigError, match="ncd_evidence"):
        ModelConfig(ncd_evidence=(float("nan"),))
    with pytest.raises(ConfigError, match="ncd_evidence"):
        ModelConfig(ncd_evidence=(-0.005,))  # the fingers' boxes would vanish
    # Counts scale with the cloud's density: inference counts at the training shards'.
    assert ModelConfig().ncd_evidence_points == DatagenConfig().max_points
    small = NCDGraspNet(dataclasses.replace(cfg, ncd_evidence_points=1000)).eval()
    small.load_state_dict(model.state_dict())
    dense = np.concatenate([cloud, cloud + 1e-4, cloud - 1e-4])  # 12,000 distinct points
    a = small.plan(dense, np.concatenate([nrm.numpy()] * 3), rng=np.random.default_rng(1))
    b = small.plan(dense, np.concatenate([nrm.numpy()] * 3), rng=np.random.default_rng(1))
    assert np.array_equal(a.f, b.f)
    picked = small.evidence_cloud(dense, np.random.default_rng(2)).points
    assert len(picked) == 1000 and len(np.unique(picked, axis=0)) == len(picked)
    with pytest.raises(ConfigError, match="ncd_region: gsr"):
        ModelConfig(ncd_evidence=(0.0,), ncd_region="body")
