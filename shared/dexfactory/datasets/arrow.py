"""Arrow helpers: vectors as LeRobot stores them (fixed-size lists of float32) and Parquet bytes."""

from __future__ import annotations

import io

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray


def vector_column(values: NDArray[np.floating]) -> pa.FixedSizeListArray:
    """(N, D) → fixed_size_list<float32>[D], the type LeRobot's loader casts vectors to."""
    values = np.ascontiguousarray(values, dtype=np.float32)
    flat = pa.array(values.reshape(-1), type=pa.float32())
    # pa.list_ names the child "item", as Hugging Face datasets' Sequence(length=D) does.
    return pa.FixedSizeListArray.from_arrays(flat, type=pa.list_(pa.float32(), values.shape[1]))


def vectors(table: pa.Table, name: str) -> NDArray[np.float32]:
    """A vector (or scalar) column of a table as an (N, D) float32 array (a writable copy)."""
    column = table.column(name).combine_chunks()
    if pa.types.is_fixed_size_list(column.type):
        return np.array(column.flatten(), dtype=np.float32).reshape(len(column), -1)
    return np.array(column, dtype=np.float32).reshape(len(column), 1)


def parquet_bytes(table: pa.Table) -> bytes:
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="snappy")
    return sink.getvalue()


def read_parquet_bytes(data: bytes) -> pa.Table:
    return pq.read_table(io.BytesIO(data))
