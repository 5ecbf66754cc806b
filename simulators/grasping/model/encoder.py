"""The voxel encoder e(V) of the grasp classifier: a VGN-like 3D CNN over the TSDF."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from simulators.grasping.model.network_config import GraspNetworkConfig

__all__ = ["VoxelEncoder"]


class VoxelEncoder(nn.Module):
    """VGN-like 3D CNN: (B, N, N, N) grids -> (B, embedding_features).

    Args:
        config: the architecture (channels, kernels, resolution, embedding size).
    """

    def __init__(self, config: GraspNetworkConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        size, in_ch = config.resolution, 1
        for ch, k in zip(config.channels, config.kernels, strict=True):
            layers += [nn.Conv3d(in_ch, ch, k, stride=2, padding=k // 2), nn.ReLU()]
            size = (size + 2 * (k // 2) - k) // 2 + 1
            in_ch = ch
        self.conv = nn.Sequential(*layers)
        self.fc = nn.Linear(in_ch * size**3, config.embedding_features)

    def forward(self, grid: Tensor) -> Tensor:
        """grid (B, N, N, N) -> (B, E)."""
        out = self.conv(grid.unsqueeze(1))
        return torch.relu(self.fc(out.flatten(1)))
