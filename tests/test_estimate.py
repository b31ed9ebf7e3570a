"""End to end through the 3D stage with the shipped weights, on synthetic scenes the training never saw."""

import numpy as np
import pytest
import torch

from voxeltrack.checkpoint import load_weights
from voxeltrack.estimate import PoseEstimator, apply_root_rule
from voxeltrack.skeleton import ROOT
from voxeltrack.training.synthetic import Corruption, floor_space, make_scene, random_rig

VOXEL_MM = 62.5


@pytest.fixture(scope="module")
def estimator() -> PoseEstimator:
    jen, arn, _ = load_weights()
    return PoseEstimator(jen, arn)


def _size(scene) -> tuple[int, int]:
    return int(scene.heatmaps.shape[-1]), int(scene.heatmaps.shape[-2])


def _scene(seed: int, people: int, corruption: Corruption):
    rng = np.random.default_rng(seed)
    cams = random_rig(rng, num_cameras=5)
    space = floor_space()
    return make_scene(rng, cams, space, num_people=people, corruption=corruption)


def test_clean_scene_is_recovered_within_one_voxel(estimator):
    scene = _scene(424242, 3, Corruption.clean())
    rig = estimator.rig(scene.cameras, scene.space, _size(scene))
    est = estimator.estimate(rig, apply_root_rule(scene.heatmaps.clone()))
    seen = scene.visible[:, :, ROOT].sum(0) >= 2
    gt = scene.poses[seen]
    assert len(est.poses) >= len(gt)
    for pose in gt:
        errors = np.linalg.norm(est.poses.joints - pose[None], axis=-1).mean(-1)  # (P,)
        assert errors.min() < VOXEL_MM, f"best match {errors.min():.1f} mm"


def test_estimate_reports_intermediates(estimator):
    scene = _scene(5150, 2, Corruption.default())
    rig = estimator.rig(scene.cameras, scene.space, _size(scene))
    est = estimator.estimate(rig, apply_root_rule(scene.heatmaps.clone()))
    assert est.voxel_coords.shape[1] == 3 and len(est.voxel_coords) == len(est.voxel_values) > 0
    assert np.all(est.voxel_values >= 0.15)
    assert est.root_peaks.shape == (len(est.poses), 3)
    assert set(est.timings_ms) == {"volume", "jen", "peaks", "arn"}


def test_dense_and_sparse_jen_find_the_same_people(estimator):
    from dataclasses import replace

    scene = _scene(77, 3, Corruption.clean())
    dense = PoseEstimator(estimator.jen, estimator.arn, replace(estimator.config, jen_mode="dense"))
    rig = estimator.rig(scene.cameras, scene.space, _size(scene))
    hm = apply_root_rule(scene.heatmaps.clone())
    a = estimator.estimate(rig, hm)
    b = dense.estimate(rig, hm)
    assert len(a.poses) == len(b.poses)
    d = np.linalg.norm(a.root_peaks[:, None] - b.root_peaks[None], axis=-1).min(1)
    assert np.all(d < 200.0)


def test_no_heatmaps_no_people(estimator):
    scene = _scene(1, 1, Corruption.clean())
    rig = estimator.rig(scene.cameras, scene.space, _size(scene))
    est = estimator.estimate(rig, torch.zeros_like(scene.heatmaps))
    assert len(est.poses) == 0 and len(est.voxel_coords) == 0


def test_max_pool_equals_torch_max_pool():
    import torch.nn.functional as F

    from voxeltrack.volume import max_pool

    maps = torch.rand(3, 37, 50)
    for k in (1, 2, 5, 9):
        assert torch.equal(max_pool(maps, k), F.max_pool2d(maps, k, k, ceil_mode=True))


def test_a_blob_in_one_view_activates_no_voxel(estimator):
    """A lone ray: one view's blob, the other views empty. Its mean over the views that see a voxel passes the
    threshold where only two views see it, but no voxel has a second view's blob, so none is active."""
    from dataclasses import replace

    scene = _scene(9, 1, Corruption.clean())
    hm = torch.zeros_like(scene.heatmaps)
    hm[0] = scene.heatmaps[0]
    rig = estimator.rig(scene.cameras, scene.space, _size(scene))
    assert len(estimator.estimate(rig, apply_root_rule(hm.clone())).voxel_coords) == 0
    lone = PoseEstimator(estimator.jen, estimator.arn, replace(estimator.config, min_hits=1, min_hit_fraction=0.0))
    lone_rig = lone.rig(scene.cameras, scene.space, _size(scene))  # the rig holds the per-voxel hit counts
    assert len(lone.estimate(lone_rig, apply_root_rule(hm.clone())).voxel_coords) > 0


