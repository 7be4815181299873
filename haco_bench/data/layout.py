"""Where things live in a LeRobot v3 dataset, atomic (temp + rename) file writes, checksums,
and the quarantine folder where files that are not (or no longer) part of it are moved."""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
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
QUARANTINE = "quarantine"  # files set aside, never deleted; LeRobot reads only data/ and meta/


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


def parquet_bytes(table: pa.Table) -> bytes:
    """``table`` as the bytes of a parquet file (snappy)."""
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="snappy")
    return buf.getvalue()


def atomic_write_parquet(path: Path, table: pa.Table) -> None:
    """Atomically write a parquet file (snappy), through a hidden temp file in the same dir."""
    atomic_write_bytes(path, parquet_bytes(table))


def sha256(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of the file at ``path``, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            h.update(block)
    return h.hexdigest()


def stray_files(root: Path, keep: set[str]) -> list[Path]:
    """Data files and temp files under ``root`` that are not in ``keep`` (relative paths);
    the quarantine folder is not searched."""
    found = [*root.glob("data/*/*.parquet"), *root.glob(f"**/.*{TMP_SUFFIX}")]
    return sorted(
        p
        for p in found
        if p.relative_to(root).as_posix() not in keep and p.relative_to(root).parts[0] != QUARANTINE
    )


def set_aside(root: Path, path: Path, *, copy: bool = False) -> Path:
    """Move (or with ``copy`` copy) ``path`` to ``root/quarantine/<its relative path>``, never
    replacing a file already there (``.1``, ``.2``, ... are appended); returns where it went."""
    rel = path.relative_to(root)
    dest = root / QUARANTINE / rel
    n = 0
    while dest.exists():
        n += 1
        dest = root / QUARANTINE / rel.with_name(f"{rel.name}.{n}")
    dest.parent.mkdir(parents=True, exist_ok=True)
    if copy:
        shutil.copy2(path, dest)
    else:
        os.replace(path, dest)
    return dest


def content_hash(root: str | Path) -> str:
    """sha256 of a dataset's metadata (info, stats, tasks and the episode tables, whose
    rows carry every episode's checksum): it changes whenever an episode does. The
    collection state and the last run's provenance, which change with every resume, are
    left out."""
    root = Path(root)
    h = hashlib.sha256()
    for f in sorted((root / "meta").rglob("*")):
        if not f.is_file() or f.name == "collect_state.json":
            continue
        data = f.read_bytes()
        if f.name == "info.json":
            info = {k: v for k, v in json.loads(data).items() if k != "provenance"}
            data = json.dumps(info, sort_keys=True).encode()
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + data)
    return "sha256:" + h.hexdigest()
