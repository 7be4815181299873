"""Per-episode feature statistics and their aggregation, as LeRobot v3 keeps them.

Each feature gets ``min max mean std count q01 q10 q50 q90 q99``. Arrays are reduced over
every axis but the last ((T, 10, 9, 6) -> (6,)), images per channel in [0, 1] with shape
(3, 1, 1) over an evenly spaced sample of frames (LeRobot's ``sample_indices`` rule).
Aggregation over episodes: min/max exact, mean and std exact from counts-weighted means and
variances (parallel algorithm); quantiles are the counts-weighted average of the episodes'
quantiles, which is what LeRobot does and is an approximation of the pooled quantiles.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
STAT_NAMES = ("min", "max", "mean", "std", "count", *QUANTILES)

Stats = dict[str, np.ndarray]


def sample_indices(n: int, lo: int = 100, hi: int = 10_000, power: float = 0.75) -> np.ndarray:
    """Evenly spaced frame indices used for image stats: all of them up to 100 frames."""
    k = max(min(lo, n), min(int(n**power), hi))
    return np.unique(np.round(np.linspace(0, n - 1, k)).astype(np.int64))


def _uint8_stats(x: np.ndarray) -> Stats:
    """Exact per-channel stats of (N, C) uint8 values from 256-bin histograms (fast)."""
    n = len(x)
    hist = np.stack([np.bincount(x[:, c], minlength=256) for c in range(x.shape[1])])
    levels = np.arange(256, dtype=np.float64)
    mean = hist @ levels / n
    cum = np.cumsum(hist, axis=1)
    out: Stats = {
        "min": np.array([np.flatnonzero(h)[0] for h in hist], dtype=np.float64),
        "max": np.array([np.flatnonzero(h)[-1] for h in hist], dtype=np.float64),
        "mean": mean,
        "std": np.sqrt(np.maximum(hist @ levels**2 / n - mean**2, 0.0)),
    }
    at = lambda i: np.array([np.searchsorted(c, i, side="right") for c in cum], float)  # noqa: E731
    for name, q in QUANTILES.items():  # numpy's default "linear" quantile, exactly
        pos = q * (n - 1)
        lo, frac = int(np.floor(pos)), pos - np.floor(pos)
        out[name] = at(lo) + frac * (at(min(lo + 1, n - 1)) - at(lo))
    return out


def feature_stats(values: np.ndarray, *, image: bool = False) -> Stats:
    """Stats of one episode's stacked values (T, *shape); images are (T, H, W, 3) uint8."""
    if image:
        idx = sample_indices(len(values))
        s = _uint8_stats(values[idx].reshape(-1, values.shape[-1]))
        s = {k: (v / 255.0).reshape(-1, 1, 1) for k, v in s.items()}
        return s | {"count": np.array([len(idx)], dtype=np.int64)}
    x = values.reshape(-1, values.shape[-1]).astype(np.float64)
    out: Stats = {
        "min": x.min(axis=0),
        "max": x.max(axis=0),
        "mean": x.mean(axis=0),
        "std": x.std(axis=0),
        "count": np.array([len(values)], dtype=np.int64),
    }
    qs = np.quantile(x, list(QUANTILES.values()), axis=0)
    return out | {name: q for name, q in zip(QUANTILES, qs, strict=True)}


def aggregate(per_episode: Sequence[Stats]) -> Stats:
    """One feature's dataset stats from its per-episode stats (see the module docstring)."""
    counts = np.array([int(s["count"][0]) for s in per_episode], dtype=np.float64)
    total = counts.sum()
    w = counts.reshape(-1, *([1] * np.ndim(per_episode[0]["mean"]))) / total
    means = np.stack([s["mean"] for s in per_episode])
    mean = (w * means).sum(axis=0)
    var = (w * (np.stack([s["std"] for s in per_episode]) ** 2 + (means - mean) ** 2)).sum(axis=0)
    out: Stats = {
        "min": np.min(np.stack([s["min"] for s in per_episode]), axis=0),
        "max": np.max(np.stack([s["max"] for s in per_episode]), axis=0),
        "mean": mean,
        "std": np.sqrt(var),
        "count": np.array([int(total)], dtype=np.int64),
    }
    out |= {q: (w * np.stack([s[q] for s in per_episode])).sum(axis=0) for q in QUANTILES}
    return out


def aggregate_all(per_episode: Sequence[Mapping[str, Stats]]) -> dict[str, Stats]:
    """Dataset stats of every feature from the per-episode stats dicts."""
    keys = list(per_episode[0]) if per_episode else []
    return {k: aggregate([ep[k] for ep in per_episode]) for k in keys}


def to_json(stats: Mapping[str, Stats]) -> dict[str, dict[str, Any]]:
    """``stats.json`` form: nested lists."""
    return {k: {s: np.asarray(v).tolist() for s, v in fs.items()} for k, fs in stats.items()}


def from_json(obj: Mapping[str, Mapping[str, Any]]) -> dict[str, Stats]:
    """Numpy form of ``stats.json`` (or of one episode's ``stats/*`` columns)."""
    return {
        k: {s: np.asarray(v, dtype=np.int64 if s == "count" else np.float64) for s, v in fs.items()}
        for k, fs in obj.items()
    }
