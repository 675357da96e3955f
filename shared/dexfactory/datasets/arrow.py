"""Arrow helpers: the data files' columns as the episode schema declares them (vectors as LeRobot stores
them: fixed-size lists of float32; scalars as plain columns) and Parquet bytes."""

from __future__ import annotations

import io
from collections.abc import Mapping

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from dexfactory.datasets.features import EpisodeSchema, Feature

_NUMPY_DTYPES = {"float32": np.float32, "int64": np.int64}


def vector_column(values: NDArray[np.floating]) -> pa.FixedSizeListArray:
    """(N, D) → fixed_size_list<float32>[D], the type LeRobot's loader casts vectors to."""
    values = np.ascontiguousarray(values, dtype=np.float32)
    flat = pa.array(values.reshape(-1), type=pa.float32())
    # pa.list_ names the child "item", as Hugging Face datasets' Sequence(length=D) does.
    return pa.FixedSizeListArray.from_arrays(flat, type=pa.list_(pa.float32(), values.shape[1]))


def _is_scalar(feature: Feature) -> bool:
    """LeRobot stores a feature of shape (1,) as a plain column, any other as a fixed-size list."""
    return feature.shape == (1,)


def frame_table(schema: EpisodeSchema, columns: Mapping[str, NDArray[np.generic]]) -> pa.Table:
    """A data file's table: every declared column, in declared order, each checked against its shape.

    ``columns`` holds one array per data-file feature: (N,) for a scalar, (N, D) for a vector.
    """
    features = schema.data_features
    given, declared = set(columns), {f.key for f in features}
    if given != declared:
        raise ValueError(f"frame columns differ from the schema: missing {declared - given}, extra {given - declared}")
    arrays: dict[str, pa.Array] = {}
    for feature in features:
        values = np.asarray(columns[feature.key])
        per_frame = () if _is_scalar(feature) else feature.shape
        if values.shape[1:] != per_frame:
            raise ValueError(f"{feature.key}: {values.shape[1:]} per frame, the schema declares {per_frame}")
        if _is_scalar(feature):
            arrays[feature.key] = pa.array(values.astype(_NUMPY_DTYPES[feature.dtype], copy=False))
        elif feature.dtype == "float32":
            arrays[feature.key] = vector_column(values)
        else:
            raise ValueError(f"{feature.key}: vectors are float32, the schema declares {feature.dtype}")
    return pa.table(arrays)


def feature_values(table: pa.Table, feature: Feature) -> NDArray[np.generic]:
    """A data-file column as an (N, *shape) array of its declared dtype; refuses a column whose stored width
    differs from the declaration."""
    column = table.column(feature.key).combine_chunks()
    dtype = _NUMPY_DTYPES[feature.dtype]
    if pa.types.is_fixed_size_list(column.type):
        values = np.array(column.flatten(), dtype=dtype).reshape(len(column), -1)
    else:
        values = np.array(column, dtype=dtype).reshape(len(column), 1)
    if values.shape[1:] != feature.shape:
        raise ValueError(f"{feature.key}: {values.shape[1:]} per frame stored, the schema declares {feature.shape}")
    return values


def parquet_bytes(table: pa.Table) -> bytes:
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="snappy")
    return sink.getvalue()


def read_parquet_bytes(data: bytes) -> pa.Table:
    return pq.read_table(io.BytesIO(data))
