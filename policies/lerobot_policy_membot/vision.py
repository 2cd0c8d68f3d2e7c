"""A small convolutional encoder per camera: conv trunk, spatial softmax keypoints, a linear projection.

Spatial softmax turns each feature map into the expected (x, y) of its activation, the keypoint representation
robomimic's visual encoders use for manipulation; it keeps where things are, which a belief needs, at a few dozen
numbers a camera. Weights start at random: pretrained vision weights cannot be downloaded on the machines this
runs on.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.nn import functional as F


class SpatialSoftmax(nn.Module):
    """(N, C, H, W) feature maps -> (N, 2C) expected x and y of each channel's softmax over its pixels, in [-1, 1],
    with a learned temperature (as robomimic's)."""

    def __init__(self, height: int, width: int):
        super().__init__()
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, height), torch.linspace(-1, 1, width), indexing="ij")
        self.register_buffer("grid", torch.stack([xs.reshape(-1), ys.reshape(-1)], 1), persistent=False)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, x: Tensor) -> Tensor:
        weights = torch.softmax(x.flatten(2) / self.log_temperature.exp(), dim=-1)  # (N, C, H*W)
        return (weights @ self.grid).flatten(1)  # (N, C, 2) -> (N, 2C)


class ConvEncoder(nn.Module):
    """One camera's images (N, 3, H, W), floats in [0, 1] as LeRobot gives them, -> (N, out_dim).

    Each feature map is normalized over its pixels (GroupNorm with a group per channel), so a map has contrast from
    the first step and its softmax picks out places: with PyTorch's default initialisation alone the maps come out
    nearly constant, the softmax flat, every image the same keypoints, and the camera goes unused by BC (measured,
    docs/evaluation-notes.md). The last map enters the softmax without a ReLU, negative evidence included."""

    def __init__(self, shape: tuple[int, int, int], channels: list[int], out_dim: int):
        super().__init__()
        if len(shape) != 3 or shape[0] != 3:
            raise ValueError(f"a camera feature must be (3, H, W) RGB; got {tuple(shape)}")
        self.shape = tuple(shape)
        layers: list[nn.Module] = []
        in_ch = 3
        for i, ch in enumerate(channels):
            layers += [nn.Conv2d(in_ch, ch, 3, stride=2 if i == 0 else 1, padding=1), nn.GroupNorm(ch, ch)]
            if i < len(channels) - 1:
                layers.append(nn.ReLU())
            in_ch = ch
        self.trunk = nn.Sequential(*layers)
        with torch.no_grad():
            h, w = self.trunk(torch.zeros(1, *shape)).shape[-2:]
        self.keypoints = SpatialSoftmax(h, w)
        self.project = nn.Sequential(nn.Linear(2 * in_ch, out_dim), nn.LayerNorm(out_dim), nn.ReLU())

    def forward(self, images: Tensor) -> Tensor:
        return self.project(self.keypoints(self.trunk(images * 2 - 1)))


def random_shift(images: Tensor, pad: int, generator: torch.Generator | None = None) -> Tensor:
    """Random-shift augmentation (as DrQ; robomimic's random crop keeps a smaller image instead): each sequence of
    ``images`` (B, T, 3, H, W) is padded by ``pad`` pixels (edges repeated) and cropped back to H x W at one random
    offset, the same for all its frames, so the motion between frames is what it was."""
    b, t, c, h, w = images.shape
    padded = F.pad(images.reshape(b, t * c, h, w), (pad, pad, pad, pad), mode="replicate")
    dy, dx = torch.randint(0, 2 * pad + 1, (2, b), generator=generator, device=images.device)
    rows = (dy[:, None] + torch.arange(h, device=images.device)[None])  # (B, H)
    cols = (dx[:, None] + torch.arange(w, device=images.device)[None])  # (B, W)
    out = padded[torch.arange(b, device=images.device)[:, None, None], :, rows[:, :, None], cols[:, None, :]]
    return out.permute(0, 3, 1, 2).reshape(b, t, c, h, w)  # (B, H, W, T*C) -> (B, T, C, H, W)
