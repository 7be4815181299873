"""Rebuild a dataset's meta (info.json, episodes, stats, tasks) from the data files that validate.

HACo datasets hold episode ``k`` in data file ``k`` (``data/chunk-{k // 1000:03d}/
file-{k % 1000:03d}.parquet``). :func:`repair_dataset` walks k = 0, 1, ... and keeps each
file that reads, has the columns and types of ``features``, holds episode ``k`` alone with
frame indices that follow the episodes before it, decodes, matches the SHA-256 its old
``meta/episodes`` row recorded (when that row is readable), and whose seed and outcome are
known (from that row or from ``known``). The first file that is missing or fails ends the
dataset: it and every data file after it go to ``quarantine/`` with the reason (episodes
after a gap cannot keep contiguous frame indices without being rewritten, and a collect
re-records them from their seeds). Nothing is deleted: the old meta files are copied to
``quarantine/`` before they are rewritten, stray and temp files are moved there.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from haco_bench.data import codec, layout, reader
from haco_bench.data.stats import Stats, feature_stats
from haco_bench.data.writer import DatasetWriter, _normalise, episode_row
from haco_bench.errors import CorruptDataset


@dataclass(frozen=True)
class Repaired:
    """What :func:`repair_dataset` kept and what it moved to ``quarantine/``, and why."""

    root: Path
    episodes: int
    frames: int
    set_aside: tuple[tuple[str, str, str], ...]  # (relative path, where it went, why)


class _Invalid(Exception):
    """One data file fails a check (the message says which)."""


def _old_meta(root: Path) -> tuple[dict[str, Any] | None, list[str] | None, dict[int, dict]]:
    """Whatever of info.json, tasks and episode rows still reads (None / {} where not)."""
    try:
        info = reader.read_info(root)
    except CorruptDataset:
        info = None
    try:
        tasks = reader.read_tasks(root)
    except CorruptDataset:
        tasks = None
    try:
        rows = {int(r["episode_index"]): r for r in reader.read_episodes(root).to_pylist()}
    except (CorruptDataset, KeyError, TypeError):
        rows = {}
    return info, tasks, rows


def _check_file(
    path: Path, k: int, start: int, features: dict[str, dict[str, Any]], fps: int, ntasks: int
) -> tuple[int, int, dict[str, Stats]]:
    """(frames, task_index, stats) of data file ``path`` if it holds a valid episode ``k``."""
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as err:
        raise _Invalid(
            f"unreadable (truncated or not parquet): {reader._first_line(err)}"
        ) from None
    if sorted(table.column_names) != sorted(features):
        raise _Invalid(f"columns {sorted(table.column_names)} are not the features'")
    for key, ft in features.items():
        if not codec.type_matches(ft, table.schema.field(key).type):
            raise _Invalid(f"feature {key!r} is stored as {table.schema.field(key).type}")
    n = table.num_rows
    if n == 0:
        raise _Invalid("holds no frames")
    cols: dict[str, np.ndarray] = {}
    for key, ft in features.items():
        try:
            if ft["dtype"] in codec.VISUAL_DTYPES:
                images = codec.images_from_arrow(table.column(key))
                cols[key] = np.stack(codec.decode_pngs(images))
            else:
                cols[key] = codec.from_arrow(ft, table.column(key))
        except (pa.ArrowException, OSError, ValueError) as err:
            raise _Invalid(
                f"feature {key!r} cannot be decoded: {reader._first_line(err)}"
            ) from None
        if cols[key].shape != (n, *ft["shape"]):
            raise _Invalid(f"feature {key!r} has shape {list(cols[key].shape[1:])}")
    want = {
        "episode_index": np.full(n, k),
        "frame_index": np.arange(n),
        "index": np.arange(start, start + n),
        "timestamp": (np.arange(n) / fps).astype(np.float32),
    }
    for key, values in want.items():
        if not np.array_equal(cols[key].reshape(n), values):
            raise _Invalid(f"its {key} column is not that of episode {k} from frame {start}")
    task = np.unique(cols["task_index"])
    if task.size != 1 or not 0 <= int(task[0]) < ntasks:
        raise _Invalid(f"task_index {task.tolist()} is not one of the {ntasks} tasks")
    stats = {
        key: feature_stats(
            cols[key].reshape(n, -1) if codec.is_scalar(ft) else cols[key],
            image=ft["dtype"] in codec.VISUAL_DTYPES,
        )
        for key, ft in features.items()
    }
    return n, int(task[0]), stats


def repair_dataset(
    root: str | Path,
    features: Mapping[str, Mapping[str, Any]],
    fps: int,
    robot_type: str,
    task_strings: Sequence[str] = (),
    provenance: Mapping[str, Any] | None = None,
    known: Mapping[int, Mapping[str, Any]] | None = None,
) -> Repaired:
    """Rewrite the meta of the dataset at ``root`` over its data files that validate.

    ``features``, ``fps``, ``robot_type`` are the writer's (a readable info.json that names
    others is refused); ``known`` maps episode_index -> {seed, success, failure} for
    episodes whose meta/episodes row is lost; ``provenance`` is recorded under
    ``provenance["repaired"]`` with the files set aside.
    """
    root = Path(root)
    if not root.is_dir():
        raise CorruptDataset(f"cannot repair {root}: not a directory")
    feats = _normalise(features)
    known = dict(known or {})
    info, old_tasks, old_rows = _old_meta(root)
    if info is not None:
        for name, have, want in (
            ("features", info["features"], feats),
            ("fps", info["fps"], fps),
            ("robot_type", info["robot_type"], robot_type),
        ):
            if have != want:
                raise CorruptDataset(
                    f"cannot repair {root}: its {layout.INFO_PATH} names other {name} than "
                    "these settings; pass the settings it was recorded with"
                )
    tasks = list(old_tasks or [])
    tasks += [t for t in dict.fromkeys(task_strings) if t not in tasks]
    rows: list[dict[str, Any]] = []
    ep_stats: list[dict[str, Stats]] = []
    why: dict[str, str] = {}
    start = 0
    while True:
        k = len(rows)
        chunk, file = layout.episode_file(k)
        rel = layout.data_path(chunk, file)
        path = root / rel
        if not path.is_file():
            break
        old = old_rows.get(k, {})
        try:
            sha = layout.file_sha256(path)
            if old.get(reader.SHA_COLUMN) not in (None, sha):
                raise _Invalid("differs from the file committed (SHA-256 mismatch)")
            n, t, stats = _check_file(path, k, start, feats, fps, len(tasks))
            meta = old if old.get("length") == n else known.get(k)
            if meta is None or not isinstance(meta.get("success"), bool):
                raise _Invalid("no meta/episodes row or collect record gives its seed and outcome")
        except _Invalid as err:
            why[rel] = f"episode {k} {err}"
            break
        row = episode_row(k, tasks[t], n, start, meta["success"], meta.get("failure"), meta.get("seed"))  # fmt: skip
        rows.append(row | {reader.SHA_COLUMN: sha})
        ep_stats.append(stats)
        start += n
    keep = {layout.data_path(r["data/chunk_index"], r["data/file_index"]) for r in rows}
    moved: list[tuple[str, str, str]] = []
    for path in layout.stray_files(root, keep):
        rel = path.relative_to(root).as_posix()
        reason = why.get(rel) or (
            "a temp file of an unfinished write"
            if path.name.endswith(layout.TMP_SUFFIX)
            else f"follows episode {len(rows)}, which is not kept"
        )
        moved.append((rel, layout.set_aside(root, path).relative_to(root).as_posix(), reason))
    for path in sorted((root / "meta" / "episodes").glob("*/*.parquet")):
        if path.relative_to(root).as_posix() != layout.EPISODES_PATH:
            dest = layout.set_aside(root, path).relative_to(root).as_posix()
            moved.append((path.relative_to(root).as_posix(), dest, "an extra episodes file"))
    for rel in (layout.INFO_PATH, layout.EPISODES_PATH, layout.STATS_PATH, layout.TASKS_PATH):
        if (root / rel).is_file():  # the old meta, kept as it was
            layout.set_aside(root, root / rel, copy=True)
    base = dict(info["provenance"]) if info and isinstance(info.get("provenance"), dict) else {}
    entry = json.loads(json.dumps({**dict(provenance or {}), "set_aside": [m[0] for m in moved]}))
    base["repaired"] = [*base.get("repaired", []), entry]
    writer = DatasetWriter._rebuilt(root, feats, fps, robot_type, base, rows, ep_stats, tasks)
    writer._commit_meta(rows, ep_stats, tasks)
    return Repaired(root, len(rows), start, tuple(moved))