def test_bfloat16_networks_find_the_same_people_as_float32():
    from voxeltrack.estimate import EstimatorConfig

    jen, arn, _ = load_weights()
    scene = _scene(99, 4, Corruption.default())
    heatmaps = apply_root_rule(scene.heatmaps.clone())
    out = {}
    for precision in ("float32", "bfloat16"):
        est = PoseEstimator(jen, arn, EstimatorConfig(precision=precision))
        assert est.dtype == getattr(torch, precision)
        out[precision] = est.estimate(est.rig(scene.cameras, scene.space, _size(scene)), heatmaps.clone())
    a, b = out["float32"], out["bfloat16"]
    assert len(a.poses) == len(b.poses) > 0
    assert np.abs(a.root_peaks - b.root_peaks).max() < 5.0  # the same peaks, sub-voxel refined alike
    # bfloat16 keeps 8 bits of mantissa: ARN's soft-argmax moves by millimetres, not voxels.
    assert np.abs(a.poses.joints - b.poses.joints).max() < 20.0
    assert next(jen.parameters()).dtype == torch.float32  # the caller's networks are left as they were


def test_a_voxel_needs_blobs_in_half_the_views_that_see_it(estimator):
    """Two views' blobs among six views: a crossing of two rays. Where five or six views see a voxel, two hits
    are not half of them, so only voxels that at most four views see can be active; without the share rule,
    voxels that all six see are."""
    from dataclasses import replace

    rng = np.random.default_rng(31)
    cams = random_rig(rng, num_cameras=6)
    scene = make_scene(rng, cams, floor_space(), num_people=1, corruption=Corruption.clean())
    hm = torch.zeros_like(scene.heatmaps)
    hm[:2] = scene.heatmaps[:2]
    rig = estimator.rig(scene.cameras, scene.space, _size(scene))
    seen = torch.zeros(rig.root_space.num_voxels, dtype=torch.int64)
    seen[rig.root_index] = rig.root_grid.seen.sum(0)
    X, Y, Z = rig.root_space.shape

    def seen_by(est) -> np.ndarray:
        c = torch.as_tensor(est.voxel_coords)
        return seen[c[:, 0] * Y * Z + c[:, 1] * Z + c[:, 2]].numpy()

    shared = seen_by(estimator.estimate(rig, apply_root_rule(hm.clone())))
    assert np.all(shared <= 4)
    plain = PoseEstimator(estimator.jen, estimator.arn, replace(estimator.config, min_hit_fraction=0.0))
    assert np.any(
        seen_by(plain.estimate(plain.rig(scene.cameras, scene.space, _size(scene)), apply_root_rule(hm.clone()))) >= 5
    )


@pytest.mark.parametrize("grouping", ["grouped", "ungrouped"])
def test_two_people_under_one_root_peak_are_both_estimated(estimator, grouping):
    from dataclasses import replace

    from voxeltrack.io.detections import ungrouped
    from voxeltrack.refine import RefineConfig
    from voxeltrack.training.synthetic import Placement

    rng = np.random.default_rng(31)
    cams = random_rig(rng, num_cameras=5)
    scene = make_scene(
        rng, cams, floor_space(), num_people=2, corruption=Corruption.clean(), placement=Placement.close_groups(),
        render="detections",
    )  # fmt: skip
    views = scene.detections if grouping == "grouped" else tuple(ungrouped(v) for v in scene.detections)
    # An NMS window wider than the pair leaves JEN one root peak for both, as a close group does on real rigs.
    one_peak = replace(estimator.config, peak_window_mm=2600.0)
    hm = apply_root_rule(scene.heatmaps.clone())
    found = []
    for recover in (True, False):
        cfg = replace(one_peak, refine=RefineConfig(recover_missed=recover))
        est = PoseEstimator(estimator.jen, estimator.arn, cfg)
        rig = est.rig(scene.cameras, scene.space, _size(scene))
        found.append(est.estimate(rig, hm, views=views).poses.joints)
    assert len(found[1]) == 1  # the premise: one peak, one pose
    assert len(found[0]) == 2
    err = np.linalg.norm(found[0][:, None] - scene.poses[None], axis=-1).mean(-1)  # (P, G)
    assert sorted(err.argmin(1).tolist()) == [0, 1]  # one pose each
    assert err.min(1).max() < 40.0, err


