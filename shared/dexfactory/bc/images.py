"""The BC images: resized once per run, cropped at random in training and at the centre at test time, jittered
in colour, and handed to the encoder as floats. Training (``data``) and the policy (``policy``) share these, so
their images match."""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray
from torch.nn import functional

from dexfactory.bc.spec import Augmentation


def resize_frames(frames: NDArray[np.uint8], size: int) -> NDArray[np.uint8]:
    """(T, H, W, 3) uint8 frames resized to (T, size, size, 3) with antialiased bilinear interpolation; the
    trainer and ``BCPolicy`` resize with this one function, so training and test images match."""
    if frames.shape[1] == size and frames.shape[2] == size:
        return np.ascontiguousarray(frames)
    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float()
    y = functional.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return y.round_().clamp_(0, 255).to(torch.uint8).permute(0, 2, 3, 1).contiguous().numpy()


def center_crop(images: NDArray[np.uint8], crop: int) -> NDArray[np.uint8]:
    """The centre ``crop`` × ``crop`` of (B, S, S, 3) images: the test-time view of the training crops."""
    top = (images.shape[1] - crop) // 2
    left = (images.shape[2] - crop) // 2
    return images[:, top : top + crop, left : left + crop]


def to_model_images(images: NDArray[np.uint8] | torch.Tensor) -> torch.Tensor:
    """(B, H, W, 3) uint8 → (B, 3, H, W) float32 in [0, 1], the encoder's input."""
    x = torch.from_numpy(np.ascontiguousarray(images)) if isinstance(images, np.ndarray) else images
    return x.permute(0, 3, 1, 2).float().div_(255.0)


def random_crops(
    frames: NDArray[np.uint8], index: NDArray[np.int64], crop: int, rng: np.random.Generator
) -> NDArray[np.uint8]:
    """Frames ``index`` of (N, S, S, 3) ``frames``, each cropped to ``crop`` px at a random offset, gathered
    in one indexing operation (the random shift of robomimic's CropRandomizer: ±(S − crop)/2 px)."""
    size = frames.shape[1]
    n = len(index)
    top = rng.integers(0, size - crop + 1, n)
    left = rng.integers(0, size - crop + 1, n)
    span = np.arange(crop)
    rows = (top[:, None] + span)[:, :, None]
    cols = (left[:, None] + span)[:, None, :]
    crops: NDArray[np.uint8] = frames[index[:, None, None], rows, cols]
    return crops


def colour_jitter(images: torch.Tensor, augmentation: Augmentation, rng: np.random.Generator) -> torch.Tensor:
    """Per-image brightness and contrast jitter of (B, 3, H, W) images in [0, 1] (torchvision's
    ColorJitter factors: brightness × U[1 − b, 1 + b], contrast about the image's mean grey × U[1 − c, 1 + c])."""
    n = images.shape[0]
    if augmentation.brightness > 0:
        b = rng.uniform(1 - augmentation.brightness, 1 + augmentation.brightness, n).astype(np.float32)
        images = images * torch.from_numpy(b).view(n, 1, 1, 1)
    if augmentation.contrast > 0:
        c = torch.from_numpy(rng.uniform(1 - augmentation.contrast, 1 + augmentation.contrast, n).astype(np.float32))
        mean = images.mean(dim=(1, 2, 3), keepdim=True)
        images = (images - mean) * c.view(n, 1, 1, 1) + mean
    return images.clamp(0.0, 1.0)
