"""The vision BC network: a conv encoder trained from scratch, spatial-softmax keypoints, the low-dimensional
inputs, an MLP head to a chunk of normalised actions (``VisionBCModel`` and ``Inputs`` configure it).

The encoder follows robomimic's visual core (a small conv net, ``SpatialSoftmax`` keypoints in place of global
pooling, so the head sees *where* features are) with GroupNorm rather than BatchNorm, as diffusion policy does
for small batches; nothing is pretrained and nothing downloads weights.
"""

from __future__ import annotations

import torch
from torch import nn

from dexfactory.bc.spec import Inputs, VisionBCModel


def _groups(channels: int) -> int:
    return 8 if channels % 8 == 0 else 1


class SpatialSoftmax(nn.Module):
    """Keypoints of a feature map (Levine et al. 2016; robomimic's ``SpatialSoftmax``): a 1×1 conv to
    ``keypoints`` maps, a softmax over each map's pixels, and the expected (x, y) in [−1, 1] of each."""

    def __init__(self, channels: int, keypoints: int) -> None:
        super().__init__()
        self.project = nn.Conv2d(channels, keypoints, kernel_size=1)
        self.keypoints = keypoints

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        maps = self.project(features)
        b, k, h, w = maps.shape
        attention = torch.softmax(maps.reshape(b, k, h * w), dim=-1)
        ys, xs = torch.meshgrid(
            torch.linspace(-1.0, 1.0, h, device=maps.device),
            torch.linspace(-1.0, 1.0, w, device=maps.device),
            indexing="ij",
        )
        grid = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)  # (h*w, 2)
        return (attention @ grid).reshape(b, 2 * k)


class ConvEncoder(nn.Module):
    """One 3×3 conv of stride 2 per entry of ``channels`` and a last 3×3 conv of stride 1, each followed by
    GroupNorm and ReLU, then spatial-softmax keypoints: (B, 3, H, W) in [0, 1] → (B, 2 × keypoints)."""

    def __init__(self, channels: tuple[int, ...], keypoints: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        previous = 3
        for c in channels:
            layers += [nn.Conv2d(previous, c, 3, stride=2, padding=1), nn.GroupNorm(_groups(c), c), nn.ReLU()]
            previous = c
        layers += [nn.Conv2d(previous, previous, 3, padding=1), nn.GroupNorm(_groups(previous), previous), nn.ReLU()]
        self.trunk = nn.Sequential(*layers)
        self.keypoints = SpatialSoftmax(previous, keypoints)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        # Centre the pixels so the first layer starts near zero mean, as an ImageNet normaliser would.
        keypoints: torch.Tensor = self.keypoints(self.trunk(images - 0.5))
        return keypoints


class VisionBCNet(nn.Module):
    """Image keypoints ⊕ contacts ⊕ proprioception (each as ``inputs`` switches it) → MLP →
    (B, chunk, action_dim) normalised actions."""

    def __init__(self, model: VisionBCModel, inputs: Inputs, state_dim: int, contacts_dim: int, action_dim: int):
        super().__init__()
        self.inputs, self.chunk, self.action_dim = inputs, model.chunk, action_dim
        self.encoder = ConvEncoder(model.encoder_channels, model.keypoints) if inputs.image else None
        width = (2 * model.keypoints if inputs.image else 0) + (contacts_dim if inputs.contacts else 0)
        width += state_dim if inputs.proprioception else 0
        layers: list[nn.Module] = []
        for h in model.hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, model.chunk * action_dim))
        self.head = nn.Sequential(*layers)

    def forward(self, images: torch.Tensor | None, state: torch.Tensor, contacts: torch.Tensor) -> torch.Tensor:
        features: list[torch.Tensor] = []
        if self.encoder is not None:
            if images is None:
                raise ValueError("this policy was built to see the camera image: pass images")
            features.append(self.encoder(images))
        if self.inputs.contacts:
            features.append(contacts)
        if self.inputs.proprioception:
            features.append(state)
        out: torch.Tensor = self.head(torch.cat(features, dim=-1))
        return out.reshape(-1, self.chunk, self.action_dim)
