"""Datasets: filtered episodes in the LeRobot v3.0 layout (Parquet + MP4) on an object store.

``open`` and the reader's classes load on first use, so the services that only name datasets (the API)
import neither the simulator nor the video codecs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from dexfactory.datasets.spec import DatasetTarget, GenerationSpec

if TYPE_CHECKING:
    from dexfactory.datasets.reader import DatasetError, GraspDataset, open

__all__ = ["DatasetError", "DatasetTarget", "GenerationSpec", "GraspDataset", "open"]


def __getattr__(name: str) -> Any:
    if name in {"DatasetError", "GraspDataset", "open"}:
        from dexfactory.datasets import reader

        return getattr(reader, name)
    raise AttributeError(f"module 'dexfactory.datasets' has no attribute {name!r}")
