"""PyTorch access for behaviour cloning: one item per frame, camera frames decoded from the MP4 files.

It reads any ``FrameSource`` (``dexfactory.datasets.reader.GraspDataset`` is one) and imports nothing from
the reader, so the reader can offer it without an import cycle.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import pyarrow as pa
import torch
from numpy.typing import NDArray
from torch.utils.data import Dataset

from dexfactory.datasets import layout
from dexfactory.datasets.arrow import feature_values
from dexfactory.datasets.features import ACTION, CONTACTS, EPISODE_INDEX, FRAME_INDEX, STATE, EpisodeSchema
from dexfactory.lru import LRUCache

#: The vector features an item carries, besides its camera frames.
ITEM_VECTORS = (STATE, CONTACTS, ACTION)


class FrameSource(Protocol):
    """What the torch dataset reads from a dataset: its schema, cameras, data-file columns and frames."""

    cameras: list[str]

    @property
    def schema(self) -> EpisodeSchema: ...

    def table(self, columns: list[str] | None = None) -> pa.Table: ...

    def episode_frames(self, episode_index: int, camera: str | None = None) -> NDArray[np.uint8]: ...


class EpisodeFrameCache:
    """Decoded episodes, least recently used evicted (video decoding is the expensive part of reading)."""

    def __init__(self, dataset: FrameSource, capacity: int) -> None:
        self.dataset = dataset
        self._items = LRUCache[tuple[str, int], NDArray[np.uint8]](capacity)

    def get(self, camera: str, episode_index: int) -> NDArray[np.uint8]:
        frames = self._items.get((camera, episode_index))
        if frames is None:
            frames = self._items.put((camera, episode_index), self.dataset.episode_frames(episode_index, camera))
        return frames


class BCFrameDataset(Dataset[dict[str, Any]]):
    """Items: ``observation.images.<camera>`` (3, H, W) float32 in [0, 1], ``observation.state``,
    ``observation.contacts``, ``action`` (float32 vectors of the shapes the schema declares),
    ``episode_index``, ``frame_index``.

    Decoded episodes are cached (``cache_episodes``), so iterating in order decodes each video once.
    """

    def __init__(self, dataset: FrameSource, cameras: list[str], cache_episodes: int = 16) -> None:
        unknown = [c for c in cameras if c not in dataset.cameras]
        if unknown:
            raise ValueError(f"cameras {unknown} are not in this dataset; it has {dataset.cameras}")
        self.dataset, self.cameras = dataset, cameras
        schema = dataset.schema
        table = dataset.table([*ITEM_VECTORS, EPISODE_INDEX, FRAME_INDEX])
        self.vectors = {key: torch.from_numpy(feature_values(table, schema[key])) for key in ITEM_VECTORS}
        self.episode_index = feature_values(table, schema[EPISODE_INDEX])[:, 0]
        self.frame_index = feature_values(table, schema[FRAME_INDEX])[:, 0]
        self._frames = EpisodeFrameCache(dataset, cache_episodes)

    def __len__(self) -> int:
        return len(self.episode_index)

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} of a dataset with {len(self)} frames")
        ep, t = int(self.episode_index[i]), int(self.frame_index[i])
        item: dict[str, Any] = {key: values[i] for key, values in self.vectors.items()}
        item[EPISODE_INDEX], item[FRAME_INDEX] = ep, t
        for camera in self.cameras:
            frame = self._frames.get(camera, ep)[t]
            item[layout.image_key(camera)] = torch.from_numpy(frame).permute(2, 0, 1).float().div_(255.0)
        return item
