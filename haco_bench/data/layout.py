"""Where things live in a LeRobot v3 dataset, and atomic (temp + rename) file writes."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
TMP_SUFFIX = ".tmp"  # never ".parquet": LeRobot loads every data/*/*.parquet it finds


def episode_file(episode_index: int, chunks_size: int = CHUNKS_SIZE) -> tuple[int, int]:
    """(chunk_index, file_index) of an episode: HACo writes one data file per episode."""
    return divmod(episode_index, chunks_size)


def data_path(chunk_index: int, file_index: int, template: str = DATA_PATH) -> str:
    """Relative path of a data file from the info.json template."""
    return template.format(chunk_index=chunk_index, file_index=file_index)


def _tmp(path: Path) -> Path:
    return path.with_name(f".{path.name}{TMP_SUFFIX}")


def _replace(tmp: Path, path: Path) -> None:
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:  # make the rename itself durable
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so a reader sees the old file or the new one, never half."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp(path)
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    _replace(tmp, path)


def atomic_write_json(path: Path, obj: Any) -> None:
    """Atomically write ``obj`` as indented JSON."""
    atomic_write_bytes(path, (json.dumps(obj, indent=4) + "\n").encode())


def atomic_write_parquet(path: Path, table: pa.Table) -> None:
    """Atomically write a parquet file (snappy), through a hidden temp file in the same dir."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp(path)
    with open(tmp, "wb") as f:
        pq.write_table(table, f, compression="snappy")
        f.flush()
        os.fsync(f.fileno())
    _replace(tmp, path)


def stray_files(root: Path, keep: set[str]) -> list[Path]:
    """Data files and temp files under ``root`` that are not in ``keep`` (relative paths)."""
    found = [*root.glob("data/*/*.parquet"), *root.glob(f"**/.*{TMP_SUFFIX}")]
    return sorted(p for p in found if p.relative_to(root).as_posix() not in keep)
