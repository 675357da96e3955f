"""The episode schema of a hand variant's recordings: the columns of ``features`` with the shapes and
per-entry names of that hand, its cameras and image size, and how the videos are encoded."""

from __future__ import annotations

from collections.abc import Sequence

from dexfactory.datasets import layout
from dexfactory.datasets.features import (
    ACTION,
    COLUMNS,
    CONTACTS,
    EPISODE_INDEX,
    FRAME_INDEX,
    IMAGE,
    IMAGE_AXES,
    INDEX,
    PRIVILEGED,
    STATE,
    TASK_INDEX,
    TIMESTAMP,
    EpisodeSchema,
    Feature,
    VideoInfo,
)
from dexfactory.datasets.video import CODEC, PIX_FMT
from dexfactory.sim.hand import HAND_INFO, HandVariant
from dexfactory.sim.observation import feature_names, hand_joint_names, privileged_state_size


def _vector(key: str, names: Sequence[str]) -> Feature:
    return Feature(key, COLUMNS[key], (len(names),), tuple(names))


def episode_schema(hand: HandVariant, cameras: Sequence[str], image_size: tuple[int, int], fps: int) -> EpisodeSchema:
    """The schema of episodes of ``hand`` recorded at ``fps`` Hz by ``cameras`` at ``image_size``
    (height, width) pixels."""
    height, width = image_size
    names = feature_names(hand)
    n_privileged = privileged_state_size(HAND_INFO[hand].n_fingers, len(hand_joint_names(hand)))
    video = VideoInfo(height, width, fps, pix_fmt=PIX_FMT, encoder=CODEC)
    images = tuple(
        Feature(layout.image_key(camera), IMAGE, (height, width, 3), IMAGE_AXES, video) for camera in cameras
    )
    frame = (
        _vector(STATE, names[STATE]),
        _vector(CONTACTS, names[CONTACTS]),
        Feature(PRIVILEGED, COLUMNS[PRIVILEGED], (n_privileged,)),
        _vector(ACTION, names[ACTION]),
        *(Feature(key, COLUMNS[key], (1,)) for key in (TIMESTAMP, FRAME_INDEX, EPISODE_INDEX, INDEX, TASK_INDEX)),
    )
    return EpisodeSchema(images + frame)
