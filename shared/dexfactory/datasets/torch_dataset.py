"""PyTorch access for behaviour cloning: one item per frame, camera frames decoded from the MP4 files."""

from __future__ import annotations

from typing import Any

import torch
from torch.utils.data import Dataset

from dexfactory.datasets import layout
from dexfactory.datasets.arrow import vectors
from dexfactory.datasets.reader import EpisodeFrameCache, GraspDataset


class BCFrameDataset(Dataset[dict[str, Any]]):
    """Items: ``observation.images.<camera>`` (3, H, W) float32 in [0, 1], ``observation.state``,
    ``observation.contacts``, ``action`` (float32 vectors), ``episode_index``, ``frame_index``.

    Decoded episodes are cached (``cache_episodes``), so iterating in order decodes each video once.
    """

    def __init__(self, dataset: GraspDataset, cameras: list[str], cache_episodes: int = 16) -> None:
        unknown = [c for c in cameras if c not in dataset.cameras]
        if unknown:
            raise ValueError(f"cameras {unknown} are not in this dataset; it has {dataset.cameras}")
        self.dataset, self.cameras = dataset, cameras
        table = dataset.table(["observation.state", "observation.contacts", "action", "episode_index", "frame_index"])

        self.state = torch.from_numpy(vectors(table, "observation.state"))
        self.contacts = torch.from_numpy(vectors(table, "observation.contacts"))
        self.action = torch.from_numpy(vectors(table, "action"))
        self.episode_index = table.column("episode_index").to_numpy()
        self.frame_index = table.column("frame_index").to_numpy()
        self._frames = EpisodeFrameCache(dataset, cache_episodes)

    def __len__(self) -> int:
        return len(self.episode_index)

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} of a dataset with {len(self)} frames")
        ep, t = int(self.episode_index[i]), int(self.frame_index[i])
        item: dict[str, Any] = {
            "observation.state": self.state[i], "observation.contacts": self.contacts[i], "action": self.action[i],
            "episode_index": ep, "frame_index": t,
        }  # fmt: skip
        for camera in self.cameras:
            frame = self._frames.get(camera, ep)[t]
            item[layout.image_key(camera)] = torch.from_numpy(frame).permute(2, 0, 1).float().div_(255.0)
        return item
