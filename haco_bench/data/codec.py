"""Feature columns <-> Arrow: nested fixed-size lists for arrays, PNG structs for images.

Follows what LeRobot 0.4.4's reader accepts (``shared/reference/lerobot-v3-format.md``): a
shape-[1] feature is a scalar column, an n-D array feature is n nested
``fixed_size_list``s of its dtype, an image is ``struct<bytes: binary, path: string>``
holding PNG bytes.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from PIL import Image

# threads that decode one column's PNGs (Pillow's decoder releases the GIL): as many as
# evaluate's default workers, at least 32 images each
DECODE_THREADS = min(os.cpu_count() or 1, 8)
MIN_PER_THREAD = 32
_decoders: ThreadPoolExecutor | None = None

IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
VISUAL_DTYPES = ("image", "video")


def is_scalar(feature: dict[str, Any]) -> bool:
    """LeRobot stores shape-[1] features as plain (not list) columns."""
    return list(feature["shape"]) == [1]


def arrow_type(feature: dict[str, Any]) -> pa.DataType:
    """The parquet column type this writer uses for a feature."""
    if feature["dtype"] in VISUAL_DTYPES:
        return IMAGE_TYPE
    t = pa.from_numpy_dtype(np.dtype(feature["dtype"]))
    if is_scalar(feature):
        return t
    for n in reversed(feature["shape"]):
        t = pa.list_(t, int(n))
    return t


def encode_png(image: np.ndarray) -> bytes:
    """Lossless PNG bytes of an (H, W, 3) uint8 image."""
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def decode_png(data: bytes) -> np.ndarray:
    """(H, W, 3) uint8 array of PNG (or any Pillow-readable) bytes."""
    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im.convert("RGB"), dtype=np.uint8)


def decode_pngs(blobs: Sequence[bytes]) -> list[np.ndarray]:
    """``decode_png`` of each, in order, split over ``DECODE_THREADS`` threads."""
    global _decoders
    n = min(DECODE_THREADS, len(blobs) // MIN_PER_THREAD)
    if n <= 1:
        return [decode_png(b) for b in blobs]
    if _decoders is None:
        _decoders = ThreadPoolExecutor(DECODE_THREADS, thread_name_prefix="haco-png")
    step = -(-len(blobs) // n)
    parts = [blobs[i : i + step] for i in range(0, len(blobs), step)]
    return [im for part in _decoders.map(_decode_all, parts) for im in part]


def _decode_all(blobs: Sequence[bytes]) -> list[np.ndarray]:
    return [decode_png(b) for b in blobs]


def to_arrow(feature: dict[str, Any], values: np.ndarray | Sequence[np.ndarray]) -> pa.Array:
    """Arrow column of a feature from its stacked values (T, *shape)."""
    if feature["dtype"] in VISUAL_DTYPES:
        return pa.array([{"bytes": encode_png(v), "path": None} for v in values], IMAGE_TYPE)
    arr = np.ascontiguousarray(values, dtype=np.dtype(feature["dtype"]))
    if is_scalar(feature):
        return pa.array(arr.reshape(-1))
    out: pa.Array = pa.array(arr.reshape(-1))
    for n in reversed(feature["shape"]):
        out = pa.FixedSizeListArray.from_arrays(out, int(n))
    return out


def type_matches(feature: dict[str, Any], stored: pa.DataType) -> bool:
    """Whether a stored column type can hold the feature (fixed or variable nested lists)."""
    expected = arrow_type(feature)
    if feature["dtype"] in VISUAL_DTYPES or is_scalar(feature):
        return stored.equals(expected)
    for n in feature["shape"]:
        if pa.types.is_fixed_size_list(stored):
            if stored.list_size != int(n):
                return False
        elif not (pa.types.is_list(stored) or pa.types.is_large_list(stored)):
            return False
        stored = stored.value_type
    return stored.equals(pa.from_numpy_dtype(np.dtype(feature["dtype"])))


def from_arrow(feature: dict[str, Any], column: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """Stacked numpy values (T, *shape) of an array-feature column; ValueError if misshapen."""
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    rows = len(arr)
    if arr.null_count:
        raise ValueError(f"{arr.null_count} null rows")
    shape = tuple(int(n) for n in feature["shape"])
    if not is_scalar(feature):
        for _ in shape:
            arr = pc.list_flatten(arr)
    flat = arr.to_numpy(zero_copy_only=False)
    if is_scalar(feature):
        return flat.reshape(rows, 1)
    if flat.size != rows * int(np.prod(shape)):
        raise ValueError(f"{flat.size // max(rows, 1)} values per row, expected shape {shape}")
    return flat.reshape(rows, *shape)


def images_from_arrow(column: pa.ChunkedArray | pa.Array) -> list[bytes]:
    """PNG bytes of every row of an image column."""
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    return arr.field("bytes").to_pylist()
