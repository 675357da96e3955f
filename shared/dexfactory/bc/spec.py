"""A behaviour-cloning run, typed and validated (the API, the CLI and the bc worker take this).

The policy sees what a robot sees — the camera image, the binarized fingertip contacts and, by default,
proprioception — and outputs the observable action: the 6-D wrist displacement and the absolute finger
targets (``dexfactory.sim.observation``), optionally as a chunk of future actions.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, model_validator

from dexfactory.datasets.spec import DATASET_ID
from dexfactory.runs import ids, run_id_pattern
from dexfactory.strict_spec import StrictSpec

MAX_DATASETS = 16
BC_RUN_ID = run_id_pattern(ids.BC_RUN)


class DatasetMix(StrictSpec):
    """One dataset of the mix and its share of every batch (weights are normalised over the mix, so 1 and 1
    sample two datasets 50/50 whatever their sizes)."""

    id: str = Field(pattern=DATASET_ID, description="a dataset of the tenant's")
    weight: float = Field(1.0, gt=0.0, le=1000.0)


class Inputs(StrictSpec):
    """What the policy observes. Contacts and the image are the seed's inputs; proprioception (wrist pose,
    finger joints, one torque per finger) is on by default, as closed-loop grasping needs it."""

    image: bool = True
    contacts: bool = True
    proprioception: bool = True
    camera: str = Field("left", min_length=1, max_length=32)
    image_size: int = Field(96, ge=32, le=512, description="frames are resized to this square size, pixels")
    crop: int = Field(88, ge=16, le=512, description="random crop in training, centre crop at test, pixels")

    @model_validator(mode="after")
    def _something_to_see(self) -> Inputs:
        if not (self.image or self.contacts or self.proprioception):
            raise ValueError("inputs: switch on at least one of image, contacts and proprioception")
        if self.crop > self.image_size:
            raise ValueError(f"inputs.crop ({self.crop}) must not exceed inputs.image_size ({self.image_size})")
        return self


class Augmentation(StrictSpec):
    """Image augmentation in training: the random crop always; colour jitter as a fraction of the range."""

    brightness: float = Field(0.2, ge=0.0, le=1.0)
    contrast: float = Field(0.2, ge=0.0, le=1.0)


class VisionBCModel(StrictSpec):
    """A ResNet-style image encoder trained from scratch with a spatial-softmax head (robomimic's visual
    core), concatenated with the low-dimensional inputs, then an MLP. Nothing downloads weights."""

    encoder_channels: tuple[Annotated[int, Field(ge=1, le=1024)], ...] = Field(
        (32, 64, 128), min_length=1, max_length=6, strict=False
    )
    keypoints: int = Field(32, ge=4, le=256, description="spatial-softmax keypoints")
    hidden: tuple[Annotated[int, Field(ge=1, le=4096)], ...] = Field(
        (256, 256), min_length=1, max_length=6, strict=False
    )
    chunk: int = Field(1, ge=1, le=64, description="actions predicted per step (action chunking); 1: none")
    ensemble_decay: float | None = Field(
        None,
        ge=0.0,
        le=10.0,
        description="with chunk > 1, ACT's temporal ensemble: each step's action is the mean of what every "
        "chunk still covering it predicted, the i-th oldest weighted exp(-decay·i); none: the newest chunk's first",
    )


class Optimisation(StrictSpec):
    learning_rate: float = Field(1e-3, gt=0.0, le=1.0)
    weight_decay: float = Field(1e-6, ge=0.0, le=1.0)
    batch_size: int = Field(64, ge=1, le=4096)
    epochs: int = Field(20, ge=1, le=10_000)
    validation_fraction: float = Field(0.1, ge=0.0, lt=1.0, description="episodes held out for the val loss")


class BCRunSpec(StrictSpec):
    """Train a vision BC policy on a weighted mix of datasets, optionally continuing an earlier run.

    :param init_from: a finished BC run of the tenant's whose weights this one starts from (pretrain on
        simulated data, fine-tune on real demonstrations); its inputs and model must match.
    :param max_wall_s: stop after this many seconds (then a last checkpoint), if sooner than ``epochs``.
    """

    datasets: list[DatasetMix] = Field(min_length=1, max_length=MAX_DATASETS)
    inputs: Inputs = Inputs()
    augmentation: Augmentation = Augmentation()
    model: VisionBCModel = VisionBCModel()
    optimisation: Optimisation = Optimisation()
    seed: int = Field(0, ge=0, le=2**31 - 1)
    max_wall_s: float | None = Field(None, gt=0.0, le=7 * 24 * 3600)
    init_from: str | None = Field(None, pattern=BC_RUN_ID)

    @model_validator(mode="after")
    def _distinct_datasets(self) -> BCRunSpec:
        ids = [d.id for d in self.datasets]
        if len(set(ids)) != len(ids):
            raise ValueError(f"datasets: each dataset at most once (got {ids}); give it a larger weight instead")
        return self


def decoded_bytes(frames: int, inputs: Inputs) -> int:
    """Memory the decoded training frames take (``dexfactory.bc.data`` holds every frame of the mix as uint8
    at ``inputs.image_size``), bytes; 0 without the image."""
    return frames * inputs.image_size**2 * 3 if inputs.image else 0
