"""Datasets: filtered episodes in the LeRobot v3.0 layout (Parquet + MP4) on an object store."""

from dexfactory.datasets.reader import DatasetError, GraspDataset, open
from dexfactory.datasets.spec import DatasetTarget, GenerationSpec

__all__ = ["DatasetError", "DatasetTarget", "GenerationSpec", "GraspDataset", "open"]