def test_the_estimate_reports_the_evidence_behind_each_joint(estimator):
    from voxeltrack.io.detections import ungrouped

    rng = np.random.default_rng(12)
    scene = make_scene(
        rng, random_rig(rng, num_cameras=5), floor_space(), num_people=2, corruption=Corruption.clean(),
        render="detections",
    )  # fmt: skip
    rig = estimator.rig(scene.cameras, scene.space, _size(scene))
    hm = apply_root_rule(scene.heatmaps.clone())
    est = estimator.estimate(rig, hm, views=tuple(ungrouped(v) for v in scene.detections))
    assert est.support.shape == est.poses.joints.shape[:2]
    assert np.median(est.support) >= 3  # clean detections in five views: most joints solved from three or more
    # Every true joint seen by two views or more has a 3D joint triangulated from its candidates near it.
    for j, points in est.joint_points.items():
        seen = scene.visible[:, :, j].sum(0) >= 2
        near = np.linalg.norm(scene.poses[seen, j][:, None] - points[None], axis=-1).min(1)
        assert (near < 30.0).all(), (j, near)
    assert len(est.joint_points) >= 12
    bare = estimator.estimate(rig, hm)  # no detections: nothing refined, no evidence
    assert not bare.support.any() and bare.support.shape == bare.poses.joints.shape[:2] and not bare.joint_points


def test_one_person_alone_gets_the_joints_a_batch_would_give(estimator):
    scene = _scene(5150, 2, Corruption.default())
    rig = estimator.rig(scene.cameras, scene.space, _size(scene))
    hm = apply_root_rule(scene.heatmaps.clone())
    centers = torch.as_tensor(scene.poses[:, ROOT], dtype=torch.float32)
    with torch.inference_mode():
        both = estimator.joints_at(rig, hm, centers)
        alone = estimator.joints_at(rig, hm, centers[:1])  # a lone cube runs as a batch of two (speed), same answer
    assert alone.shape == (1, *both.shape[1:])
    np.testing.assert_allclose(alone[0].numpy(), both[0].numpy(), atol=0.05)


def test_learned_window_step_runs_the_reduced_precision_network():
    from voxeltrack.estimate import EstimatorConfig

    jen, arn, _ = load_weights()
    scene = _scene(99, 2, Corruption.default())
    heatmaps = apply_root_rule(scene.heatmaps.clone())
    est = PoseEstimator(jen, arn, EstimatorConfig(precision="bfloat16", window_mode="learned"))
    ran: dict[str, list[torch.dtype]] = {"as run": [], "as given": []}
    for name, net in (("as run", est._arn), ("as given", est.arn)):
        net.window.register_forward_hook(lambda _m, inputs, _o, name=name: ran[name].append(inputs[0].dtype))
    out = est.estimate(est.rig(scene.cameras, scene.space, _size(scene)), heatmaps)
    assert len(out.poses) > 0 and out.poses.joints.dtype == np.float64 and np.isfinite(out.poses.joints).all()
    assert ran == {"as run": [torch.bfloat16] * est.config.window_passes, "as given": []}


def test_root_volume_as_sampling_every_voxel(estimator):
    """The root volume samples only the voxels enough views may have a blob at (``volume.reach_counts``): the
    same active voxels and features as the max-over-joints test sampled at every voxel the rig has."""
    import torch.nn.functional as F

    from voxeltrack.estimate import root_volume
    from voxeltrack.volume import SamplingGrid, backproject, pool_views

    cfg = estimator.config
    for seed in (3, 4):
        rng = np.random.default_rng(seed)
        cams = random_rig(rng, num_cameras=6)
        scene = make_scene(rng, cams, floor_space(), num_people=5, corruption=Corruption.default())
        rig = estimator.rig(scene.cameras, scene.space, _size(scene))
        pooled = pool_views(apply_root_rule(scene.heatmaps.clone()), rig.root_pool)
        grid = rig.root_grid
        per_view = torch.stack(
            [
                F.grid_sample(p.amax(0)[None, None], grid.grid[v][None, None], align_corners=False)[0, 0, 0]
                for v, p in enumerate(pooled)
            ]
        )
        hits = (per_view >= cfg.threshold).sum(0)
        every = torch.nonzero((hits >= rig.root_min_hits) & (per_view.sum(0) >= rig.root_min_sum)).squeeze(1)
        feats = backproject(pooled, SamplingGrid(grid=grid.grid[:, every], seen=grid.seen[:, every]))
        keep = feats.amax(1) > 0
        coords, got = root_volume(rig, pooled, cfg)
        X, Y, Z = rig.root_space.shape
        assert torch.equal(coords[:, 0] * Y * Z + coords[:, 1] * Z + coords[:, 2], rig.root_index[every[keep]])
        assert torch.equal(got, feats[keep])
        assert len(coords) > 100
