"""Decoded training windows kept on disk, so a dataset is decoded once for every training
on it (each policy type of a recipe, every resume).

`TrainingWindows` stores its arrays under ``<dataset root>.windows-cache/<key>/`` (one
``.npy`` per array and a ``meta.json``, written to a temporary directory and renamed into
place), the key a sha256 of what decoding reads: the dataset's content hash (its episode
checksums) and the size and modification time of each of its episode files, the config
fields decoding uses, the decision weight and the source of the decoding code. A later run with the same key loads the arrays (the images memory-mapped)
and gets the very same windows; any change to those inputs gives another key. Set
``HACO_WINDOWS_CACHE=0`` to neither read nor write it; a cache that cannot be written
(a read-only place) is skipped.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

import haco_bench.data
from haco_bench.data import content_hash

CACHE_ENV = "HACO_WINDOWS_CACHE"
FORMAT = 1
# the config fields `TrainingWindows.__init__` reads (memory_features: steps and stride)
DECODE_FIELDS = (
    "views", "image_size", "target_key", "contact_memory", "relative_arm", "horizon",
    "memory_steps", "memory_stride", "use_cis", "vocab_buckets",
)  # fmt: skip
_HERE = Path(__file__).parent
SOURCES = [_HERE / f for f in ("windows.py", "inputs.py", "normalize.py", "contact.py")]
SOURCES += sorted(Path(haco_bench.data.__file__).parent.glob("*.py"))  # the reader
MMAP = ("images",)  # large arrays read lazily


def _enabled() -> bool:
    return os.environ.get(CACHE_ENV, "1") != "0"


def cache_dir(dataset: Any, config: Any, decision_weight: float) -> Path:
    roots = [Path(d.root) for d in getattr(dataset, "datasets", [dataset])]
    code = hashlib.sha256(b"".join(f.read_bytes() for f in SOURCES)).hexdigest()
    files = [  # the episode files as they are now: a file rewritten since is a miss
        (f.relative_to(r).as_posix(), st.st_size, st.st_mtime_ns)
        for r in roots for f in sorted(r.rglob("*")) if f.is_file() and "meta" not in f.parts
        for st in [f.stat()]
    ]  # fmt: skip
    key = {
        "format": FORMAT, "data": [content_hash(r) for r in roots], "files": files, "code": code,
        "config": {f: getattr(config, f, None) for f in DECODE_FIELDS},
        "decision_weight": float(decision_weight),
    }  # fmt: skip
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()
    return Path(f"{roots[0]}.windows-cache") / digest[:24]


def _flatten(state: dict[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(arrays by file name, meta): dicts of arrays keep their key order in the meta."""
    arrays, meta = {}, {"groups": {}, "scalars": {}}
    for name, value in state.items():
        if isinstance(value, dict):
            arrays |= {f"{name}.{k}": v for k, v in value.items()}
            meta["groups"][name] = list(value)
        elif isinstance(value, np.ndarray):
            arrays[name] = value
        else:
            meta["scalars"][name] = value  # a number or None
    meta["arrays"] = [k for k in arrays if "." not in k]
    return arrays, meta


def load(path: Path) -> dict[str, Any] | None:
    """The windows state saved at ``path`` (a `cache_dir`), or None (no cache, a damaged
    entry, the cache turned off)."""
    if not _enabled():
        return None
    try:
        meta = json.loads((path / "meta.json").read_text())
        if meta.get("format") != FORMAT:
            return None
        state: dict[str, Any] = dict(meta["scalars"])
        for name in meta["arrays"]:
            state[name] = np.load(path / f"{name}.npy", mmap_mode="r" if name in MMAP else None)
        for group, keys in meta["groups"].items():
            state[group] = {k: np.load(path / f"{group}.{k}.npy") for k in keys}
        return state
    except (OSError, ValueError, KeyError):
        return None


def save(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` (arrays, dicts of arrays, numbers, None) at ``path`` (a `cache_dir`);
    a failure to write leaves no partial entry and is not an error."""
    if not _enabled() or path.exists():
        return
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    try:
        tmp.mkdir(parents=True, exist_ok=True)
        arrays, meta = _flatten(state)
        for name, arr in arrays.items():
            np.save(tmp / f"{name}.npy", arr)
        (tmp / "meta.json").write_text(json.dumps({"format": FORMAT, **meta}))
        tmp.rename(path)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
