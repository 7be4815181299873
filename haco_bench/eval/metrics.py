"""Episode and task metrics of an evaluation (DESIGN §9).

Per episode, :class:`EpisodeMeter` accumulates over control steps:

* fingertip force over *contact-active* readings: every pad reading above
  ``ACTIVE_FORCE_N`` (0.05 N) counts once; ``mean_force_n`` is their mean, ``peak_force_n``
  the largest pad reading of the episode;
* ``excess_force_ns``: the integral over time of ``info["excess_force"]`` (the sum over pads
  of the force above the task's ``safe_force_n``), in N·s;
* steps, clipped action entries, final progress.

A task's summary pools its episodes: the mean force is over all active readings of all
episodes (an episode with more contact weighs more), the excess-force integral and the
episode length are means over episodes; the success rate carries a Wilson 95 % interval.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

ACTIVE_FORCE_N = 0.05
Z95 = 1.959963984540054  # two-sided 95 % normal quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (0, 1 for n = 0)."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, {n}], got {successes}")
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


class EpisodeMeter:
    """Running force metrics of one episode, fed the env's ``info`` after each step."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.steps = 0
        self.active_sum = 0.0
        self.active_count = 0
        self.peak = 0.0
        self.excess = 0.0
        self.clipped = 0

    def update(self, info: dict[str, Any]) -> None:
        f = np.asarray(info["fingertip_force"], dtype=np.float64)
        active = f[f > ACTIVE_FORCE_N]
        self.steps += 1
        self.active_sum += float(active.sum())
        self.active_count += int(active.size)
        self.peak = max(self.peak, float(f.max(initial=0.0)))
        self.excess += float(info["excess_force"]) * self.dt
        self.clipped += int(info.get("action_clipped", 0))

    def metrics(self) -> dict[str, Any]:
        mean = self.active_sum / self.active_count if self.active_count else 0.0
        return {
            "steps": self.steps,
            "mean_force_n": round(mean, 4),
            "peak_force_n": round(self.peak, 4),
            "excess_force_ns": round(self.excess, 4),
            "active_force_sum_n": round(self.active_sum, 4),
            "active_readings": self.active_count,
            "clipped_action_entries": self.clipped,
        }


def summarize(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A task's summary from its episode rows (see the module docstring)."""
    n = len(rows)
    k = sum(bool(r["success"]) for r in rows)
    lo, hi = wilson_interval(k, n)
    count = sum(r["active_readings"] for r in rows)
    failures = Counter(r["failure"] for r in rows if r["failure"])
    mean = lambda key: round(sum(r[key] for r in rows) / n, 4) if n else 0.0  # noqa: E731
    return {
        "successes": k,
        "episodes": n,
        "rate": round(k / n, 4) if n else 0.0,
        "ci95": [round(lo, 4), round(hi, 4)],
        "failures": dict(sorted(failures.items())),
        "mean_force_n": round(sum(r["active_force_sum_n"] for r in rows) / count, 4)
        if count
        else 0.0,
        "peak_force_n": max((r["peak_force_n"] for r in rows), default=0.0),
        "excess_force_ns": mean("excess_force_ns"),
        "mean_steps": mean("steps"),
        "mean_wall_s": mean("wall_s"),
    }
