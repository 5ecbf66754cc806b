"""The hand view: the TSDF read at a lattice of points in the grasp frame."""

import math

import pytest
import torch

from sbi_manifold.rotations import axis_angle_to_quaternion
from simulators.grasping.model.hand_view import hand_view, lattice_points, sample_volumes
from simulators.grasping.model.network import VOLUMES_HELD, GraspNetworkConfig, GraspRatioNetwork

N, SIZE, ORIGIN = 20, 0.30, (-0.15, -0.15, 0.0)


def _centres():
    c = (torch.arange(N, dtype=torch.float64) + 0.5) * SIZE / N
    return torch.meshgrid(c + ORIGIN[0], c + ORIGIN[1], c + ORIGIN[2], indexing="ij")


def test_trilinear_reads_a_linear_field_exactly_and_free_space_outside():
    x, y, z = _centres()
    volumes = torch.stack([0.3 * x - 0.7 * y + 1.1 * z + 0.2, -x + 0.5 * z])  # two scenes
    g = torch.Generator().manual_seed(0)
    low = torch.tensor(ORIGIN, dtype=torch.float64) + SIZE / N  # between voxel centres
    points = low + torch.rand(2, 40, 3, generator=g, dtype=torch.float64) * (SIZE - 2 * SIZE / N)
    index = torch.tensor([1, 0])
    values = sample_volumes(volumes, index, points, SIZE, ORIGIN)
    px, py, pz = points.unbind(-1)
    expected = torch.stack([-px[0] + 0.5 * pz[0], 0.3 * px[1] - 0.7 * py[1] + 1.1 * pz[1] + 0.2])
    torch.testing.assert_close(values, expected)
    far = torch.tensor([[[0.0, 0.0, -0.5], [0.0, 0.9, 0.1]]], dtype=torch.float64)
    assert torch.equal(
        sample_volumes(volumes, index[:1], far, SIZE, ORIGIN), torch.ones(1, 2, dtype=torch.float64)
    )


def test_rows_in_order_shuffled_or_alone_read_the_same_values():
    """The three read paths (rows grouped in order with as many per volume, rows in any order
    padded into blocks, one volume) agree with reading each row's volume on its own."""
    g = torch.Generator().manual_seed(1)
    volumes = torch.rand(3, N, N, N, generator=g, dtype=torch.float64) * 2 - 1
    low = torch.tensor(ORIGIN, dtype=torch.float64) - 0.02  # some points outside the cube
    points = low + torch.rand(6, 5, 3, generator=g, dtype=torch.float64) * (SIZE + 0.04)
    alone = torch.stack(
        [sample_volumes(volumes[i : i + 1], torch.zeros(1, dtype=torch.long), points[r : r + 1],
                        SIZE, ORIGIN)[0] for r, i in enumerate([0, 0, 1, 1, 2, 2])]
    )  # fmt: skip
    in_order = sample_volumes(volumes, torch.tensor([0, 0, 1, 1, 2, 2]), points, SIZE, ORIGIN)
    torch.testing.assert_close(in_order, alone)
    shuffle = torch.tensor([4, 0, 3, 5, 1, 2])
    index = torch.tensor([0, 0, 1, 1, 2, 2])[shuffle]
    torch.testing.assert_close(sample_volumes(volumes, index, points[shuffle], SIZE, ORIGIN),
                               alone[shuffle])  # fmt: skip
    uneven = torch.tensor([0, 1, 1, 1, 2, 2])  # sorted, unequal groups: the padded path
    expected = torch.stack(
        [sample_volumes(volumes[i : i + 1], torch.zeros(1, dtype=torch.long), points[r : r + 1],
                        SIZE, ORIGIN)[0] for r, i in enumerate(uneven.tolist())]
    )  # fmt: skip
    torch.testing.assert_close(sample_volumes(volumes, uneven, points, SIZE, ORIGIN), expected)


def test_view_turns_with_the_hand_and_its_gradient_points_across_the_surface():
    x, y, z = _centres()
    volumes = (x / 0.05).clamp(-1, 1)[None]  # a wall at x = 0, object at x < 0
    lattice = lattice_points((1, 1, 1), (0.02, 0.0, 0.0), (0.02, 0.0, 0.0))  # 2 cm along TCP x
    quarter = axis_angle_to_quaternion(
        torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), math.pi / 2
    )
    theta = torch.tensor([[0.01, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0], [0.01, 0.0, 0.1, *quarter]],
                         dtype=torch.float64, requires_grad=True)  # fmt: skip
    view = hand_view(volumes, torch.zeros(2, dtype=torch.long), theta, lattice, SIZE, ORIGIN)
    # identity: the point lands at x = 3 cm; turned by 90 degrees about z it lands at x = 1 cm
    torch.testing.assert_close(view[:, 0], torch.tensor([0.6, 0.2], dtype=torch.float64))
    view.sum().backward()
    torch.testing.assert_close(theta.grad[:, 0], torch.full((2,), 20.0, dtype=torch.float64))


def test_network_refuses_an_embedding_whose_volumes_it_no_longer_holds():
    net = GraspRatioNetwork(GraspNetworkConfig(resolution=N, embedding_features=16,
                                               hidden_features=32))  # fmt: skip
    context = torch.zeros(1, N**3 + 10)
    context[0, N**3 :] = torch.tensor([0, 0, 0.05, 0.0, -0.03, -0.03, 0.0, 0.03, 0.03, 0.1])
    theta = torch.tensor([[0.0, 0.0, 0.08, 0.0, 1.0, 0.0, 0.0]])
    old = net.embed(torch.ones(1), context)
    first = net.log_ratio_from_embedding(theta, old)
    for _ in range(VOLUMES_HELD):
        net.embed(torch.ones(1), context)
    with pytest.raises(ValueError, match="no longer holds"):
        net.log_ratio_from_embedding(theta, old)
    torch.testing.assert_close(
        net.log_ratio_from_embedding(theta, net.embed(torch.ones(1), context)), first
    )


def test_a_saved_configuration_without_the_field_has_no_hand_view():
    values = GraspNetworkConfig().to_dict()
    del values["hand_view"]
    assert GraspNetworkConfig.from_dict(values).hand_view is None
    assert GraspNetworkConfig().hand_view == (11, 8, 11)
    values["hand_view"] = [3, 2, 3]  # as read back from JSON
    assert GraspNetworkConfig.from_dict(values).hand_view == (3, 2, 3)
    assert len(GraspRatioNetwork(GraspNetworkConfig.from_dict(values)).lattice) == 18
    for bad in ((2, 2), (2, 0, 2)):  # refused where the configuration is made, not at the network
        with pytest.raises(ValueError, match="hand_view must be three point counts"):
            GraspNetworkConfig(hand_view=bad)
