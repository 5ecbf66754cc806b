"""The public GraspSimulator API: scenes, prior, trials, validation, pictures."""

import numpy as np
import pytest
import torch

from simulators.grasping import REASONS, GraspSimulator, Outcome, Scene, top_down_quaternion
from simulators.grasping.vis import render_grasp


@pytest.fixture(scope="module")
def sim():
    with GraspSimulator("train") as s:
        yield s


@pytest.fixture(scope="module")
def scene(sim) -> Scene:
    return sim.sample_scene(seed=4)


def test_scene_holds_the_observation(scene):
    assert scene.tsdf.shape == (40, 40, 40) and scene.tsdf.dtype == np.float32
    assert scene.tsdf.min() >= -1.0 and scene.tsdf.max() <= 1.0
    assert scene.tsdf_fine.shape == (120, 120, 120) and scene.tsdf_fine.dtype == np.float32
    low, high = scene.bbox
    assert low.shape == high.shape == (3,) and np.all(high > low)
    assert scene.object_pose.shape == (4,) and scene.object_pose.dtype == np.float32
    assert scene.depths.shape[0] == scene.extrinsics.shape[0] == 6
    # the bounding box holds the object's true position
    p = scene.latent.object_position()
    assert np.all(p[:2] > low[:2] - 0.01) and np.all(p[:2] < high[:2] + 0.01)


def test_same_seed_gives_same_tsdf_and_outcomes(sim, scene):
    again = sim.sample_scene(seed=4)
    assert again.latent == scene.latent
    np.testing.assert_array_equal(again.tsdf, scene.tsdf)
    hs = sim.prior(scene).sample((12,))
    with GraspSimulator("train") as other:
        third = other.sample_scene(seed=4)
        np.testing.assert_array_equal(third.tsdf, scene.tsdf)
        assert other.simulate_many(hs, third) == sim.simulate_many(hs, scene)
    assert sim.sample_scene(seed=5).latent != scene.latent


def test_prior_samples_lie_in_the_bbox_and_on_s3(sim, scene):
    prior = sim.prior(scene)
    assert prior.event_shape == (7,)
    h = prior.sample((2000,))
    low, high = (torch.as_tensor(b, dtype=h.dtype) for b in scene.bbox)
    assert torch.all(h[:, :3] >= low - 1e-6) and torch.all(h[:, :3] <= high + 1e-6)
    assert torch.allclose(h[:, 3:].norm(dim=1), torch.ones(2000), atol=1e-5)
    assert torch.isfinite(prior.log_prob(h)).all()


def test_prior_grasps_are_seeded_and_leave_the_callers_stream(sim, scene):
    torch.manual_seed(123)
    expected_next = torch.rand(3)
    torch.manual_seed(123)
    hs = sim.prior_grasps(scene, 16, seed=7)
    assert hs.shape == (16, 7) and hs.dtype == np.float64
    assert torch.equal(torch.rand(3), expected_next)  # the caller's stream went on untouched
    np.testing.assert_array_equal(sim.prior_grasps(scene, 16, seed=7), hs)
    assert not np.array_equal(sim.prior_grasps(scene, 16, seed=8), hs)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(7)
        np.testing.assert_array_equal(sim.prior(scene).sample((16,)).double().numpy(), hs)


def test_simulate_many_runs_in_one_world(sim, scene):
    sim.simulate(np.r_[scene.bbox[0], top_down_quaternion()], scene)
    world, body = sim._world, sim._world.object_id
    hs = sim.prior(scene).sample((12,))
    outs = sim.simulate_many(hs, scene)
    assert len(outs) == 12 and all(isinstance(o, Outcome) and o.reason in REASONS for o in outs)
    assert all(o.success == (o.reason == "success") for o in outs)
    assert sim._world is world and sim._world.object_id == body  # reset, not rebuilt
    single = sim.simulate(hs[3], scene)
    assert single == outs[3]


def test_centred_top_down_grasp_succeeds(sim, scene):
    low, high = scene.bbox
    centre = np.r_[(low[:2] + high[:2]) / 2, 0.5 * high[2]]
    outs = [
        sim.simulate(np.r_[centre, top_down_quaternion(yaw)], scene)
        for yaw in np.linspace(0, np.pi, 4, endpoint=False)
    ]
    assert any(o.success for o in outs), outs


def test_bad_input_raises(sim, scene):
    good = np.r_[scene.bbox[0], top_down_quaternion()]
    with pytest.raises(ValueError, match="NaN"):
        sim.simulate(np.r_[np.nan, good[1:]], scene)
    with pytest.raises(ValueError, match="quaternion"):
        sim.simulate(np.r_[good[:3], 0.5, 0.5, 0.5, 0.6], scene)
    with pytest.raises(ValueError, match="shape"):
        sim.simulate(good[:6], scene)
    with pytest.raises(ValueError, match="simulate_many"):
        sim.simulate(np.stack([good, good]), scene)
    with pytest.raises(ValueError, match="shape"):
        sim.simulate_many(np.zeros((3, 4)), scene)
    with pytest.raises(ValueError, match="unknown object set"):
        GraspSimulator("no-such-set")
    with pytest.raises(FileNotFoundError, match="/no/such/folder does not exist"):
        GraspSimulator("/no/such/folder")
    for seed in (-1, 2.7, "3", True):  # never a scene of another seed (2.7 was scene 2)
        with pytest.raises(ValueError, match=r"scene seed must be an int >= 0, got"):
            sim.sample_scene(seed)
    assert sim.sample_scene(np.int64(4)).latent == scene.latent
    assert sim.prior_grasps(scene, 0, seed=0).shape == (0, 7)
    with pytest.raises(ValueError, match="sample_shape must hold sizes >= 0"):
        sim.prior_grasps(scene, -2, seed=0)


def test_render_grasp_writes_a_png(sim, scene, tmp_path):
    low, high = scene.bbox
    h = np.r_[(low + high) / 2, top_down_quaternion(0.3)]
    path = tmp_path / "grasp.png"
    outcome = render_grasp(sim, scene, h, path, width=160, height=120)
    assert outcome.reason in REASONS
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
