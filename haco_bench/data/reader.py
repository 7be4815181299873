"""Read and validate a LeRobot v3 dataset written by :class:`~haco_bench.data.DatasetWriter`.

The meta files are the source of truth: a data file that no ``meta/episodes`` row points at
(left by a crash between the data and the meta write) is ignored. Anything missing,
unreadable or inconsistent raises :class:`~haco_bench.errors.CorruptDataset` with a
one-line reason.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from haco_bench.data import codec, layout
from haco_bench.data.features import DEFAULT_FEATURES
from haco_bench.data.stats import STAT_NAMES, Stats, from_json
from haco_bench.errors import CorruptDataset

INFO_KEYS = (
    "codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks",
    "chunks_size", "fps", "splits", "data_path", "features",
)  # fmt: skip
EPISODE_COLUMNS = (
    "episode_index", "tasks", "length", "data/chunk_index", "data/file_index",
    "dataset_from_index", "dataset_to_index", "meta/episodes/chunk_index",
    "meta/episodes/file_index", "success", "failure", "seed",
)  # fmt: skip
SHA_COLUMN = "data/sha256"  # SHA-256 of the episode's data file, recorded at commit time
_CACHE_FILES = 2  # decoded data tables kept for frame()/episode() access


def _corrupt(root: Path, reason: str) -> CorruptDataset:
    line = " ".join(str(reason).split())  # one line, whatever pyarrow said
    return CorruptDataset(f"corrupt dataset {root}: {line}")


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


def read_info(root: Path) -> dict[str, Any]:
    """``meta/info.json``, checked for version, required keys and feature specs."""
    path = root / layout.INFO_PATH
    if not path.is_file():
        raise _corrupt(
            root, f"missing {layout.INFO_PATH} (not a dataset, or its first write never finished)"
        )
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise _corrupt(root, f"{layout.INFO_PATH} is not valid JSON: {_first_line(err)}") from None
    if not isinstance(info, dict):
        raise _corrupt(
            root, f"{layout.INFO_PATH} holds a {type(info).__name__}, expected an object"
        )
    version = info.get("codebase_version")
    if version != layout.CODEBASE_VERSION:
        raise _corrupt(
            root,
            f"codebase_version is {version!r}, expected {layout.CODEBASE_VERSION!r} (convert it with LeRobot first)",
        )
    missing = [k for k in INFO_KEYS if k not in info]
    if missing:
        raise _corrupt(root, f"{layout.INFO_PATH} lacks keys {missing}")
    bad = [
        k
        for k in ("total_episodes", "total_frames", "total_tasks", "fps")
        if not isinstance(info[k], int)
    ]
    if bad or not isinstance(info["features"], dict):
        raise _corrupt(
            root, f"{layout.INFO_PATH} needs integer {bad or 'totals'} and a features object"
        )
    for key, ft in info["features"].items():
        if not isinstance(ft, dict) or not {"dtype", "shape"} <= ft.keys():
            raise _corrupt(root, f"feature {key!r} in {layout.INFO_PATH} needs dtype and shape")
        if ft["dtype"] == "video":
            raise _corrupt(
                root, f"feature {key!r} is a video; haco_bench.data reads PNG image features only"
            )
    absent = [k for k in DEFAULT_FEATURES if k not in info["features"]]
    if absent:
        raise _corrupt(root, f"{layout.INFO_PATH} features lack the LeRobot index columns {absent}")
    return info


def _read_parquet(root: Path, rel: str) -> pa.Table:
    path = root / rel
    if not path.is_file():
        raise _corrupt(root, f"missing {rel}")
    try:
        return pq.read_table(path)
    except (pa.ArrowException, OSError) as err:
        raise _corrupt(
            root, f"{rel} is unreadable (truncated or not parquet): {_first_line(err)}"
        ) from None


def read_tasks(root: Path) -> list[str]:
    """Task strings by task_index from ``meta/tasks.parquet``."""
    table = _read_parquet(root, layout.TASKS_PATH)
    if not {"task", "task_index"} <= set(table.column_names):
        raise _corrupt(
            root, f"{layout.TASKS_PATH} needs columns task and task_index, has {table.column_names}"
        )
    order = table.column("task_index").to_pylist()
    if sorted(order) != list(range(len(order))):
        raise _corrupt(
            root, f"{layout.TASKS_PATH} task_index is {order}, expected 0..{len(order) - 1}"
        )
    tasks = table.column("task").to_pylist()
    return [tasks[order.index(i)] for i in range(len(order))]


def read_episodes(root: Path) -> pa.Table:
    """All ``meta/episodes/*/*.parquet`` rows, concatenated in file order."""
    paths = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not paths:
        raise _corrupt(root, f"missing {layout.EPISODES_PATH}")
    tables = [_read_parquet(root, p.relative_to(root).as_posix()) for p in paths]
    try:
        return pa.concat_tables(tables, promote_options="permissive")
    except pa.ArrowException as err:
        raise _corrupt(
            root, f"meta/episodes files disagree on columns: {_first_line(err)}"
        ) from None


def empty_episodes() -> pa.Table:
    """A zero-row episodes table with the base columns (a dataset before its first episode)."""
    types = {"tasks": pa.list_(pa.string()), "success": pa.bool_(), "failure": pa.string()}
    return pa.table({c: pa.array([], types.get(c, pa.int64())) for c in EPISODE_COLUMNS})


def check_episodes(root: Path, info: dict[str, Any], episodes: pa.Table, tasks: list[str]) -> None:
    """Episode rows against info.json totals, contiguous frame ranges and the task list."""
    missing = [c for c in EPISODE_COLUMNS if c not in episodes.column_names]
    if missing:
        raise _corrupt(root, f"{layout.EPISODES_PATH} lacks columns {missing}")
    n, total = episodes.num_rows, info["total_episodes"]
    if n != total:
        raise _corrupt(
            root, f"meta/episodes lists {n} episodes but {layout.INFO_PATH} total_episodes={total}"
        )
    if len(tasks) != info["total_tasks"]:
        raise _corrupt(
            root,
            f"{layout.TASKS_PATH} has {len(tasks)} tasks but total_tasks={info['total_tasks']}",
        )
    col = lambda name: np.asarray(episodes.column(name).to_pylist(), dtype=np.int64).reshape(-1)  # noqa: E731
    idx, length = col("episode_index"), col("length")
    lo, hi = col("dataset_from_index"), col("dataset_to_index")
    if not np.array_equal(idx, np.arange(n)):
        raise _corrupt(root, f"meta/episodes episode_index is {idx.tolist()}, expected 0..{n - 1}")
    starts = np.concatenate([[0], np.cumsum(length)[:-1]]).astype(np.int64)
    bad = np.flatnonzero((length <= 0) | (lo != starts) | (hi != lo + length))
    if bad.size:
        k = int(bad[0])
        raise _corrupt(
            root,
            f"episode {k} spans frames [{lo[k]}, {hi[k]}) with length {length[k]}, "
            f"expected [{starts[k]}, {starts[k] + length[k]}) after the episodes before it",
        )
    frames = int(length.sum())
    if frames != info["total_frames"]:
        raise _corrupt(
            root,
            f"episode lengths sum to {frames} frames but {layout.INFO_PATH} total_frames={info['total_frames']}",
        )
    unknown = {t for ts in episodes.column("tasks").to_pylist() for t in ts} - set(tasks)
    if unknown:
        raise _corrupt(
            root, f"meta/episodes names tasks {sorted(unknown)} missing from {layout.TASKS_PATH}"
        )


def read_stats(root: Path, features: dict[str, Any]) -> dict[str, Stats]:
    """``meta/stats.json`` as numpy, checked to hold the ten stats of every feature."""
    path = root / layout.STATS_PATH
    if not path.is_file():
        raise _corrupt(root, f"missing {layout.STATS_PATH}")
    try:
        raw = json.loads(path.read_text())
        stats = from_json(raw)
    except (OSError, ValueError, AttributeError) as err:
        raise _corrupt(
            root, f"{layout.STATS_PATH} is not valid stats JSON: {_first_line(err)}"
        ) from None
    for key in features:
        lacking = [s for s in STAT_NAMES if s not in stats.get(key, {})]
        if lacking:
            raise _corrupt(root, f"{layout.STATS_PATH} lacks {lacking} for feature {key!r}")
    return stats


class Dataset:
    """A validated dataset: ``len`` frames, ``frame(i)``, ``episode(k)``, ``episodes``, ``stats``.

    Arrays come back with their info.json shapes (scalars as shape (1,)), images as
    (H, W, 3) uint8; ``episode(k)`` stacks them to (T, *shape).
    """

    def __init__(
        self,
        root: Path,
        info: dict[str, Any],
        tasks: list[str],
        episodes: pa.Table,
        stats: dict[str, Stats],
    ) -> None:
        self.root, self.info, self.tasks, self.stats = root, info, tasks, stats
        self.features: dict[str, dict[str, Any]] = info["features"]
        self.fps: int = info["fps"]
        keep = [c for c in episodes.column_names if not c.startswith("stats/") and c != SHA_COLUMN]
        self.episodes: pa.Table = episodes.select(keep)
        self._episode_stats = episodes.select(
            [c for c in episodes.column_names if c.startswith("stats/")]
        )
        self._from = np.asarray(episodes.column("dataset_from_index").to_pylist(), dtype=np.int64)
        self._to = np.asarray(episodes.column("dataset_to_index").to_pylist(), dtype=np.int64)
        chunks = episodes.column("data/chunk_index").to_pylist()
        files = episodes.column("data/file_index").to_pylist()
        template = info["data_path"]
        self._paths = [layout.data_path(c, f, template) for c, f in zip(chunks, files, strict=True)]
        self._cache: OrderedDict[str, pa.Table] = OrderedDict()

    def __len__(self) -> int:
        return int(self.info["total_frames"])

    @property
    def num_episodes(self) -> int:
        return int(self.info["total_episodes"])

    def __repr__(self) -> str:
        return f"Dataset({str(self.root)!r}, episodes={self.num_episodes}, frames={len(self)})"

    def episode_stats(self, k: int) -> dict[str, Stats]:
        """Stats of episode ``k`` from its ``stats/<feature>/<stat>`` columns."""
        row = self._episode_stats.slice(self._check_episode(k), 1).to_pylist()[0]
        out: dict[str, dict[str, Any]] = {}
        for col, value in row.items():
            key, stat = col.removeprefix("stats/").rsplit("/", 1)
            out.setdefault(key, {})[stat] = value
        return from_json(out)

    def _check_episode(self, k: int) -> int:
        if not 0 <= k < self.num_episodes:
            raise IndexError(f"episode {k} out of range: dataset has {self.num_episodes} episodes")
        return int(k)

    def _table(self, rel: str) -> pa.Table:
        if rel in self._cache:
            self._cache.move_to_end(rel)
            return self._cache[rel]
        table = _read_parquet(self.root, rel)
        self._cache[rel] = table
        while len(self._cache) > _CACHE_FILES:
            self._cache.popitem(last=False)
        return table

    def _rows(self, k: int, start: int = 0, stop: int | None = None) -> pa.Table:
        table = self._table(self._paths[k])
        rows = table.filter(pc.equal(table.column("episode_index"), k))
        return rows.slice(start, (stop if stop is not None else rows.num_rows) - start)

    def _decode(self, rows: pa.Table) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, ft in self.features.items():
            try:
                if ft["dtype"] in codec.VISUAL_DTYPES:
                    imgs = codec.decode_pngs(codec.images_from_arrow(rows.column(key)))
                    arr = np.stack(imgs) if imgs else np.zeros((0, *ft["shape"]), np.uint8)
                else:
                    arr = codec.from_arrow(ft, rows.column(key))
            except (pa.ArrowException, OSError, ValueError, KeyError) as err:
                raise _corrupt(
                    self.root, f"feature {key!r} cannot be decoded: {_first_line(err)}"
                ) from None
            if arr.shape[1:] != tuple(ft["shape"]):
                raise _corrupt(
                    self.root,
                    f"feature {key!r} is stored with shape {list(arr.shape[1:])} but {layout.INFO_PATH} says {list(ft['shape'])}",
                )
            out[key] = arr
        task_index = out["task_index"][:, 0]
        out["task"] = [self.tasks[int(t)] for t in task_index]
        return out

    def episode(self, k: int) -> dict[str, Any]:
        """Every feature of episode ``k`` stacked to (T, *shape), plus ``task`` (T strings)."""
        return self._decode(self._rows(self._check_episode(k)))

    def frame(self, i: int) -> dict[str, Any]:
        """Frame ``i`` (global index): every feature with its info.json shape, plus ``task``."""
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} out of range: dataset has {len(self)} frames")
        k = int(np.searchsorted(self._to, i, side="right"))
        j = int(i - self._from[k])
        stacked = self._decode(self._rows(k, j, j + 1))
        return {key: v[0] for key, v in stacked.items()}


def _check_data_file(
    root: Path, info: dict[str, Any], rel: str, eps: list[int], episodes: pa.Table, first: bool
) -> None:
    path = root / rel
    if not path.is_file():
        raise _corrupt(root, f"{rel} (episodes {eps}) is missing")
    features = info["features"]
    try:
        pf = pq.ParquetFile(path)
        schema = pf.schema_arrow
        ids = pf.read(columns=["episode_index", "index", "frame_index"])
    except (pa.ArrowException, OSError) as err:
        raise _corrupt(
            root, f"{rel} is unreadable (truncated or not parquet): {_first_line(err)}"
        ) from None
    extra = sorted(set(schema.names) - set(features))
    absent = [k for k in features if k not in schema.names]
    if extra or absent:
        raise _corrupt(
            root,
            f"{rel} columns differ from {layout.INFO_PATH} features: missing {absent}, extra {extra}",
        )
    for key, ft in features.items():
        stored = schema.field(key).type
        if not codec.type_matches(ft, stored):
            raise _corrupt(
                root,
                f"feature {key!r} is stored as {stored} but {layout.INFO_PATH} says {ft['dtype']} {list(ft['shape'])} ({codec.arrow_type(ft)})",
            )
    ep_col = np.asarray(ids.column("episode_index").to_pylist(), dtype=np.int64)
    strangers = sorted(set(ep_col.tolist()) - set(eps))
    if strangers:
        raise _corrupt(
            root, f"{rel} holds rows of episodes {strangers} that meta/episodes does not list there"
        )
    index = np.asarray(ids.column("index").to_pylist(), dtype=np.int64)
    frame = np.asarray(ids.column("frame_index").to_pylist(), dtype=np.int64)
    for k in eps:
        lo = episodes.column("dataset_from_index")[k].as_py()
        hi = episodes.column("dataset_to_index")[k].as_py()
        sel = ep_col == k
        if not (
            np.array_equal(index[sel], np.arange(lo, hi))
            and np.array_equal(frame[sel], np.arange(hi - lo))
        ):
            raise _corrupt(
                root,
                f"{rel} holds {int(sel.sum())} rows of episode {k}, expected frames [{lo}, {hi}) in order",
            )
    if first:  # decode one image per camera: its size is not in the parquet schema
        for key, ft in features.items():
            if ft["dtype"] not in codec.VISUAL_DTYPES or pf.metadata.num_rows == 0:
                continue
            try:
                col = pf.read_row_group(0, columns=[key]).column(key).slice(0, 1)
                shape = codec.decode_png(codec.images_from_arrow(col)[0]).shape
            except (pa.ArrowException, OSError, ValueError) as err:
                raise _corrupt(
                    root, f"image {key!r} in {rel} cannot be decoded: {_first_line(err)}"
                ) from None
            if list(shape) != list(ft["shape"]):
                raise _corrupt(
                    root,
                    f"image {key!r} is stored {list(shape)} but {layout.INFO_PATH} says {list(ft['shape'])}",
                )


def verify_data_files(root: Path, info: dict[str, Any], episodes: pa.Table) -> None:
    """Every committed episode's data file against the SHA-256 recorded when it was committed
    (rows without one, from before checksums were recorded, are checked structurally);
    CorruptDataset naming the first that fails."""
    template = info["data_path"]
    shas = (
        episodes.column(SHA_COLUMN).to_pylist()
        if SHA_COLUMN in episodes.column_names
        else [None] * episodes.num_rows
    )
    chunks = episodes.column("data/chunk_index").to_pylist()
    files = episodes.column("data/file_index").to_pylist()
    for k, (c, f, sha) in enumerate(zip(chunks, files, shas, strict=True)):
        rel = layout.data_path(c, f, template)
        if not (root / rel).is_file():
            raise _corrupt(root, f"{rel} of committed episode {k} is missing")
        if sha is None:
            _check_data_file(root, info, rel, [k], episodes, first=k == 0)
        elif layout.file_sha256(root / rel) != sha:
            raise _corrupt(
                root, f"{rel} of episode {k} differs from the file committed (SHA-256 mismatch)"
            )


def load_dataset(root: str | Path) -> Dataset:
    """Open and validate the dataset at ``root``; CorruptDataset with a one-line reason if bad."""
    root = Path(root)
    info = read_info(root)
    if info["total_episodes"] == 0 and not (root / layout.EPISODES_PATH).exists():
        tasks = read_tasks(root) if (root / layout.TASKS_PATH).exists() else []
        episodes = empty_episodes()
        check_episodes(root, {**info, "total_tasks": len(tasks)}, episodes, tasks)
        return Dataset(root, info, tasks, episodes, {})
    tasks = read_tasks(root)
    episodes = read_episodes(root)
    check_episodes(root, info, episodes, tasks)
    stats = read_stats(root, info["features"])
    template = info["data_path"]
    by_file: dict[str, list[int]] = {}
    chunks = episodes.column("data/chunk_index").to_pylist()
    files = episodes.column("data/file_index").to_pylist()
    for k, (c, f) in enumerate(zip(chunks, files, strict=True)):
        by_file.setdefault(layout.data_path(c, f, template), []).append(k)
    for n, (rel, eps) in enumerate(by_file.items()):
        _check_data_file(root, info, rel, eps, episodes, first=n == 0)
    return Dataset(root, info, tasks, episodes, stats)
