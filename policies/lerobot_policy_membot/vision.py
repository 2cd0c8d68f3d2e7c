"""A small convolutional encoder per camera: conv trunk, spatial softmax keypoints, a linear projection.

Spatial softmax turns each feature map into the expected (x, y) of its activation, the keypoint representation
robomimic's visual encoders use for manipulation; it keeps where things are, which a belief needs, at a few dozen
numbers a camera. Weights start at random: pretrained vision weights cannot be downloaded on the machines this
runs on.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


class SpatialSoftmax(nn.Module):
    """(N, C, H, W) feature maps -> (N, 2C) expected x and y of each channel's softmax over its pixels, in [-1, 1]."""

    def __init__(self, height: int, width: int):
        super().__init__()
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, height), torch.linspace(-1, 1, width), indexing="ij")
        self.register_buffer("grid", torch.stack([xs.reshape(-1), ys.reshape(-1)], 1), persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        weights = torch.softmax(x.flatten(2), dim=-1)  # (N, C, H*W)
        return (weights @ self.grid).flatten(1)  # (N, C, 2) -> (N, 2C)


class ConvEncoder(nn.Module):
    """One camera's images (N, 3, H, W), floats in [0, 1] as LeRobot gives them, -> (N, out_dim)."""

    def __init__(self, shape: tuple[int, int, int], channels: list[int], out_dim: int):
        super().__init__()
        if len(shape) != 3 or shape[0] != 3:
            raise ValueError(f"a camera feature must be (3, H, W) RGB; got {tuple(shape)}")
        self.shape = tuple(shape)
        layers: list[nn.Module] = []
        in_ch = 3
        for i, ch in enumerate(channels):
            layers += [nn.Conv2d(in_ch, ch, 3, stride=2 if i == 0 else 1, padding=1), nn.ReLU()]
            in_ch = ch
        self.trunk = nn.Sequential(*layers)
        with torch.no_grad():
            h, w = self.trunk(torch.zeros(1, *shape)).shape[-2:]
        self.keypoints = SpatialSoftmax(h, w)
        self.project = nn.Sequential(nn.Linear(2 * in_ch, out_dim), nn.LayerNorm(out_dim), nn.ReLU())

    def forward(self, images: Tensor) -> Tensor:
        return self.project(self.keypoints(self.trunk(images * 2 - 1)))
