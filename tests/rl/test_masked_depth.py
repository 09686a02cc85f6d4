"""The masked-depth baseline: the twin's ray-cast image on known geometry, the render down-sampling,
the observation groups, a short training run, and the shipped planners acting deterministically."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from quadwbg_ms.paths import assets_dir
from quadwbg_ms.reach import RMConfig, cache_path, load_or_build
from quadwbg_ms.reach.supports import SupportBoxes
from quadwbg_ms.rl.masked_depth import (
    SOURCE_HEIGHT,
    SOURCE_WIDTH,
    MaskedDepthConfig,
    add_stereo_noise,
    downsample_masked_depth,
    render_cylinder_depth,
)
from quadwbg_ms.rl.planner_env import PlannerEnvConfig, PlannerTwinEnv
from quadwbg_ms.rl.planner_policy import PlannerPolicy
from quadwbg_ms.rl.vec_env import PlannerVecEnv
from quadwbg_ms.robot import spec

CFG = MaskedDepthConfig()


def _pose(x=0.0, y=0.0, z=0.0) -> torch.Tensor:
    p = torch.eye(4)[None]
    p[0, :3, 3] = torch.tensor([x, y, z])
    return p


def _cylinder_scene(distance=1.0, radius=0.05, height=0.2):
    """Camera at the origin looking along +x (camera_link axes); an upright cylinder centred on the axis."""
    return _pose(), _pose(distance, 0.0, -height / 2), torch.tensor([[2 * radius, 2 * radius, height]])


def test_ray_cast_depth_and_width_of_a_cylinder():
    camera, obj, ext = _cylinder_scene(distance=1.0, radius=0.05, height=0.2)
    img = render_cylinder_depth(camera, obj, ext, None, CFG)[0, 0]
    assert img.shape == (CFG.height, CFG.width)
    on = img > 0
    assert 0 < int(on.sum()) < on.numel() / 4
    # the pixels at the optical axis hold the nearest hit of their rays: the front of the cylinder,
    # within the ray spacing of its nearest point (depth 1 - r)
    centre = img[CFG.height // 2 - 1: CFG.height // 2 + 1, CFG.width // 2 - 1: CFG.width // 2 + 1]
    assert float(centre.min()) >= 0.95 - 1e-5 and float(centre.max()) < 0.953, centre
    # projected width: 2 r / d * f (pixels of the low-res image), within a pixel each side
    f_lo = spec.D415.ir_fx(SOURCE_WIDTH) * CFG.width / SOURCE_WIDTH
    cols = int(on.any(0).sum())
    assert abs(cols - 2 * 0.05 / 0.95 * f_lo) <= 2.0, cols
    # depth grows away from the axis on a convex surface
    row = img[CFG.height // 2]
    hit = torch.nonzero(row > 0).squeeze(1)
    assert float(row[hit[0]]) > float(row[CFG.width // 2])


def test_a_far_small_object_still_shows():
    """Min-pooling over several rays per pixel keeps an object narrower than a pixel (but wider than
    the ray spacing, half a pixel)."""
    camera, obj, ext = _cylinder_scene(distance=4.0, radius=0.04, height=0.1)  # ~0.7 low-res pixels wide
    img = render_cylinder_depth(camera, obj, ext, None, CFG)
    assert 1 <= int((img > 0).sum()) <= 4
    assert 3.96 <= float(img[img > 0].min()) < 4.0  # the front half of the cylinder


def test_support_box_occludes_only_when_in_front():
    camera, obj, ext = _cylinder_scene(distance=1.0)
    free = render_cylinder_depth(camera, obj, ext, None, CFG)
    wall = SupportBoxes(_pose(0.5)[:, None], torch.tensor([[[0.02, 0.5, 0.5]]]), torch.tensor([[True]]))
    behind = SupportBoxes(_pose(1.5)[:, None], torch.tensor([[[0.02, 0.5, 0.5]]]), torch.tensor([[True]]))
    padding = SupportBoxes(_pose(0.5)[:, None], torch.tensor([[[0.02, 0.5, 0.5]]]), torch.tensor([[False]]))
    assert int((render_cylinder_depth(camera, obj, ext, wall, CFG) > 0).sum()) == 0
    assert torch.equal(render_cylinder_depth(camera, obj, ext, behind, CFG), free)
    assert torch.equal(render_cylinder_depth(camera, obj, ext, padding, CFG), free)


def test_objects_out_of_view_or_range_give_an_empty_image():
    camera, _, ext = _cylinder_scene()
    behind = _pose(-1.0, 0.0, -0.1)
    beside = _pose(0.0, 1.0, -0.1)  # 90 degrees off the axis
    far = _pose(spec.D415.far_m + 1.0, 0.0, -0.1)
    for obj in (behind, beside, far):
        assert int((render_cylinder_depth(camera, obj, ext, None, CFG) > 0).sum()) == 0
    # a batch mixing seen and unseen objects keeps each env's own image
    objs = torch.cat([_cylinder_scene()[1], behind])
    img = render_cylinder_depth(camera.expand(2, 4, 4), objs, ext.expand(2, 3), None, CFG)
    assert int((img[0] > 0).sum()) > 0 and int((img[1] > 0).sum()) == 0


def test_object_off_axis_appears_on_the_matching_side():
    camera, _, ext = _cylinder_scene()
    left = _pose(1.0, 0.2, -0.1)  # camera_link y is left: the object shows in the image's left half
    cols = torch.nonzero((render_cylinder_depth(camera, left, ext, None, CFG)[0, 0] > 0).any(0)).squeeze(1)
    assert len(cols) and int(cols.max()) < CFG.width // 2


def test_stereo_noise_drops_pixels_and_keeps_the_background_empty():
    camera, obj, ext = _cylinder_scene(distance=0.6)
    img = render_cylinder_depth(camera, obj, ext, None, CFG)
    noisy = add_stereo_noise(img, MaskedDepthConfig(hole_probability=0.5, depth_noise_m=0.01),
                             torch.Generator().manual_seed(0))
    assert int((noisy[img == 0] != 0).sum()) == 0
    kept = int((noisy > 0).sum()) / int((img > 0).sum())
    assert 0.3 < kept < 0.7
    assert 0 < float((noisy - img)[noisy > 0].abs().mean()) < 0.05


def test_downsampling_a_render_keeps_the_nearest_target_depth_per_cell():
    depth = np.full((SOURCE_HEIGHT, SOURCE_WIDTH), 2.0, np.float32)
    mask = np.zeros_like(depth, bool)
    mask[100:140, 200:224] = True  # a target around the image centre
    depth[110, 210] = 1.5  # its nearest point
    img = downsample_masked_depth(depth, mask, CFG)
    assert img.shape == (1, 1, CFG.height, CFG.width)
    on = img[0, 0] > 0
    rows, cols = torch.nonzero(on, as_tuple=True)
    # the cells that hold target pixels: rows 100..139 and columns 200..223 of the source
    assert int(rows.min()) == 100 * CFG.height // SOURCE_HEIGHT and int(rows.max()) == 139 * CFG.height // SOURCE_HEIGHT
    assert int(cols.min()) == 200 * CFG.width // SOURCE_WIDTH and int(cols.max()) == 223 * CFG.width // SOURCE_WIDTH
    assert float(img[0, 0, 110 * CFG.height // SOURCE_HEIGHT, 210 * CFG.width // SOURCE_WIDTH]) == 1.5
    assert int((img[0, 0][on] == 2.0).sum()) == int(on.sum()) - 1
    one = np.zeros_like(mask)
    one[5, 7] = True  # a single source pixel still shows
    assert int((downsample_masked_depth(depth, one, CFG) > 0).sum()) == 1
    far = np.where(mask, 50.0, depth)  # out of the D415's range: no depth
    assert int((downsample_masked_depth(far, mask, CFG) > 0).sum()) == 0
    with pytest.raises(ValueError, match="424x240"):
        downsample_masked_depth(np.zeros((360, 640)), np.zeros((360, 640), bool), CFG)


@pytest.fixture(scope="module")
def rm(tmp_path_factory):
    if cache_path(RMConfig()).exists():
        return load_or_build(RMConfig(), progress=False)
    torch.manual_seed(0)
    coarse = RMConfig(voxel_size_m=0.1, num_orientations=64, num_samples=1_000_000)
    return load_or_build(coarse, cache_root=tmp_path_factory.mktemp("rm"), progress=False)


def test_masked_depth_observation_groups(rm):
    env = PlannerTwinEnv(PlannerEnvConfig(num_envs=8, pool_size=8, obs="masked_depth", reward="vbc"), rm)
    groups = PlannerVecEnv(env).get_observations()
    assert groups["policy"].shape == (8, 26) and groups["critic"].shape == (8, 38)
    assert groups["depth"].shape == (8, 1, CFG.height, CFG.width)
    # the actor's 1-D group is the 38-D observation without the target pose (rotation 9, translation 3)
    assert torch.equal(groups["policy"], groups["critic"][:, 12:])


def test_short_masked_depth_training_exports_a_policy(rm, tmp_path):
    from quadwbg_ms.rl.train_planner import PPOConfig, TrainPlannerConfig, run_train

    cfg = TrainPlannerConfig(reward="vbc", obs="masked_depth", num_envs=32, iterations=2, pool_size=32,
                             out=tmp_path / "md", ppo=PPOConfig(num_steps_per_env=8))
    fig = run_train(cfg, rm=rm, command="pytest")
    assert fig["obs"] == "masked_depth" and len(fig["curve"]) == 2
    policy = PlannerPolicy(tmp_path / "md")
    assert policy.obs == "masked_depth"
    obs, depth = torch.zeros(4, 38), torch.zeros(4, 1, CFG.height, CFG.width)
    depth[1, 0, 10:14, 20:26] = 1.2  # a target in view changes the action
    a = policy(obs, depth)
    assert a.shape == (4, 5) and torch.equal(a, policy(obs, depth))
    assert not torch.allclose(a[0], a[1])
    with pytest.raises(ValueError, match="masked wrist depth"):
        policy(obs)


@pytest.mark.parametrize("name", ["gorm", "vbc", "masked_depth"])
def test_shipped_planners_act_deterministically(name):
    folder = assets_dir() / "checkpoints" / f"planner_{name}"
    if not folder.is_dir():
        pytest.skip(f"{folder} is not shipped")
    policy = PlannerPolicy(folder)
    # the image it was trained on, from its config (None for a pose planner)
    assert policy.masked_depth == (CFG if policy.obs == "masked_depth" else None)
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(6, 38, generator=gen)
    depth = torch.rand(6, 1, CFG.height, CFG.width, generator=gen) * 2 if policy.obs == "masked_depth" else None
    a = policy(obs, depth)
    assert a.shape == (6, 5) and torch.isfinite(a).all()
    assert torch.equal(a, policy(obs.clone(), None if depth is None else depth.clone()))
    assert float((a - a[0]).abs().max()) > 0  # different observations, different actions


def test_look_at_turns_the_camera_onto_the_object(rm):
    env = PlannerTwinEnv(PlannerEnvConfig(num_envs=64, pool_size=64, obs="masked_depth", reward="vbc",
                                          require_candidates=False, gorm_selection="random"), rm)
    fixed = PlannerTwinEnv(PlannerEnvConfig(num_envs=64, pool_size=64, obs="masked_depth", reward="vbc",
                                            require_candidates=False, gorm_selection="random",
                                            masked_depth=MaskedDepthConfig(look_at=False)), rm)
    seen = float((env.masked_depth() > 0).flatten(1).any(1).float().mean())
    seen_fixed = float((fixed.masked_depth() > 0).flatten(1).any(1).float().mean())
    assert seen > seen_fixed + 0.15, (seen, seen_fixed)
    # the arm joints in the observation are the tracking ones (they carry the bearing), not the ready pose
    q = env.observation()[:, 15:33]
    assert float((q[:, 12:] - torch.as_tensor(spec.ARM_READY_QPOS, dtype=torch.float32)).abs().max()) > 0.3


@pytest.mark.parametrize("height", [0.0, pytest.param(0.75, marks=pytest.mark.slow)])
def test_twin_image_matches_the_maniskill_render(height):
    """The twin's ray-cast cylinder against the task's rendered depth under the true mask, from the
    task's own base and arm poses while the look-at arm tracks the cup and the body walks forward."""
    from quadwbg_ms.objects import load_catalog
    from quadwbg_ms.rl.maniskill_planner import ManiSkillPlannerEnv

    env = ManiSkillPlannerEnv(support_height=height, masked_depth=CFG)
    ious, diffs = [], []
    try:
        for seed in (0, 2):
            env.reset(seed=seed)
            ext = torch.tensor([load_catalog()[env.u.object_instance[0]]["extents_m"]], dtype=torch.float32)
            for _ in range(2):
                task = env.masked_depth()[0, 0]
                camera = env.look_at.camera_world(env.base_pose(), env.joint_positions()[:, 12:])
                twin = render_cylinder_depth(camera, env.object_pose(), ext, None, CFG)[0, 0]
                a, b = task > 0, twin > 0
                ious.append(int((a & b).sum()) / max(int((a | b).sum()), 1))
                if (a & b).any():
                    diffs.append(float((task - twin)[a & b].abs().median()))
                for _ in range(10):
                    env.step(torch.tensor([[1.0, 0.0, 0.0, 0.0, 0.0]]))
    finally:
        env.close()
    assert sum(ious) / len(ious) >= 0.5, ious
    assert diffs and max(diffs) < 0.02, diffs
